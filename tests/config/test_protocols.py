"""The `protocol` workflow key: presets under the workflow, overrides recorded, bad names refused."""

from __future__ import annotations

import json

import pytest

from opal_pipeline.config.protocols import PAPER_AWR, PAPER_PRESET, PROTOCOLS
from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.config.yaml_source import ConfigError

# bc, not awr: the grid's algorithms are validated, and AWRConfig learns the paper's AWR keys
# (actor_hidden, ...) on the `stacked` branch; rl.params.awr still resolves as a plain dict.
BASE = "tasks: [maze2d-umaze]\nmethods: [random]\nalgorithms: [bc]\nseeds: [0]\n"


def write(tmp_path, text: str):
    path = tmp_path / "wf.yaml"
    path.write_text(text)
    return path


def test_default_protocol_is_opal_and_keeps_the_defaults(tmp_path):
    sweep = load_sweep(write(tmp_path, BASE))
    assert sweep.protocol == "opal" and sweep.protocol_overrides == ()
    s = sweep.settings["maze2d-umaze"]
    assert s.reward.learning_rate == 1e-4 and s.reward.rationality == 10.0 and s.reward.remove_queried
    assert s.reward.entropy_base == pytest.approx(2.718281828459045)
    assert s.rl.replay_buffer is None and s.rl.params == {}
    assert PROTOCOLS["opal"] == {}


def test_paper_preset_resolves_the_authors_values(tmp_path):
    sweep = load_sweep(write(tmp_path, BASE), ["protocol=paper"])
    assert sweep.protocol == "paper" and sweep.protocol_overrides == ()
    resolved = json.loads(json.dumps(sweep.resolved()))
    assert resolved["protocol"] == "paper"
    s = resolved["settings"]["maze2d-umaze"]
    awr = s["rl"]["params"]["awr"]
    assert awr["actor_hidden"] == [128, 64] and awr["critic_hidden"] == [128, 64]
    assert awr["optimizer"] == "sgd" and awr["momentum"] == 0.9
    assert awr["actor_lr"] == 5e-05 and awr["critic_lr"] == 0.01
    assert awr["critic_steps"] == 500 and awr["actor_steps"] == 1000
    assert s["rl"]["replay_buffer"] == 50000 and s["rl"]["normalize_reward"] is False and s["rl"]["batch_size"] == 256
    r = s["reward"]
    assert r["rationality"] == 10.0 and r["entropy_base"] == 2.0 and r["learning_rate"] == 5e-05
    assert r["fresh_optimizer"] and r["member_initial_pairs"] and not r["remove_queried"]
    assert r["dropout_mask"] == "per_pair" and r["dropout_passes"] == 30 and r["dropout"] == 0.5
    assert r["dropout_output"] == "relu"
    assert (r["initial_pairs"], r["queries_per_round"]) == (5, 1)  # the maze schedule of section 5
    q = s["queries"]
    assert (q["pool_fraction"], q["pool_layout"], q["pool_snippets"], q["pool_pairs"]) == (0.1, "consecutive", 2000, 10000)


def test_mujoco_task_keeps_its_own_schedule_under_paper(tmp_path):
    sweep = load_sweep(write(tmp_path, BASE.replace("maze2d-umaze", "halfcheetah-random")), ["protocol=paper"])
    r = sweep.settings["halfcheetah-random"].reward
    assert (r.initial_pairs, r.queries_per_round) == (50, 10) and r.learning_rate == 5e-5


def test_explicit_settings_win_and_are_recorded(tmp_path):
    text = BASE + "protocol: paper\nreward:\n  rationality: 1.0\nrl:\n  replay_buffer: null\n"
    sweep = load_sweep(write(tmp_path, text), ["overrides.maze2d-umaze.reward.learning_rate=0.001"])
    s = sweep.settings["maze2d-umaze"]
    assert s.reward.rationality == 1.0 and s.rl.replay_buffer is None and s.reward.learning_rate == 1e-3
    assert sweep.protocol_overrides == ("reward.learning_rate", "reward.rationality", "rl.replay_buffer")
    assert sweep.resolved()["protocol_overrides"] == list(sweep.protocol_overrides)


def test_per_task_override_of_one_task_is_prefixed(tmp_path):
    text = BASE.replace("[maze2d-umaze]", "[maze2d-umaze, maze2d-medium]") + "protocol: paper\n"
    sweep = load_sweep(write(tmp_path, text), ["overrides.maze2d-medium.reward.rationality=2.0"])
    assert sweep.protocol_overrides == ("maze2d-medium:reward.rationality",)


def test_awr_preset_keys_count_only_when_awr_is_in_the_grid(tmp_path):
    text = BASE + "protocol: paper\nrl:\n  params:\n    awr:\n      momentum: 0.5\n"
    assert load_sweep(write(tmp_path, text)).protocol_overrides == ()


def test_unknown_protocol_is_refused_with_file_line_and_names(tmp_path):
    path = write(tmp_path, BASE + "protocol: papr\n")
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    message = str(err.value)
    assert f"{path}:5" in message and "'protocol'" in message and "papr" in message
    assert "did you mean 'paper'" in message and "opal, paper" in message
    with pytest.raises(ConfigError, match="expected one of opal, paper"):
        load_sweep(write(tmp_path, BASE), ["protocol=[1]"])


def test_preset_keys_are_schema_fields():
    from opal_pipeline.config.schema import StageSettings
    from opal_pipeline.config.validate import Where, build

    preset = {k: v for k, v in PAPER_PRESET.items()}
    preset["rl"] = {k: v for k, v in preset["rl"].items() if k != "params"}
    build(StageSettings, preset, Where("preset", {}))  # every key exists and validates
    assert set(PAPER_AWR) >= {"actor_hidden", "critic_hidden", "optimizer", "momentum", "actor_lr", "critic_lr",
                              "critic_steps", "actor_steps"}


def test_paper_rounds_and_awr_iterations_per_task(tmp_path):
    text = BASE.replace("[maze2d-umaze]", "[maze2d-umaze, maze2d-medium, halfcheetah-random, hopper-random]")
    sweep = load_sweep(write(tmp_path, text), ["protocol=paper"])
    got = {t: (s.reward.rounds, s.rl.updates) for t, s in sweep.settings.items()}
    assert got == {"maze2d-umaze": (5, 400), "maze2d-medium": (10, 400), "halfcheetah-random": (15, 1000),
                   "hopper-random": (15, 400)}
    assert sweep.settings["maze2d-medium"].dataset.steps == 2_000_000  # D4RL's size, a task default
    medium = sweep.settings["maze2d-medium"].queries  # the authors' N / 50 // 10 snippets, 5 pairs each
    assert (medium.pool_snippets, medium.pool_pairs) == (4000, 20000)
    assert sweep.protocol_overrides == ()
    one = load_sweep(write(tmp_path, text + "rl:\n  updates: 400\n"), ["protocol=paper"])
    assert one.protocol_overrides == ("halfcheetah-random:rl.updates",)  # the workflow's 400 wins there


def test_d4rl_levels_take_their_environments_rounds_and_iterations(tmp_path):
    """The paper's N goes by environment: hopper-medium runs 15 rounds as hopper-random does
    (it ran 10, the schema default, before this preset existed)."""
    from opal_pipeline.data.tasks import TASKS

    levels = [t for t in TASKS if t.split("-")[0] in ("hopper", "halfcheetah", "walker2d") and not t.endswith("-random")]
    assert {"hopper-medium", "hopper-medium-replay", "halfcheetah-medium", "walker2d-medium-replay"} <= set(levels)
    text = BASE.replace("[maze2d-umaze]", "[" + ", ".join(levels) + "]")
    sweep = load_sweep(write(tmp_path, text), ["protocol=paper"])
    got = {t: (s.reward.rounds, s.rl.updates) for t, s in sweep.settings.items()}
    assert got == {t: (15, 400 if t.startswith("hopper") else 1000) for t in levels}
    assert sweep.protocol_overrides == ()


def test_tiny_workflow_under_paper_records_what_it_shrinks(tiny_workflow):
    sweep = load_sweep(tiny_workflow, ["protocol=paper", "algorithms=[bc]"])
    assert {"reward.rounds", "rl.updates", "rl.batch_size", "queries.pool_snippets"} <= set(sweep.protocol_overrides)
    assert sweep.settings["maze2d-umaze"].reward.rationality == 10.0  # the rest of the preset holds
