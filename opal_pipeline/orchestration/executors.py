"""Executors run ready DAG nodes and hand back outcomes as they finish.

`SerialExecutor` runs in-process, one node at a time (tests, debugging). `RayExecutor`
runs each node as a Ray task holding `node.threads` CPUs, so a sweep with more seeds than
cores queues instead of oversubscribing; it is the only module here that imports Ray.
A `PolicyGroup` (orchestration/groups.py) is one task too; its members' outcomes come back
one per `next_finished` call, like those of single nodes.
"""

from __future__ import annotations

import os
from typing import Protocol

from opal_pipeline.orchestration.dag import Node
from opal_pipeline.orchestration.execute import NodeOutcome, execute_node
from opal_pipeline.orchestration.groups import PolicyGroup, execute_group
from opal_pipeline.orchestration.progress import Sink
from opal_pipeline.stages.registry import STAGES
from opal_pipeline.orchestration.labeler_service import (
    LabelerService,
    LabelerSettings,
    local_store_root,
    make_labeler_service,
    proxy_factory,
)


class Executor(Protocol):
    def submit(self, node: Node) -> None: ...

    def submit_group(self, group: PolicyGroup) -> None: ...

    def max_threads(self) -> int:
        """The most CPUs one task can hold (a group asks for no more)."""

    def next_finished(self) -> NodeOutcome:
        """Block until a submitted node finishes."""

    def pending(self) -> int: ...

    def ready(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for a finished node (progress events are delivered meanwhile);
        True when `next_finished` will not block."""

    def shutdown(self) -> None: ...


class SerialExecutor:
    """Runs each node when its outcome is asked for; same results as Ray, no parallelism."""

    def __init__(self, store_root: str, labeler: LabelerSettings | None = None, on_progress: Sink | None = None):
        self.store_root = store_root
        self.on_progress = on_progress  # called in-process, from inside the running stage
        self.queue: list[Node | PolicyGroup] = []
        self.finished: list[NodeOutcome] = []  # a group's outcomes not yet handed back
        self.service = make_labeler_service(labeler, store_root)
        self.labeler_for = proxy_factory(self.service.label)

    def submit(self, node: Node) -> None:
        self.queue.append(node)

    def submit_group(self, group: PolicyGroup) -> None:
        self.queue.append(group)

    def max_threads(self) -> int:
        return os.cpu_count() or 1

    def pending(self) -> int:
        return len(self.queue) + len(self.finished)

    def next_finished(self) -> NodeOutcome:
        if not self.finished:
            item = self.queue.pop(0)
            if isinstance(item, PolicyGroup):
                self.finished = execute_group(self.store_root, item, self.on_progress)
            else:
                return execute_node(self.store_root, item, self.labeler_for, self.on_progress)
        return self.finished.pop(0)

    def ready(self, timeout_s: float) -> bool:
        return True

    def start_labeler(self) -> str:
        """Serve the human labeler's page now; its address (with ?token= when one is needed)."""
        return self.service.start()

    def labeler_status(self, status: dict) -> None:
        if hasattr(self.service, "set_status"):
            self.service.set_status(status)

    def shutdown(self) -> None:
        if hasattr(self.service, "close"):
            self.service.close()


def _ray_execute(store_root: str, node: Node, labeler, progress=None) -> NodeOutcome:  # runs in a Ray worker
    import ray

    def call(dataset_path, queries, context):
        return ray.get(labeler.label.remote(dataset_path, queries, context))

    sink = None if progress is None else (lambda event: progress.put(event, timeout=5))
    return execute_node(store_root, node, proxy_factory(call), sink)


def _ray_execute_group(store_root: str, group: PolicyGroup, progress=None) -> list[NodeOutcome]:  # in a worker
    sink = None if progress is None else (lambda event: progress.put(event, timeout=5))
    return execute_group(store_root, group, sink)


class RayExecutor:
    """Each node a Ray task with num_cpus = node.threads; system failures (a killed worker)
    are retried by Ray, and a task's own exception comes back as a failed outcome."""

    def __init__(self, store_root: str, address: str | None = None, num_cpus: int | None = None,
                 max_retries: int = 3, labeler: LabelerSettings | None = None, on_progress: Sink | None = None):
        if not address or _on_loopback(address):
            # The embedded cluster is this machine's alone: in Ray's local-only mode every Ray
            # server binds the loopback interface, not all interfaces. Ray reads this flag
            # when it is imported, so it is set first. A cluster at 127.0.0.1:PORT is one whose
            # nodes run in that mode (tests/cluster/ray_node.py): the driver must be in it too,
            # or it looks for a node at the machine's outward address and never finds one.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        import ray

        self.ray = ray
        if not ray.is_initialized():
            # Ray starts workers at niceness 15 by default; stage work is the point of a
            # sweep, so it runs at normal priority (compute is bounded by num_cpus anyway).
            os.environ.setdefault("RAY_worker_niceness", "0")
            init_args = dict(include_dashboard=False, log_to_driver=True, configure_logging=False)
            if address:
                ray.init(address=address, **init_args)
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count(), **init_args)
            self.owns_ray = True
        else:
            self.owns_ray = False
        self.store_root = store_root
        self.remote = ray.remote(_ray_execute)
        self.remote_group = ray.remote(_ray_execute_group)
        self.finished: list[NodeOutcome] = []  # a group's outcomes not yet handed back
        self.max_retries = max_retries
        self.human = False
        self.labeler = self._labeler_actor(labeler or LabelerSettings())
        self.running: dict = {}
        self.gpus_per_stage = _gpus_per_stage(ray)
        self.on_progress = on_progress
        self.progress_queue = None
        if on_progress is not None:  # workers put ProgressEvents, the driver drains them (one MLflow writer)
            from ray.util.queue import Queue

            self.progress_queue = Queue(maxsize=10_000, actor_options={"num_cpus": 0})

    def resources(self, node: Node) -> dict:
        """What the node's Ray task asks for: its threads as CPUs, its stage's memory estimate,
        and a GPU (or `OPAL_GPUS_PER_STAGE` of one) for GPU stages when the cluster has any."""
        stage = STAGES[node.stage]
        wanted = {"num_cpus": node.threads, "memory": stage.memory_mb * 1024 * 1024}
        if stage.gpu and node.options.get("device", "auto") != "cpu" and self.gpus_per_stage > 0:
            wanted["num_gpus"] = self.gpus_per_stage
        return wanted

    def submit(self, node: Node) -> None:
        ref = self.remote.options(**self.resources(node), max_retries=self.max_retries,
                                  retry_exceptions=False).remote(self.store_root, node, self.labeler,
                                                                 self.progress_queue)
        self.running[ref] = node

    def submit_group(self, group: PolicyGroup) -> None:
        wanted = {**self.resources(group.nodes[0]), "num_cpus": group.threads}
        ref = self.remote_group.options(**wanted, max_retries=self.max_retries,
                                        retry_exceptions=False).remote(self.store_root, group,
                                                                        self.progress_queue)
        self.running[ref] = group

    def max_threads(self) -> int:
        cpus = [n["Resources"].get("CPU", 0) for n in self.ray.nodes() if n.get("Alive")]
        return max(1, int(max(cpus, default=1)))

    def pending(self) -> int:
        return len(self.running) + len(self.finished)

    def ready(self, timeout_s: float) -> bool:
        if self.finished or not self.running:  # a group's outcomes are waiting to be handed back
            self._drain_progress()
            return True
        done, _ = self.ray.wait(list(self.running), num_returns=1, timeout=timeout_s)
        self._drain_progress()
        return bool(done)

    def _drain_progress(self) -> None:
        if self.progress_queue is None:
            return
        try:
            events = self.progress_queue.get_nowait_batch(self.progress_queue.qsize())
        except Exception:  # the queue actor is gone: progress is best effort  # noqa: BLE001
            return
        for event in events:
            self.on_progress(event)

    def next_finished(self) -> NodeOutcome:
        if self.finished:
            return self.finished.pop(0)
        ready, _ = self.ray.wait(list(self.running), num_returns=1)
        self._drain_progress()  # a node's last events before its outcome
        ref = ready[0]
        item = self.running.pop(ref)
        nodes = list(item.nodes) if isinstance(item, PolicyGroup) else [item]
        try:
            result = self.ray.get(ref)
        except self.ray.exceptions.OutOfMemoryError as err:  # Ray's memory monitor killed the worker
            result = [NodeOutcome(node.key, node.stage, "failed",
                                  error=f"out of memory in stage '{node.stage}' of {node.label}: Ray's memory "
                                        f"monitor killed its worker ({str(err).splitlines()[0]})") for node in nodes]
        except Exception as err:  # the worker died more often than max_retries, or similar
            result = [NodeOutcome(node.key, node.stage, "failed", error=f"{type(err).__name__}: {err}")
                      for node in nodes]
        if isinstance(result, NodeOutcome):
            return result
        self.finished = list(result)
        return self.finished.pop(0)

    def _labeler_actor(self, settings: LabelerSettings):
        """The oracle, or the human labeler: on this (the driver's) node, since its page is served on
        127.0.0.1, and with max_concurrency so that several reward stages can wait on it at once."""
        ray = self.ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        if settings.kind != "human":  # on the driver's node, which outlives any worker node
            here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
            return ray.remote(LabelerService).options(num_cpus=0, scheduling_strategy=here, max_restarts=-1,
                                                      max_task_retries=-1).remote(self.store_root)

        from opal_pipeline.labeling.service import HumanLabelerService

        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        self.human = True
        return ray.remote(HumanLabelerService).options(num_cpus=0, max_concurrency=64, scheduling_strategy=here) \
            .remote(local_store_root(self.store_root), artifacts=self.store_root, **settings.service_kwargs())

    def start_labeler(self) -> str:
        """Serve the human labeler's page now; its address (with ?token= when one is needed)."""
        return self.ray.get(self.labeler.start.remote(), timeout=60)

    def labeler_status(self, status: dict) -> None:
        if self.human:
            self.labeler.set_status.remote(status)

    def shutdown(self) -> None:
        if self.human:
            try:
                self.ray.get(self.labeler.close.remote(), timeout=30)
            except Exception:  # the actor is gone already; nothing to release
                pass
        if self.owns_ray:
            self.ray.shutdown()


def _on_loopback(address: str) -> bool:
    host = address.split("://")[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "localhost", "::1")


def _gpus_per_stage(ray) -> float:
    """OPAL_GPUS_PER_STAGE if set (0 = never ask), else 1 when the cluster has GPUs, else 0
    (a request for a GPU the cluster lacks would never be scheduled)."""
    configured = os.environ.get("OPAL_GPUS_PER_STAGE")
    if configured is not None:
        return float(configured)
    return 1.0 if ray.cluster_resources().get("GPU", 0) > 0 else 0.0


def make_executor(kind: str, store_root: str, address: str | None = None,
                  labeler: LabelerSettings | None = None, on_progress: Sink | None = None) -> Executor:
    """`labeler`: who answers the reward stages' queries (default: the oracle); `on_progress`:
    the driver's handler of the running nodes' ProgressEvents."""
    if kind == "serial":
        return SerialExecutor(store_root, labeler, on_progress)
    if kind == "ray":
        return RayExecutor(store_root, address, labeler=labeler, on_progress=on_progress)
    raise ValueError(f"unknown executor '{kind}'; expected 'ray' or 'serial'")
