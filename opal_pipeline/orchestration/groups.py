"""Policy groups: which missing policy nodes of a sweep train together, and running one.

With `rl.batched_policies: true` (the default) every policy node that still has to run and
shares a dataset, an algorithm (one in `STACKABLE`), its params and the training settings
with others is held back until all of them are ready, then the lot runs as ONE task (one Ray
task holding the group's CPUs) that trains them as one stacked model
(stages/policy_group.py). Each member still publishes its own artifact under its own policy
key and reports its own outcome, so the runner, the tracker (one MLflow child run per cell)
and the evaluate nodes downstream see exactly what a one-at-a-time run gives them.

The unit of caching stays the cell's policy key: sha256 of the policy stage's version, its
params (algorithm and its settings, updates, batch size, reward normalisation, replay
buffer, reward source, seed) and its inputs' keys (the dataset and, for learned rewards,
that reward's relabel artifact). Group membership, `rl.batched_policies`, `rl.device` and
thread counts are not in it. So a changed reward recomputes only the members that read it
(a group of just those), cached members are never retrained, and a killed group leaves only
complete artifacts of the members it had published (each publish is atomic) and nothing of
the rest.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Iterator

import torch

from opal_pipeline.orchestration.dag import Dag, Node
from opal_pipeline.orchestration.execute import NodeOutcome, failure_message, failure_text, node_device, say_waiting
from opal_pipeline.orchestration.faults import maybe_crash
from opal_pipeline.orchestration.progress import Sink, StageReporter
from opal_pipeline.stages.base import METRICS_FILE, StageOutput
from opal_pipeline.stages.dataset import DATASET_FILE
from opal_pipeline.stages.policy import write_policy
from opal_pipeline.stages.policy_group import STACKABLE, GroupMember, train_group
from opal_pipeline.stages.registry import STAGES
from opal_pipeline.stages.relabel import REWARDS_FILE
from opal_pipeline.store.artifact_store import ArtifactStore
from opal_pipeline.store.locks import Busy, claim_stage
from opal_pipeline.store.keys import stage_key

# Policy params that may differ inside a group: each member's reward and seed.
MEMBER_PARAMS = ("seed", "reward_source", "normalize_reward")


@dataclass(frozen=True)
class PolicyGroup:
    """Policy nodes trained as one task; `threads`: the torch threads (and Ray CPUs) it holds."""

    nodes: tuple[Node, ...]
    threads: int

    @property
    def label(self) -> str:
        if len(self.nodes) == 1:
            return self.nodes[0].label
        return f"{len(self.nodes)} policies like {self.nodes[0].label}"


def group_signature(node: Node) -> str | None:
    """Nodes with equal signatures may train as one stacked model; None: this one trains alone."""
    if node.stage != "policy" or not node.options.get("batched") or node.params.algorithm not in STACKABLE:
        return None
    shared = {k: v for k, v in node.params.key_fields().items() if k not in MEMBER_PARAMS}
    shared["log_every"] = node.params.log_every  # one stacked run logs at one interval
    return stage_key("policy-group", 1, {**shared, "device": node.options.get("device"), "threads": node.threads,
                                         "group_size": node.options.get("group_size")},
                     {"dataset": node.inputs["dataset"]})


def unstackable_notices(dag: Dag) -> list[str]:
    """One line per algorithm asked to batch that cannot be stacked (it trains one at a time)."""
    names = sorted({n.params.algorithm for n in dag.nodes.values() if n.stage == "policy"
                    and n.options.get("batched") and n.params.algorithm not in STACKABLE})
    return [f"rl.batched_policies: '{name}' cannot be stacked (stackable: {', '.join(sorted(STACKABLE))}); "
            f"its policies train one at a time" for name in names]


def split_group(members: list[Node]) -> list[list[Node]]:
    """`members` (one signature's ready nodes, in DAG order) cut into consecutive parts of equal
    size (within one), each at most their `rl.group_size` (unset: one part, all of them), each
    trained as one stacked model.

    The split is a setting, never derived from the machine: a member's floats depend on its
    part's size in the last bits (about 1e-6 after 3,000 AWR steps), and the floats must not
    depend on which executor or cluster ran the sweep (tests/cluster/test_multinode.py compares
    a 3-node run with a serial one byte for byte). On 2 cores two 1-thread halves side by side
    cost about what one 2-thread group does (benchmarks/bench_split.py); on many cores, groups
    of (policies / cores) let each core train its own."""
    size = members[0].options.get("group_size")
    parts = 1 if size is None else min(math.ceil(len(members) / size), len(members))
    base, extra = divmod(len(members), parts)
    out, start = [], 0
    for i in range(parts):
        stop = start + base + (i < extra)
        out.append(members[start:stop])
        start = stop
    return out


class GroupPlanner:
    """Holds ready policy nodes until every member of their group is resolved (ready, cached,
    or skipped), then releases the ready ones together."""

    def __init__(self, dag: Dag):
        self.signature: dict[str, str] = {}
        self.members: dict[str, set[str]] = {}
        for key, node in dag.nodes.items():
            sig = group_signature(node)
            if sig is not None:
                self.signature[key] = sig
                self.members.setdefault(sig, set()).add(key)
        self.held: dict[str, list[Node]] = {}

    def hold(self, node: Node) -> bool:
        """Keep `node` for its group (True), or leave it to run alone (False)."""
        sig = self.signature.get(node.key)
        if sig is None:
            return False
        self.held.setdefault(sig, []).append(node)
        return True

    def release(self, resolved: set[str]) -> Iterator[list[Node]]:
        """The held nodes of every group whose members are all in `resolved`."""
        for sig in [s for s in self.held if self.members[s] <= resolved]:
            yield self.held.pop(sig)


def execute_group(store_root: str, group: PolicyGroup, progress: Sink | None = None,
                  wait: bool = False) -> list[NodeOutcome]:
    """Run `group`: its cached members from the store, the rest trained together; one outcome
    per node, in order. What runs out of memory is split (stages/policy_group.py). `progress`
    receives each trained member's ProgressEvents (its updates so far).

    A member another driver is computing (two sweeps sharing a store, whose groups overlap) is
    not waited for up front: the others train first, their claims are released, and only then
    does this wait for it (`wait=True`: its artifact, or its claim if that driver died). So two
    drivers never serialize on each other's groups, and no claim is held while waiting."""
    store = ArtifactStore(store_root)
    outcomes: dict[str, NodeOutcome] = {}
    todo: list[Node] = []
    elsewhere: list[Node] = []
    claims = []
    try:
        for node in group.nodes:  # claimed in the DAG's order
            claim = _claim(store, node, progress, wait)
            if isinstance(claim, Busy):
                elsewhere.append(node)
                continue
            found = store.open(node.stage, node.key, files=[METRICS_FILE]) if claim is None else None
            if found is not None:
                outcomes[node.key] = NodeOutcome(node.key, node.stage, "cached", found.manifest.get("wall_s", 0.0),
                                                 StageOutput.read(found.path), found.location)
                continue
            todo.append(node)
            if claim is not None:
                claims.append(claim)
        if todo:
            _train_nodes(store, group, todo, outcomes, progress)
    finally:
        for claim in claims:
            claim.release()
    if elsewhere:
        rest = execute_group(store_root, PolicyGroup(tuple(elsewhere), group.threads), progress, wait=True)
        outcomes.update((outcome.key, outcome) for outcome in rest)
    return [outcomes[node.key] for node in group.nodes]


def _claim(store: ArtifactStore, node: Node, progress: Sink | None, wait: bool):
    """A claim on the member's key as execute_node takes one (None: published meanwhile, or an
    object store, where there are no locks; Busy: another driver holds it and `wait` is False)."""
    if store.remote is not None:
        return None if store.exists(node.stage, node.key) else _NO_LOCK
    return claim_stage(store.root, node.stage, node.key, lambda: store.exists(node.stage, node.key),
                       on_wait=lambda lease: say_waiting(node, lease, progress), wait=wait)


class _NoLock:
    """Stands for a claim on a store without locks."""

    def release(self) -> None:
        pass


_NO_LOCK = _NoLock()


def _members(store: ArtifactStore, nodes: list[Node], outcomes: dict[str, NodeOutcome]) -> list[GroupMember]:
    """The nodes whose inputs are in the store, as group members; the others fail here."""
    members = []
    for node in nodes:
        relabel = store.open("relabel", node.inputs["rewards"]) if "rewards" in node.inputs else None
        if "rewards" in node.inputs and relabel is None:
            outcomes[node.key] = NodeOutcome(node.key, node.stage, "failed",
                                             error=f"input 'rewards' ({node.inputs['rewards'][:12]}) is missing")
            continue
        members.append(GroupMember(node.key, node.label, node.params, node.seed,
                                   relabel.file(REWARDS_FILE) if relabel is not None else None))
    return members


def _train_nodes(store: ArtifactStore, group: PolicyGroup, nodes: list[Node],
                 outcomes: dict[str, NodeOutcome], progress: Sink | None = None) -> None:
    reporters = [StageReporter(node.key, progress) for node in nodes]
    for reporter in reporters:
        reporter.start()

    def on_updates(done: int, total: int) -> None:  # every member advances with the stacked model
        for reporter in reporters:
            reporter.progress(done, total, "updates")

    by_key = {node.key: node for node in nodes}
    notes: list[str] = []
    version = STAGES["policy"].version
    device = "cpu"

    def publish(member: GroupMember, data, result, share: float, trained_with: int) -> None:
        node = by_key[member.key]
        manifest = {"params": node.params.key_fields(), "inputs": node.inputs, "version": version, "label": node.label,
                    "wall_s": share, "group": {"members": len(nodes), "trained_with": trained_with,
                                               "threads": group.threads}}
        if device != "cpu":
            manifest["device"] = device
        with store.publishing(node.stage, node.key, manifest) as out:
            output = write_policy(out, node.params, data, node.seed, result.state, result.history)
            output.write(out)
            maybe_crash(node.stage, "write")
        outcomes[node.key] = NodeOutcome(node.key, node.stage, "computed", share, output,
                                         store.location_of(node.stage, node.key))

    def fail(member: GroupMember, err: BaseException) -> None:
        node = by_key[member.key]
        outcomes[node.key] = NodeOutcome(node.key, node.stage, "failed", error=failure_message(node, err))

    start = time.perf_counter()
    try:
        dataset = store.open("dataset", nodes[0].inputs["dataset"])
        if dataset is None:
            raise FileNotFoundError(f"input 'dataset' ({nodes[0].inputs['dataset'][:12]}) is missing from the store")
        members = _members(store, nodes, outcomes)
        device = node_device(nodes[0])
        torch.set_num_threads(group.threads)
        maybe_crash("policy", "start")
        if members:
            train_group(members, dataset.file(DATASET_FILE), publish, fail, device=device, threads=group.threads,
                        log=notes.append, progress=on_updates)
    except Exception as err:  # every member not yet published fails with it
        for node in nodes:
            if node.key not in outcomes:
                outcomes[node.key] = NodeOutcome(node.key, node.stage, "failed", time.perf_counter() - start,
                                                 error=failure_text(node, err))
    finally:
        for reporter in reporters:
            reporter.flush()
    outcomes[nodes[0].key].notes.extend(notes)
