from pathlib import Path

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.config.yaml_source import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "wf.yaml"
    path.write_text(text)
    return path


def test_shipped_workflows_load():
    for path in (ROOT / "workflows").glob("*.yaml"):
        sweep = load_sweep(path)
        assert sweep.experiments(), path


def test_grid_and_defaults(tiny_workflow):
    sweep = load_sweep(tiny_workflow)
    assert len(sweep.experiments()) == 4  # 2 methods + gt + zero, one seed
    s = sweep.settings["maze2d-umaze"]
    assert s.reward.ensemble_size == 3  # from the workflow
    assert s.reward.initial_pairs == 5  # the task's default
    assert s.rl.batch_size == 32


def test_set_override_and_per_task_override(tmp_path, tiny_workflow):
    sweep = load_sweep(tiny_workflow, ["seeds=[0, 1, 2]", "reward.rounds=7", "overrides.maze2d-umaze.rl.updates=9"])
    assert sweep.seeds == (0, 1, 2)
    assert sweep.settings["maze2d-umaze"].reward.rounds == 7
    assert sweep.settings["maze2d-umaze"].rl.updates == 9


def test_narrowing_tasks_drops_the_overrides_of_the_tasks_left_out(tmp_path):
    """`--set tasks=[...]` on a workflow with per-task overrides runs the tasks kept with their own
    overrides; an override of a task the file never listed is still an error (a typo)."""
    text = ("tasks: [maze2d-umaze, maze2d-medium]\nmethods: [random]\n"
            "overrides:\n  maze2d-umaze:\n    reward:\n      rounds: 5\n"
            "  maze2d-medium:\n    reward:\n      rounds: 10\n")
    sweep = load_sweep(write(tmp_path, text), ["tasks=[maze2d-medium]"])
    assert sweep.tasks == ("maze2d-medium",) and sweep.settings["maze2d-medium"].reward.rounds == 10
    with pytest.raises(ConfigError, match=r"wf.yaml:4: 'overrides.maze2d-umaz': task 'maze2d-umaz' is not in 'tasks'"):
        load_sweep(write(tmp_path, text.replace("  maze2d-umaze:", "  maze2d-umaz:")))


def test_methods_imply_gt_baseline(tmp_path):
    sweep = load_sweep(write(tmp_path, "tasks: [maze2d-umaze]\nmethods: [random]\nbaselines: []\n"))
    assert sweep.baselines == ("gt",)


def test_gt_normalizer_false_leaves_the_gt_policies_to_another_part(tmp_path):
    """A part whose normalisers come from elsewhere (committed results) trains its methods alone."""
    text = "tasks: [maze2d-umaze]\nmethods: [random]\nbaselines: [zero]\ngt_normalizer: false\nseeds: [0, 1]\n"
    sweep = load_sweep(write(tmp_path, text))
    assert sweep.baselines == ("zero",)
    assert sorted({cell.method for cell in sweep.experiments()}) == ["random", "zero"]
    assert load_sweep(write(tmp_path, text), ["baselines=[gt]"]).baselines == ("gt",)  # asked for: kept
    with pytest.raises(ConfigError, match="wf.yaml:4: 'gt_normalizer': got 'no'; expected true or false"):
        load_sweep(write(tmp_path, text.replace("false", "'no'")))


def test_last_round_policy_false_trains_only_the_earlier_rounds(tmp_path):
    """A curve part whose end point (the last round's policy) another part already made."""
    text = ("tasks: [maze2d-umaze]\nmethods: [random]\nbaselines: [zero]\ngt_normalizer: false\nseeds: [0]\n"
            "reward:\n  rounds: 4\n  policy_rounds: [2, 4]\n  last_round_policy: false\n")
    sweep = load_sweep(write(tmp_path, text))
    assert [(cell.method, cell.round) for cell in sweep.experiments()] == [("random", 2), ("zero", None)]
    both = load_sweep(write(tmp_path, text), ["reward.last_round_policy=true"])
    assert [(cell.method, cell.round) for cell in both.experiments()] == [("random", None), ("random", 2),
                                                                          ("zero", None)]
    with pytest.raises(ConfigError, match=r"wf.yaml:9: 'reward.last_round_policy': task 'maze2d-umaze': false "
                                          r"leaves the query methods \['random'\] no policy"):
        load_sweep(write(tmp_path, text.replace("[2, 4]", "[4]")))
    baselines_only = load_sweep(write(tmp_path, text.replace("methods: [random]", "methods: []")))
    assert [cell.method for cell in baselines_only.experiments()] == ["zero"]  # no query method: nothing to check


@pytest.mark.parametrize("text, expected", [
    ("tasks: [maze2d-umaze\nseeds: [0]\n", "wf.yaml:2: YAML syntax error"),
    ("tasks: [maze2d-umaze]\nseedz: [0]\n", "wf.yaml:2: 'seedz': unknown key; did you mean 'seeds'?"),
    ("tasks: [maze2d-umaze]\nreward:\n  rounds: many\n", "wf.yaml:3: 'reward.rounds': got 'many'; expected int"),
    ("tasks: [maze2d-umaze]\nreward:\n  roundz: 3\n", "'reward.roundz': unknown key; did you mean 'rounds'?"),
    ("tasks: [maze2d-umazee]\n", "unknown name 'maze2d-umazee'; did you mean 'maze2d-umaze'?"),
    ("tasks: [maze2d-umaze]\nmethods: [ensemble-disagrement]\n", "did you mean 'ensemble-disagreement'?"),
    ("tasks: [maze2d-umaze]\nalgorithms: [awrr]\n", "unknown name 'awrr'"),
    ("tasks: []\n", "'tasks': the list is empty"),
    ("tasks: [maze2d-umaze]\nseeds: []\n", "'seeds': the list is empty"),
    ("tasks: [maze2d-umaze]\nmethods: []\nbaselines: []\n", "the grid has no cell"),
    ("tasks: [maze2d-umaze]\nrl:\n  params:\n    awr:\n      temprature: 1\n", "rl.params.awr"),
    ("tasks: [maze2d-umaze]\nreward:\n  dropout: 1.5\n", "'reward.dropout': got 1.5"),
    ("- just\n- a list\n", "must be a mapping"),
])
def test_bad_workflows_name_file_and_key(tmp_path, text, expected):
    with pytest.raises(ConfigError) as err:
        load_sweep(write(tmp_path, text))
    assert expected in str(err.value)
    assert "wf.yaml" in str(err.value)


def test_bad_override_is_named(tiny_workflow):
    with pytest.raises(ConfigError, match=r"'reward.rounds': got 'x'"):
        load_sweep(tiny_workflow, ["reward.rounds=x"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_sweep(tiny_workflow, ["reward.rounds"])


def test_shipped_examples_load():
    sweep = load_sweep(ROOT / "workflows/examples/stay_right.yaml")
    assert sweep.settings["maze2d-umaze"].dataset.supervisor.endswith("examples/my_prefs.py:stay_right")
