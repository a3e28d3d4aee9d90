"""D4RL-style behaviour datasets: level choice, rollouts, stitching, level folders, the nine
tasks, the behaviour stage (resumed through the store) and the shipped weights."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from typer.testing import CliRunner

from opal_pipeline.data import behaviour_library as lib
from opal_pipeline.data import d4rl_recipes as recipes
from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.data.tasks import TASKS, get_task
from opal_pipeline.rl.sac import SAC, SACConfig

NINE = ["hopper-medium", "hopper-medium-replay", "hopper-medium-expert", "hopper-expert",
        "halfcheetah-medium", "halfcheetah-medium-replay", "halfcheetah-medium-expert", "halfcheetah-expert",
        "walker2d-medium-replay"]
SMALL = {"actor_hidden": (32, 32), "critic_hidden": (32, 32)}
TINY_ONLINE = {"total_steps": 300, "learning_starts": 100, "batch_size": 32, "eval_every": 100,
               "eval_episodes": 1}


def _data(lengths, terminal_last=True, start_id=0):
    """A dataset of episodes of `lengths`, rewards 1 per step, obs = row index."""
    n = sum(lengths)
    ids = np.repeat(np.arange(start_id, start_id + len(lengths)), lengths).astype(np.int64)
    ends = np.cumsum(lengths) - 1
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    (terminals if terminal_last else timeouts)[ends] = True
    obs = np.arange(n, dtype=np.float32)[:, None]
    return TransitionDataset(obs, np.zeros((n, 1), np.float32), obs + 1, terminals, timeouts, ids, ids.copy(),
                             np.ones(n, np.float32))


# ---------------------------------------------------------------- pure recipe pieces

def _measure_from(sampled: dict[str, float], calls: list[str] | None = None):
    """A fake `measure`: each policy file's sampled returns are two episodes around its value."""
    def measure(policy_file: str) -> np.ndarray:
        if calls is not None:
            calls.append(policy_file)
        return np.array([sampled[policy_file] - 1.0, sampled[policy_file] + 1.0])
    return measure


def test_select_levels_judges_by_sampled_returns_and_takes_the_best_late_expert():
    # (step, deterministic mean, policy file): the deterministic returns mislead on purpose.
    evals = [(5000, 100.0, "a"), (10000, 900.0, "b"), (15000, 334.0, "c"), (20000, 200.0, "d"),
             (25000, 990.0, "e"), (30000, 400.0, "f")]
    sampled = {"a": 90.0, "b": 480.0, "c": 250.0, "d": 420.0, "e": 1000.0, "f": 600.0}
    choice = recipes.select_levels(evals, _measure_from(sampled), published_expert=5000.0, finished=True,
                                   expert_window=3)
    expert = choice.levels["expert"]
    assert (expert.step, expert.mean_return, expert.deterministic_return) == (25000, 1000.0, 990.0)
    assert choice.expert_return == 1000.0 and "last 3 checkpoints" in choice.expert_source
    # 480 overshoots 45% of 1000 (b); c is 25% by the sampled measure though 33% deterministic.
    medium = choice.levels["medium"]
    assert (medium.step, medium.policy_file, medium.mean_return) == (15000, "c", 250.0)
    assert sorted(choice.measured) == [5000, 10000, 15000, 20000, 25000, 30000]
    assert choice.measured[15000].tolist() == [249.0, 251.0]


def test_select_levels_unfinished_cuts_the_band_from_the_published_expert_and_measures_lazily():
    evals = [(1, 0.0, "a"), (2, 0.0, "b"), (3, 0.0, "c"), (4, 0.0, "d")]
    calls: list[str] = []
    choice = recipes.select_levels(evals, _measure_from({"a": 10.0, "b": 300.0, "c": 500.0, "d": 900.0}, calls),
                                   published_expert=1000.0, finished=False, published_source="a paper")
    assert set(choice.levels) == {"medium"} and choice.levels["medium"].step == 2
    assert (choice.expert_return, choice.expert_source) == (1000.0, "a paper")
    assert calls == ["a", "b"]  # stops at the first in band; each checkpoint measured once
    nothing = recipes.select_levels(evals[:1], _measure_from({"a": 10.0}), 1000.0, finished=False)
    assert nothing.levels == {}
    # No checkpoint in 25-45%: D4RL's literal rule, the first to reach 1/3.
    jumpy = recipes.select_levels(evals[:3], _measure_from({"a": 100.0, "b": 900.0, "c": 800.0}), 1000.0,
                                  finished=False)
    assert jumpy.levels["medium"].step == 2


def test_select_levels_expert_ties_go_to_the_earliest_and_one_checkpoint_serves_both():
    evals = [(1, 5.0, "a"), (2, 5.0, "b")]
    choice = recipes.select_levels(evals, _measure_from({"a": 30.0, "b": 30.0}), 1000.0, finished=True)
    assert choice.levels["expert"].step == 1
    assert choice.levels["medium"].step == 1  # 30 is 100% of itself: the literal fallback (>= 1/3)


def test_select_levels_chooses_only_the_wanted_levels_and_measures_only_their_candidates():
    evals = [(1, 0.0, "a"), (2, 0.0, "b"), (3, 0.0, "c"), (4, 0.0, "d")]
    sampled = {"a": 10.0, "b": 300.0, "c": 900.0, "d": 1000.0}
    calls: list[str] = []
    expert_only = recipes.select_levels(evals, _measure_from(sampled, calls), 5000.0, finished=True,
                                        expert_window=2, wanted=("expert",))
    assert set(expert_only.levels) == {"expert"} and expert_only.levels["expert"].step == 4
    assert sorted(calls) == ["c", "d"] and sorted(expert_only.measured) == [3, 4]
    # Without "expert" a finished run still cuts the band from the published expert.
    medium_only = recipes.select_levels(evals, _measure_from(sampled), 1000.0, finished=True, wanted=("medium",))
    assert set(medium_only.levels) == {"medium"} and medium_only.levels["medium"].step == 2
    assert medium_only.expert_return == 1000.0
    with pytest.raises(ValueError, match="unknown behaviour level.*'exprt'"):
        recipes.select_levels(evals, _measure_from(sampled), 1000.0, finished=True, wanted=("exprt",))


def test_stitch_cuts_the_first_at_its_last_episode_end_and_caps_rows():
    first = _data([3, 4, 2])
    first.terminals[-1] = False  # its last episode is cut (no end): dropped, as stitch_dataset.py does
    second = _data([5, 5], start_id=0)
    out = recipes.stitch(first, second, max_rows=100)
    assert len(out) == 7 + 10
    np.testing.assert_array_equal(out.episode_ids, np.repeat([0, 1, 2, 3], [3, 4, 5, 5]))
    capped = recipes.stitch(first, second, max_rows=9)
    assert len(capped) == 9 and capped.timeouts[-1]


def test_episode_returns_follow_episode_order():
    np.testing.assert_array_equal(recipes.episode_returns(_data([3, 1, 2])), [3.0, 1.0, 2.0])


class _Walk:
    """A 1-d env: obs = position, reward = action, ends (terminal) past |x| > 3 or after 1000."""

    def reset(self, seed=None):
        self.x = float(np.random.default_rng(seed).uniform(-0.5, 0.5))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += float(action[0])
        return np.array([self.x], np.float32), float(action[0]), abs(self.x) > 3, False, {}

    def close(self):
        pass


def test_rollout_keeps_whole_episodes_then_cuts_at_steps():
    data = recipes.rollout(lambda obs: np.full((1, 1), 0.5, np.float32), _Walk(), steps=20, seed=0)
    assert len(data) == 20
    ends = np.flatnonzero(data.terminals | data.timeouts)
    assert data.terminals[:-1].sum() == len(ends) - 1 and data.timeouts[-1]
    assert np.all(np.diff(data.episode_ids) >= 0)
    inside = data.episode_ids[1:] == data.episode_ids[:-1]
    np.testing.assert_array_equal(data.next_observations[:-1][inside], data.observations[1:][inside])
    again = recipes.rollout(lambda obs: np.full((1, 1), 0.5, np.float32), _Walk(), steps=20, seed=0)
    np.testing.assert_array_equal(data.observations, again.observations)


def test_behaviour_policy_is_sacs_acting_part(tmp_path):
    agent = SAC(4, 2, SACConfig(**SMALL), seed=3)
    save_file(agent.policy_state(), tmp_path / "p.safetensors")
    policy = recipes.BehaviourPolicy.load(tmp_path / "p.safetensors", 4, 2, seed=0)
    obs = np.random.default_rng(0).standard_normal((6, 4)).astype(np.float32)
    np.testing.assert_array_equal(policy.act(obs), agent.act(obs))
    samples = policy.sample(obs)
    assert samples.shape == (6, 2) and np.all(np.abs(samples) <= 1) and not np.array_equal(samples, agent.act(obs))
    with pytest.raises(ValueError, match="behaviour policy"):
        recipes.BehaviourPolicy(agent.state_dict(), 4, 2)


def test_dataset_level_names():
    assert lib.dataset_level("hopper-medium-replay") == ("hopper", "medium-replay")
    assert lib.dataset_level("halfcheetah-medium-expert") == ("halfcheetah", "medium-expert")
    assert lib.dataset_level("hopper-random") is None and lib.dataset_level("maze2d-medium") is None


# ---------------------------------------------------------------- the nine tasks

def test_the_nine_datasets_are_registered_with_references():
    for name in NINE:
        task = get_task(name)
        assert task.family == "mujoco" and task.episode_steps == 1000
        assert "random" in task.reference_scores and "expert_published" in task.reference_scores
        assert task.data_recipe.startswith(name + "@")
    assert get_task("hopper-medium-expert").default_steps == 2_000_000
    assert get_task("hopper-medium").default_steps == 1_000_000


@pytest.fixture
def nothing_trained(tmp_path, monkeypatch):
    """Shipped folders holding each env's provenance.json (its measured step rate) but no level."""
    shipped = tmp_path / "shipped"
    for env in recipes.BEHAVIOUR_ENVS:
        (shipped / env).mkdir(parents=True)
        provenance = lib.shipped_folder(env) / "provenance.json"
        if provenance.is_file():
            (shipped / env / "provenance.json").write_bytes(provenance.read_bytes())
    monkeypatch.setattr(lib, "SHIPPED", shipped)
    return shipped


def test_untrained_level_fails_at_once_saying_how_long_training_takes(nothing_trained):
    for name in NINE:
        with pytest.raises(lib.BehaviourNotTrained, match=r"not trained yet.*takes about [0-9.]+ h.*--train-behaviour"):
            TASKS[name].generate(1000, 0, 0.0)
    with pytest.raises(lib.BehaviourNotTrained, match=r"measured by the shipped hopper run on "):
        TASKS["hopper-expert"].generate(1000, 0, 0.0)


def test_cli_refuses_an_untrained_level_without_partial_file(tmp_path, nothing_trained):
    from opal_pipeline.cli import app

    out = tmp_path / "out" / "x.parquet"
    out.parent.mkdir()
    result = CliRunner().invoke(app, ["datasets", "build", "halfcheetah-expert", "--out", str(out), "--steps", "100"])
    assert result.exit_code == 2
    assert "not trained yet" in result.output and "takes about" in result.output
    assert not out.exists() and list(out.parent.iterdir()) == []


def test_cli_lists_the_nine():
    from opal_pipeline.cli import app

    result = CliRunner().invoke(app, ["datasets", "list"])
    assert result.exit_code == 0
    assert all(name in result.output for name in NINE)
    lines = {line.split()[0]: line for line in result.output.splitlines() if line.strip()}
    for name in NINE:  # each level says whether it can be built, and a buffer its own size
        env, level = lib.dataset_level(name)
        lacking = lib.missing(env, level, lib.shipped_folder(env))
        assert ("not trained" in lines[name]) == bool(lacking), lines[name]
        if level == "medium-replay" and not lacking:
            rows = len(lib.build(env, level, 10**7, 0))
            assert f"{rows:,} (buffer)" in lines[name], lines[name]


# ---------------------------------------------------------------- stage, level folders

@pytest.mark.slow
@pytest.mark.mujoco
def test_behaviour_stage_resumes_and_its_folder_builds_every_level(tmp_path):
    from opal_pipeline.stages import behaviour

    params = behaviour.behaviour_params("hopper", 0, sac=SMALL, online=TINY_ONLINE)
    partial = behaviour.make_run(params, behaviour.checkpoint_folder(tmp_path, params)).run(stop_after_s=0.0)
    assert 0 < partial.step < 300
    # Finished runs take "the expert's return" from their own last evaluation, so the tiny run
    # reaches medium (at the latest at that evaluation, >= 1/3 of itself).
    from opal_pipeline.orchestration.dag import Node
    from opal_pipeline.orchestration.execute import execute_node

    node = Node("behaviour", params, {}, 1, "hopper-behaviour", behaviour.behaviour_key(params))
    outcome = execute_node(str(tmp_path), node)
    assert outcome.status == "computed", outcome.error
    from opal_pipeline.store.artifact_store import ArtifactStore

    folder = ArtifactStore(tmp_path).open("behaviour", node.key).path
    progress = json.loads((folder / "progress.json").read_text())
    assert progress["evaluations"][0]["step"] == partial.step  # the first checkpoint was kept, not redone
    assert progress["step"] == 300 and set(lib.read_levels(folder)) == {"medium", "expert"}
    replay = lib.build("hopper", "medium-replay", 10**6, 0, folder)
    assert len(replay) == lib.read_levels(folder)["medium"]["step"]
    medium = lib.build("hopper", "medium", 150, 0, folder)
    assert len(medium) == 150
    both = lib.build("hopper", "medium-expert", 300, 0, folder)
    assert len(both) == 300 and (both.terminals | both.timeouts)[:150].any()
    assert execute_node(str(tmp_path), node).status == "cached"


@pytest.mark.slow
@pytest.mark.mujoco
def test_cli_train_behaviour_trains_in_the_store_then_builds(tmp_path, monkeypatch):
    from opal_pipeline.cli import app
    from opal_pipeline.stages import behaviour

    tiny = behaviour.behaviour_params("hopper", 0, sac=SMALL, online=TINY_ONLINE)
    monkeypatch.setattr(behaviour, "behaviour_params", lambda env: tiny)
    monkeypatch.setattr(lib, "SHIPPED", tmp_path / "nothing-shipped")  # hopper's expert is shipped now
    out = tmp_path / "expert.parquet"
    args = ["datasets", "build", "hopper-expert", "--out", str(out), "--steps", "200", "--train-behaviour",
            "--store", str(tmp_path / "store")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert out.is_file() and "200 transitions" in result.output
    assert behaviour.checkpoint_folder(tmp_path / "store", tiny).is_dir()


def test_choosing_levels_anew_keeps_the_trained_runs_folder():
    """Stage v2 chose levels differently from v1 but the SAC run is the same: its checkpoint
    folder keeps v1's name (hopper's committed run and provenance), its published key moves."""
    from opal_pipeline.stages import behaviour

    params = behaviour.behaviour_params("hopper")
    assert behaviour.checkpoint_folder(Path("s"), params).name == lib.read_provenance(
        lib.shipped_folder("hopper"))["stage_key"]
    assert behaviour.behaviour_key(params) != behaviour.training_key(params)


@pytest.mark.slow
@pytest.mark.mujoco
def test_export_ships_a_runs_levels_with_their_provenance(tmp_path):
    """What scripts/train_behaviour.py --export writes: the level folder plus provenance.json
    naming the command, the machine, and each level's sampled-action return against its band."""
    from opal_pipeline.stages import behaviour

    params = behaviour.behaviour_params("hopper", 0, sac=SMALL, online=TINY_ONLINE)
    behaviour.make_run(params, behaviour.checkpoint_folder(tmp_path, params)).run()
    out = tmp_path / "shipped"
    provenance = behaviour.export_levels(tmp_path, params, out, "train it so", "a test CPU x2")
    assert provenance["finished"] and provenance["cpu"] == "a test CPU x2"
    assert provenance["train_command"] == "train it so" and provenance["steps"] == 300
    assert set(provenance["levels"]) == {"medium", "expert"} == set(lib.read_levels(out))
    medium = provenance["levels"]["medium"]
    assert medium["eval_episodes"] == recipes.SELECTION_EPISODES
    assert medium["in_band"] == (medium["band"][0] <= medium["eval_return"] <= medium["band"][1])
    assert provenance["selection_rule"] == behaviour.SELECTION_RULE
    assert provenance["stage_key"] == behaviour.checkpoint_folder(tmp_path, params).name
    assert provenance["levels"]["expert"]["band"] is None
    assert json.loads((out / "provenance.json").read_text()) == json.loads(json.dumps(provenance))
    assert len(lib.build("hopper", "medium-replay", 10**6, 0, out)) == medium["step"]


@pytest.mark.slow
@pytest.mark.mujoco
def test_add_levels_adds_another_runs_expert_and_keeps_the_shipped_medium(tmp_path):
    """scripts/train_behaviour.py --export --add expert: a folder shipping medium alone (from one
    run) gains the expert of another run; its medium, buffer and band stay byte for byte."""
    from opal_pipeline.stages import behaviour

    first = behaviour.behaviour_params("hopper", 0, sac=SMALL, online=TINY_ONLINE)
    second = behaviour.behaviour_params("hopper", 1, sac=SMALL, online=TINY_ONLINE)
    for params in (first, second):
        behaviour.make_run(params, behaviour.checkpoint_folder(tmp_path, params)).run()
    out = tmp_path / "shipped"
    behaviour.export_levels(tmp_path, first, out, "train the first", "CPU one x2")
    for name in ("levels.json", "provenance.json"):  # as a folder shipped before its run finished
        record = json.loads((out / name).read_text())
        del record["levels"]["expert"]
        (out / name).write_text(json.dumps(record, indent=1, sort_keys=True))
    (out / "policy-expert.safetensors").unlink()
    kept = {name: (out / name).read_bytes() for name in ("policy-medium.safetensors", "medium-replay.parquet")}
    before = json.loads((out / "provenance.json").read_text())

    provenance = behaviour.add_levels(tmp_path, second, out, ("expert",), "train the second", "CPU two x2")
    assert {name: (out / name).read_bytes() for name in kept} == kept
    assert provenance["levels"]["medium"] == before["levels"]["medium"]
    assert provenance["expert_return_used"] == before["expert_return_used"]
    assert provenance["train_command"] == "train the first" and provenance["cpu"] == "CPU one x2"
    expert = provenance["levels"]["expert"]
    run = expert["run"]
    assert (run["train_command"], run["cpu"], run["finished"]) == ("train the second", "CPU two x2", True)
    assert run["stage_key"] == behaviour.checkpoint_folder(tmp_path, second).name != before["stage_key"]
    assert expert["band"] is None and expert["eval_episodes"] == recipes.SELECTION_EPISODES
    assert str(expert["step"]) in run["measured"] and len(run["measured"]) <= recipes.EXPERT_WINDOW
    assert lib.read_levels(out)["expert"]["run"] == run["stage_key"]
    assert json.loads((out / "progress-expert.json").read_text())["step"] == 300
    assert json.loads((out / "provenance.json").read_text()) == json.loads(json.dumps(provenance))
    both = lib.build("hopper", "medium-expert", 200, 0, out)
    assert len(both) == 200

    snapshot = {path.name: path.read_bytes() for path in out.iterdir()}
    with pytest.raises(ValueError, match="already holds expert"):
        behaviour.add_levels(tmp_path, second, out, ("expert",), "again", "CPU two x2")
    assert {path.name: path.read_bytes() for path in out.iterdir()} == snapshot
    with pytest.raises(ValueError, match="only 'expert' can be added"):
        behaviour.add_levels(tmp_path, second, out, ("medium",), "again", "CPU two x2")
    with pytest.raises(ValueError, match="no levels.json"):
        behaviour.add_levels(tmp_path, second, tmp_path / "empty", ("expert",), "x", "y")


# ---------------------------------------------------------------- shipped weights

SHIPPED = [(env, level) for env in recipes.BEHAVIOUR_ENVS
           for level, info in lib.read_provenance(lib.shipped_folder(env)).get("levels", {}).items()]


@pytest.mark.mujoco
@pytest.mark.parametrize("env,level", SHIPPED)
def test_shipped_weights_load_and_return_in_their_band(env, level):
    """The shipped policy, sampled as the data are, returns what provenance.json recorded: the
    mean of 10 fresh episodes lies within 3 standard errors of the export's 50-episode mean."""
    provenance = lib.read_provenance(lib.shipped_folder(env))
    info = provenance["levels"][level]
    assert provenance["train_command"] and provenance["training_wall_s"] > 0
    if info["band"] is not None:  # medium: whether the export's mean lies in 25-45% is recorded
        assert info["in_band"] == (info["band"][0] <= info["eval_return"] <= info["band"][1])
    spec = recipes.get_behaviour_env(env)
    policy = lib.policy(env, level, lib.shipped_folder(env), seed=1)
    from opal_pipeline.evaluation.rollouts import rollout_returns

    returns = rollout_returns(lambda seed: spec.make_env(), policy.sample, info["check_episodes"], 100, 1000).returns
    low, high = info["check_band"]
    assert low <= returns.mean() <= high, (returns, info["check_band"])


@pytest.mark.mujoco
@pytest.mark.parametrize("env", ["hopper", "halfcheetah"])
def test_medium_expert_ends_with_the_expert_dataset_itself(env):
    """medium-expert's second half is the expert rollout of the same seed, row for row, so the
    authors' buffer (the last 50,000 transitions) of ENV-medium-expert is ENV-expert's: the
    reason their GT and Zero policies score the same to the last digit (Hopper in session 19,
    HalfCheetah in session 26; docs/results/analysis/medium-expert-buffer.md)."""
    both = lib.build(env, "medium-expert", 300, 0)
    expert = lib.build(env, "expert", 150, 0)
    assert len(both) <= 300 and len(expert) == 150
    for name in ("observations", "actions", "next_observations", "gt_rewards", "terminals", "timeouts"):
        assert np.array_equal(getattr(both, name)[-150:], getattr(expert, name)), name
    medium = lib.build(env, "medium", 150, 0)
    assert not np.array_equal(both.observations[:10], expert.observations[:10])
    assert np.array_equal(both.observations[:10], medium.observations[:10])


def test_something_is_shipped_or_the_note_says_why():
    """Hopper's and HalfCheetah's medium and expert levels and Walker2d's medium are shipped
    (issue 22); if one is removed this fails loudly."""
    expected = {("hopper", "medium"), ("hopper", "expert"), ("halfcheetah", "medium"), ("halfcheetah", "expert"),
                ("walker2d", "medium")}
    assert expected <= set(SHIPPED)


@pytest.mark.slow
@pytest.mark.mujoco
def test_behaviour_candidates_rolls_out_each_checkpoint_with_sampled_actions(tmp_path):
    """scripts/behaviour_candidates.py on a tiny run's checkpoint folder: one row per evaluation
    in the step range, the run's own deterministic mean beside the sampled one."""
    import csv
    import importlib.util

    from opal_pipeline.rl.online import Progress
    from opal_pipeline.stages import behaviour

    root = Path(__file__).resolve().parents[2]
    params = behaviour.behaviour_params("hopper", 0, sac=SMALL, online=TINY_ONLINE)
    folder = behaviour.checkpoint_folder(tmp_path / "store", params)
    behaviour.make_run(params, folder).run()
    spec = importlib.util.spec_from_file_location("behaviour_candidates", root / "scripts" / "behaviour_candidates.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "candidates.csv"
    evaluations = Progress.read(folder).evaluations[:2]  # evaluations land at episode ends, not on round steps
    to_step = str(evaluations[-1].step)
    assert script.main(["hopper", str(folder), "--to-step", to_step, "--episodes", "2", "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [int(r["step"]) for r in rows] == [e.step for e in evaluations] and len(rows) == 2
    assert [float(r["deterministic_mean"]) for r in rows] == [round(e.mean, 1) for e in evaluations]
    assert all(r["sampled_episodes"] == "2" and float(r["sampled_std"]) >= 0 for r in rows)
    with pytest.raises(SystemExit):
        script.main(["hopper", str(tmp_path)])  # no progress.json there
