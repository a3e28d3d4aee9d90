"""Run one DAG node against the store: take it from the store, or compute and publish it.

This function is what a Ray task (or the serial executor) runs; it imports no Ray itself.
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch

from opal_pipeline.orchestration.dag import Node
from opal_pipeline.orchestration.faults import maybe_crash
from opal_pipeline.orchestration.progress import ProgressEvent, Sink, StageReporter
from opal_pipeline.preference.labelers import Labeler
from opal_pipeline.rl.device import pick_device
from opal_pipeline.stages.base import METRICS_FILE, StageContext, StageOutput, is_out_of_memory
from opal_pipeline.stages.registry import STAGES
from opal_pipeline.store.artifact_store import ArtifactStore
from opal_pipeline.store.locks import claim_stage

# The stage that produces each input role.
ROLE_STAGE = {"transitions": "transitions", "dataset": "dataset", "pool": "query_pool", "reward": "reward", "rewards": "relabel",
              "policy": "policy"}


@dataclass
class NodeOutcome:
    """status: computed | cached | failed; output: the stage's metrics (also for cached nodes)."""

    key: str
    stage: str
    status: str
    wall_s: float = 0.0
    output: StageOutput = field(default_factory=StageOutput)
    artifact: str = ""
    error: str = ""
    notes: list[str] = field(default_factory=list)  # lines for the sweep's log (a group's splits)


def node_device(node: Node) -> str:
    """Where the node computes: the CPU unless its stage can use a GPU and `rl.device`
    (node.options["device"]) allows one: "auto" takes a visible GPU (rl/device.pick_device),
    "cuda" insists on one."""
    stage = STAGES[node.stage]
    wanted = node.options.get("device", "auto")
    if wanted == "cpu" or not stage.gpu:
        return "cpu"
    if wanted == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"rl.device is 'cuda' but this worker sees no GPU (CUDA_VISIBLE_DEVICES="
                           f"{os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')}); use rl.device: auto or cpu")
    return "cuda" if wanted == "cuda" else pick_device(stage.gpu)


def failure_message(node: Node, err: BaseException) -> str:
    """The headline of a failed node (out of memory says which cell and what to lower)."""
    if is_out_of_memory(err):
        return (f"out of memory in stage '{node.stage}' of {node.label}: {err} "
                f"(lower this cell's sizes, e.g. batch or network widths, or give it more memory)")
    return f"{type(err).__name__}: {err}"


def user_frame(err: BaseException) -> str:
    """'file:line in function' of the innermost frame outside opal-pipe and installed packages
    (a user's supervisor, their dataset loader), through chained causes; '' when none."""
    package = str(Path(__file__).resolve().parents[1])
    seen: set[int] = set()
    found = ""
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        for frame in traceback.extract_tb(err.__traceback__):
            path = str(Path(frame.filename).resolve()) if frame.filename[:1] != "<" else frame.filename
            if not path.startswith(package) and "site-packages" not in path and "/lib/python" not in path \
                    and frame.filename[:1] != "<":
                found = f"{frame.filename}:{frame.lineno} in {frame.name}"
        err = err.__cause__ or err.__context__
    return found


def failure_text(node: Node, err: BaseException) -> str:
    """The outcome's error: the headline, the user's own frame if any, then the full traceback."""
    headline = failure_message(node, err)
    where = user_frame(err)
    return headline + (f"\n  your code: {where}" if where else "") + "\n" + traceback.format_exc()


def say_waiting(node: Node, lease: dict, progress: Sink | None) -> None:
    """Say on the terminal (and in the live view's note) that another driver computes `node`."""
    note = (f"computed by another driver (pid {lease.get('pid', '?')} on {lease.get('host', '?')}); "
            "waiting for its manifest")
    print(f"{node.stage} {node.label}: {note}", flush=True)
    if progress is not None:
        progress(ProgressEvent(node.key, note=note))


def execute_node(store_root: str, node: Node, labeler_for: Callable[[Path, dict], Labeler] | None = None,
                 progress: Sink | None = None) -> NodeOutcome:
    """Compute `node` unless its artifact is already published and intact; `progress` receives
    its ProgressEvents (a Ray queue's put, or the driver's handler)."""
    store = ArtifactStore(store_root)
    found = store.open(node.stage, node.key, files=[METRICS_FILE])
    if found is not None:
        return _cached(node, found)
    # One computation per key across drivers (local and shared POSIX stores; object stores have
    # no locks, and two drivers may both compute a key there: identical bytes, duplicate work).
    claim = None if store.remote is not None else claim_stage(
        store.root, node.stage, node.key, lambda: store.exists(node.stage, node.key),
        on_wait=lambda lease: say_waiting(node, lease, progress))
    if claim is None and store.remote is None:
        found = store.open(node.stage, node.key, files=[METRICS_FILE])
        if found is not None:
            return _cached(node, found)
        return execute_node(store_root, node, labeler_for, progress)  # published, then found corrupt
    try:
        return _compute(store, node, labeler_for, progress)
    finally:
        if claim is not None:
            claim.release()


def _cached(node: Node, found) -> NodeOutcome:
    return NodeOutcome(node.key, node.stage, "cached", found.manifest.get("wall_s", 0.0),
                       StageOutput.read(found.path), found.location)


def _compute(store: ArtifactStore, node: Node, labeler_for, progress) -> NodeOutcome:
    """Load the node's inputs, run its stage and publish the outputs (the caller holds the claim)."""
    inputs = {}
    for role, key in node.inputs.items():
        artifact = store.open(ROLE_STAGE[role], key)
        if artifact is None:
            return NodeOutcome(node.key, node.stage, "failed", error=f"input '{role}' ({key[:12]}) is missing from the store")
        inputs[role] = artifact
    stage = STAGES[node.stage]
    torch.set_num_threads(node.threads)
    start = time.perf_counter()
    manifest = {"params": node.params.key_fields(), "inputs": node.inputs, "version": stage.version,
                "label": node.label}
    reporter = StageReporter(node.key, progress)
    reporter.start()
    try:
        device = node_device(node)
        if device != "cpu":  # not part of the key; CPU manifests stay as they were
            manifest["device"] = device
        with store.publishing(node.stage, node.key, manifest) as out:
            ctx = StageContext(params=node.params, inputs=inputs, out=out, seed=node.seed,
                               threads=node.threads, labeler_for=labeler_for, progress=reporter.progress,
                               log_metrics=reporter.metrics, device=device,
                               checkpoint_root=store.root / "checkpoints")
            maybe_crash(node.stage, "start")
            output = stage.run(ctx)
            output.write(out)
            manifest.update(output.record)
            maybe_crash(node.stage, "write")
            manifest["wall_s"] = time.perf_counter() - start
    except Exception as err:  # reported per node; dependents are skipped by the runner
        return NodeOutcome(node.key, node.stage, "failed", time.perf_counter() - start,
                           error=failure_text(node, err))
    finally:
        reporter.flush()  # the partial series of a failing stage is kept too
    return NodeOutcome(node.key, node.stage, "computed", manifest["wall_s"], output,
                       store.location_of(node.stage, node.key))
