"""Protocols: named presets of settings layered under a workflow's own sections.

`protocol: paper` runs OPAL the way its authors' released code does (danielshin1/oprl,
D4RL's maze2d generator, Peng's AWR); `protocol: opal` (the default) keeps opal-pipe's own
defaults. docs/protocol.md gives every setting with its source (paper section, file:line).

Layers, lowest first: schema defaults, the task's defaults, the protocol's preset, the
workflow's sections, the workflow's per-task overrides. An explicit workflow setting that
differs from its protocol's preset is allowed; its dotted key is recorded
(`SweepConfig.protocol_overrides`) and tagged on the MLflow parent run
(`opal.protocol.overrides`), so no number passes as "paper protocol" when it is not.
"""

from __future__ import annotations

import copy
import difflib
from typing import Any

from opal_pipeline.config.validate import Where
from opal_pipeline.config.yaml_source import ConfigError
from opal_pipeline.rl.awr import PAPER_PARAMS

PAPER_AWR: dict[str, Any] = dict(PAPER_PARAMS)
"""The authors' AWR settings: rl/awr.PAPER_PARAMS (file:line evidence in docs/protocol.md)."""

PAPER_PRESET: dict[str, Any] = {
    "queries": {
        "snippet_length": 50,        # utils.generate_novice_demos(traj_length=50)
        "pool_snippets": 2000,       # N / 50 // 10 consecutive snippets ...
        "pool_pairs": 10000,         # ... and 5 pairs per snippet
        "pool_fraction": 0.1,        # the snippets tile the first 10% of the dataset
        "pool_layout": "consecutive",
    },
    "reward": {
        "hidden_sizes": [512, 256, 128, 64, 32],
        "ensemble_size": 7,
        "dropout": 0.5,
        "dropout_passes": 30,
        "dropout_mask": "per_pair",  # one mask per pass, shared by both snippets of a pair
        "dropout_output": "relu",    # DropoutNet ends in F.relu (utils.py:477): rewards >= 0
        "dropout_dead_head": "keep",  # PyTorch's default init, dead or alive (redraw: a deviation)
        "initial_epochs": 5,
        "epochs_per_round": 1,
        "batch_size": 1,
        "learning_rate": 5.0e-5,
        "weight_decay": 0.0,
        "fresh_optimizer": True,     # a new Adam each round
        "member_initial_pairs": True,  # each member draws its own initial pairs
        "remove_queried": False,     # queried pairs stay in the pool
        "rationality": 10.0,         # info gain: beta = 10 ...
        "entropy_base": 2.0,         # ... entropies in bits
    },
    "rl": {
        "batch_size": 256,
        "normalize_reward": False,
        "replay_buffer": 50000,
        "params": {"awr": PAPER_AWR},
    },
}

# Rounds and AWR iterations go by environment in the paper ("15 for Hopper and Halfcheetah"),
# not by dataset, so the D4RL-recipe levels (issue 22) take their env's. Walker2d is not in the
# paper; by its rule (N "based on the size of the dimension of observation space") it takes
# HalfCheetah's, whose observations are as wide (17).
_HOPPER: dict[str, Any] = {"reward": {"rounds": 15}, "rl": {"updates": 400}}
_HALFCHEETAH: dict[str, Any] = {"reward": {"rounds": 15}, "rl": {"updates": 1000}}
_D4RL_LEVELS = ("medium", "medium-replay", "medium-expert", "expert")

PAPER_TASK_PRESETS: dict[str, dict[str, Any]] = {
    # Rounds N: Table 2's caption (umaze 5, medium 10, HalfCheetah 15; hopper 15 in the
    # appendix's AWR/CQL table). AWR iterations: appendix ("400 ... Maze2D-Umaze, Maze2D-Medium,
    # and Hopper", "1000 ... Halfcheetah"); rl.updates counts AWR iterations (CONTRACT-RL).
    "maze2d-umaze": {"reward": {"rounds": 5}, "rl": {"updates": 400}},
    # The authors' pool is N / 50 // 10 snippets and 5 pairs each: 4,000 / 20,000 on medium's 2M.
    "maze2d-medium": {"reward": {"rounds": 10}, "rl": {"updates": 400},
                      "queries": {"pool_snippets": 4000, "pool_pairs": 20000}},
    "halfcheetah-random": _HALFCHEETAH,
    "hopper-random": _HOPPER,
    **{f"hopper-{level}": _HOPPER for level in _D4RL_LEVELS},
    **{f"halfcheetah-{level}": _HALFCHEETAH for level in _D4RL_LEVELS},
    "walker2d-medium-replay": _HALFCHEETAH,
}
"""The paper's per-task settings, layered over PAPER_PRESET for that task."""

PROTOCOLS: dict[str, dict[str, Any]] = {
    "opal": {},  # opal-pipe's own defaults (schema.py and the tasks' defaults)
    "paper": PAPER_PRESET,
}
TASK_PRESETS: dict[str, dict[str, dict[str, Any]]] = {"opal": {}, "paper": PAPER_TASK_PRESETS}
DEFAULT_PROTOCOL = "opal"


def protocol_preset(name: Any, task: str, where: Where) -> dict[str, Any]:
    """The sections preset of protocol `name` for `task` (a deep copy: the protocol's own
    settings, then its per-task ones); ConfigError (file:line, the names that exist) for an
    unknown name."""
    check_protocol(name, where)
    return deep_merge(PROTOCOLS[name], TASK_PRESETS[name].get(task, {}))


def check_protocol(name: Any, where: Where) -> str:
    """`name` if it names a protocol; ConfigError naming the file, line and the protocols."""
    if not isinstance(name, str) or name not in PROTOCOLS:
        close = difflib.get_close_matches(str(name), list(PROTOCOLS), n=1, cutoff=0.5)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise ConfigError(f"{where.describe()}: unknown protocol {name!r}; {hint}"
                          f"expected one of {', '.join(PROTOCOLS)}")
    return name


def deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of `base` with `top` merged into it, mapping by mapping (top wins)."""
    merged = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _leaves(tree: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """[(key path, value)] of every non-mapping value of a nested mapping."""
    out = []
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, (*prefix, key))
        else:
            out.append(((*prefix, key), value))
    return out


def _lookup(tree: Any, path: tuple[str, ...]) -> Any:
    for part in path:
        if not isinstance(tree, dict) or part not in tree:
            return _MISSING
        tree = tree[part]
    return tree


_MISSING = object()


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def protocol_overrides(presets: dict[str, dict[str, Any]], resolved: dict[str, dict[str, Any]],
                       algorithms: tuple[str, ...]) -> tuple[str, ...]:
    """Sorted dotted keys of the presets whose value the resolved sections differ from.

    presets, resolved: task -> sections (the protocol's preset for the task; as_dict of its
    StageSettings). A per-algorithm key (rl.params.awr.*) counts only when that algorithm is
    in the grid. A key is prefixed `TASK:` when only some of the tasks that preset it differ.
    """
    found: set[str] = set()
    keys = {path for preset in presets.values() for path, _ in _leaves(preset)}
    for path in sorted(keys):
        if path[:2] == ("rl", "params") and path[2] not in algorithms:
            continue
        having = [t for t in resolved if _lookup(presets[t], path) is not _MISSING]
        differing = [t for t in having if not _same(_lookup(resolved[t], path), _lookup(presets[t], path))]
        dotted = ".".join(path)
        if differing and len(differing) == len(having):
            found.add(dotted)
        else:
            found.update(f"{task}:{dotted}" for task in differing)
    return tuple(sorted(found))
