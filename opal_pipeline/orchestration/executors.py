"""Executors run ready DAG nodes and hand back outcomes as they finish.

`SerialExecutor` runs in-process, one node at a time (tests, debugging). `RayExecutor`
runs each node as a Ray task holding `node.threads` CPUs, so a sweep with more seeds than
cores queues instead of oversubscribing; it is the only module here that imports Ray.
"""

from __future__ import annotations

import os
from typing import Iterator, Protocol

from opal_pipeline.orchestration.dag import Node
from opal_pipeline.orchestration.execute import NodeOutcome, execute_node
from opal_pipeline.orchestration.labeler_service import LabelerService, proxy_factory


class Executor(Protocol):
    def submit(self, node: Node) -> None: ...

    def next_finished(self) -> NodeOutcome:
        """Block until a submitted node finishes."""

    def pending(self) -> int: ...

    def shutdown(self) -> None: ...


class SerialExecutor:
    """Runs each node when its outcome is asked for; same results as Ray, no parallelism."""

    def __init__(self, store_root: str):
        self.store_root = store_root
        self.queue: list[Node] = []
        service = LabelerService()
        self.labeler_for = proxy_factory(service.label)

    def submit(self, node: Node) -> None:
        self.queue.append(node)

    def pending(self) -> int:
        return len(self.queue)

    def next_finished(self) -> NodeOutcome:
        node = self.queue.pop(0)
        return execute_node(self.store_root, node, self.labeler_for)

    def shutdown(self) -> None:
        pass


def _ray_execute(store_root: str, node: Node, labeler) -> NodeOutcome:  # runs in a Ray worker
    import ray

    def call(dataset_path, queries):
        return ray.get(labeler.label.remote(dataset_path, queries))

    return execute_node(store_root, node, proxy_factory(call))


class RayExecutor:
    """Each node a Ray task with num_cpus = node.threads; system failures (a killed worker)
    are retried by Ray, and a task's own exception comes back as a failed outcome."""

    def __init__(self, store_root: str, address: str | None = None, num_cpus: int | None = None,
                 max_retries: int = 3):
        if not address:
            # The embedded cluster is this machine's alone: in Ray's local-only mode every Ray
            # server binds the loopback interface, not all interfaces. Ray reads this flag
            # when it is imported, so it is set first.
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
        self.max_retries = max_retries
        self.labeler = ray.remote(LabelerService).options(num_cpus=0).remote()
        self.running: dict = {}

    def submit(self, node: Node) -> None:
        ref = self.remote.options(num_cpus=node.threads, max_retries=self.max_retries,
                                  retry_exceptions=False).remote(self.store_root, node, self.labeler)
        self.running[ref] = node

    def pending(self) -> int:
        return len(self.running)

    def next_finished(self) -> NodeOutcome:
        ready, _ = self.ray.wait(list(self.running), num_returns=1)
        ref = ready[0]
        node = self.running.pop(ref)
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.OutOfMemoryError as err:  # Ray's memory monitor killed the worker
            return NodeOutcome(node.key, node.stage, "failed",
                               error=f"out of memory in stage '{node.stage}' of {node.label}: Ray's memory monitor "
                                     f"killed its worker ({str(err).splitlines()[0]})")
        except Exception as err:  # the worker died more often than max_retries, or similar
            return NodeOutcome(node.key, node.stage, "failed", error=f"{type(err).__name__}: {err}")

    def shutdown(self) -> None:
        if self.owns_ray:
            self.ray.shutdown()


def make_executor(kind: str, store_root: str, address: str | None = None) -> Executor:
    if kind == "serial":
        return SerialExecutor(store_root)
    if kind == "ray":
        return RayExecutor(store_root, address)
    raise ValueError(f"unknown executor '{kind}'; expected 'ray' or 'serial'")
