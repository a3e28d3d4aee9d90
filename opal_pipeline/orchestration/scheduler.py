"""Walk a sweep's DAG: each node whose inputs finished comes from the store or goes to an
executor; outcomes are handed on as they arrive.

The dependents of a failed node are skipped (and reported), independent cells carry on,
and the next run retries only what did not finish. The executor is started only when a
node actually needs computing, so a fully cached sweep starts no Ray at all. Policy nodes
that can train as one stacked model wait for each other and go out as one group
(orchestration/groups.py); each member still comes back as its own outcome.
"""

from __future__ import annotations

from typing import Callable

from opal_pipeline.orchestration.dag import Dag, Node
from opal_pipeline.orchestration.execute import NodeOutcome
from opal_pipeline.orchestration.executors import Executor
from opal_pipeline.orchestration.groups import GroupPlanner, PolicyGroup, split_group
from opal_pipeline.stages.base import METRICS_FILE, StageOutput
from opal_pipeline.store.artifact_store import ArtifactStore


class Scheduler:
    """`start_executor()` builds the executor on first need; `on_submit(node)` and
    `on_outcome(outcome)` tell the driver; `tick()` runs every `tick_s` while nodes run."""

    def __init__(self, dag: Dag, store: ArtifactStore, start_executor: Callable[[], Executor],
                 on_outcome: Callable[[NodeOutcome], None], on_submit: Callable[[Node], None] = lambda node: None,
                 tick: Callable[[], None] = lambda: None, tick_s: float = 0.5):
        self.dag, self.store, self.start_executor = dag, store, start_executor
        self.on_outcome, self.on_submit, self.tick, self.tick_s = on_outcome, on_submit, tick, tick_s
        self.outcomes: dict[str, NodeOutcome] = {}
        self.submitted: set[str] = set()
        self.runner: Executor | None = None
        self.planner = GroupPlanner(dag)

    def run(self) -> dict[str, NodeOutcome]:
        """Every node's outcome (missing ones: nodes never reached)."""
        try:
            while len(self.outcomes) < len(self.dag.nodes):
                if self._take_ready():
                    continue
                if self.runner is None or self.runner.pending() == 0:
                    break
                while not self.runner.ready(self.tick_s):
                    self.tick()
                self._record(self.runner.next_finished())
        finally:
            if self.runner is not None:
                self.runner.shutdown()
        return self.outcomes

    def _record(self, outcome: NodeOutcome) -> None:
        self.outcomes[outcome.key] = outcome
        self.on_outcome(outcome)

    def _take_ready(self) -> bool:
        """Skip, take from the store or submit every node whose inputs are settled; True if any."""
        progressed = False
        for key, node in self.dag.nodes.items():
            if key in self.submitted:
                continue
            states = [self.outcomes.get(k) for k in node.inputs.values()]
            if any(s is not None and s.status in ("failed", "skipped") for s in states):
                self.submitted.add(key)
                self._record(NodeOutcome(key, node.stage, "skipped", error="an upstream stage failed"))
                progressed = True
                continue
            if any(s is None for s in states):
                continue
            self.submitted.add(key)
            progressed = True
            found = self.store.open(node.stage, key, files=[METRICS_FILE])  # remote: fetch only what the driver reads
            if found is not None:
                self._record(NodeOutcome(key, node.stage, "cached", found.manifest.get("wall_s", 0.0),
                                         StageOutput.read(found.path), found.location))
                continue
            if self.planner.hold(node):  # waits for the rest of its policy group
                continue
            self._executor().submit(node)
            self.on_submit(node)
        return self._release_groups() or progressed

    def _executor(self) -> Executor:
        if self.runner is None:
            self.runner = self.start_executor()
        return self.runner

    def _release_groups(self) -> bool:
        """Submit every held policy group whose members are all settled; True if any."""
        released = False
        for members in self.planner.release(self.submitted):
            runner = self._executor()
            released = True
            for member in members:
                self.on_submit(member)
            # rl.threads, as each member would have alone: the floats must not depend on which
            # executor ran the group (serial vs Ray, a 1-CPU node or a 16-CPU one)
            threads = min(max(m.threads for m in members), runner.max_threads())
            for part in split_group(members):
                # a part of one trains as a group too (stacked, P = 1), so a member's floats do not
                # depend on how many were left to train with it (the single-policy path agrees with
                # the stacked one only up to float32 rounding; rl/stacked.UNFUSED)
                runner.submit_group(PolicyGroup(tuple(part), threads))
        return released
