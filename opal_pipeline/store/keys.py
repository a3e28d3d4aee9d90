"""Stage keys: what makes a cached artifact trustworthy.

key = sha256 of the canonical JSON of {stage name, stage version, the resolved params that
stage reads, the keys of its inputs}. Upstream keys chain, so a change anywhere reruns
exactly what lies below it.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace; floats as Python writes them (repr, exact)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def stage_key(name: str, version: int, params: Mapping[str, Any], inputs: Mapping[str, str]) -> str:
    """The 64-hex-digit key of one stage run; `inputs` maps input role -> upstream key."""
    payload = {"stage": name, "version": version, "params": params, "inputs": dict(inputs)}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def file_sha256(path, chunk_bytes: int = 1 << 22) -> str:
    """Content hash of one file, read in 4 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(chunk_bytes):
            digest.update(chunk)
    return digest.hexdigest()


def derive_seed(*parts: Any) -> int:
    """A 31-bit seed from any JSON-able parts, e.g. (experiment seed, stage name)."""
    digest = hashlib.sha256(canonical_json(list(parts)).encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


FIXED_OFFSETS = {
    "rl/minibatches": 1,  # rl/trainer.minibatch_seed: a policy's minibatch generator
    "rl/actions": 0x9E3779B9,  # SAC, CQL, BCQ, BEAR: the generator of sampled actions
    "reward/trainer": 1,  # the preference trainer's minibatch order and dropout masks
    "reward/scoring": 2,  # posterior samples when queries are scored
    "reward/correlation_sample": 3,  # the transitions reward/gt_correlation is measured on
}
"""The sub-seeds the code has always used, by purpose: seed + offset. They stay as they are,
since changing one changes every artifact of its stage (and would need a stage version)."""


def sub_seed(seed: int, purpose: str) -> int:
    """The seed of one purpose within a seeded thing (a policy, a reward model): the fixed
    offset of `FIXED_OFFSETS`, or, for any new purpose, derive_seed(seed, purpose)."""
    offset = FIXED_OFFSETS.get(purpose)
    return seed + offset if offset is not None else derive_seed(seed, purpose)
