"""(f) Stacked policies (opal_pipeline/rl/stacked.py) against one policy at a time.

For the same updates: P policies one at a time cost P x (one policy's step); stacked they cost
one stacked step. Both sides draw their minibatches the way their trainers do (per-policy
generator, gather) on a 50,000-row dataset (the paper's buffer), after one refresh; AWR paper
steps are taken in the schedule's proportion (1 critic step : 2 actor steps). Timings are
interleaved best-of in one process, 1 torch thread (a stacked group gets the machine's cores
in a sweep; the 2-thread figure is printed beside it). Times are best-of process CPU time:
this machine is shared (load 10-30 on 2 cores while these were taken), and CPU time is what
the work costs. Also: the batched refresh against P
refreshes, the GEMM share of a stacked step and its fraction of this machine's peak, and the
per-step overhead options (preallocated gathers, fused SGD, torch.compile).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from benchmarks.common import Report, best_time, matmul_peak
from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.rl.awr import PAPER_PARAMS
from opal_pipeline.rl.base import Batch, DatasetTensors
from opal_pipeline.rl.registry import make_algorithm
from opal_pipeline.rl.stacked import STACKS
from opal_pipeline.rl.stacked_batches import BatchDrawer
from opal_pipeline.rl.trainer import minibatch_seed

PROTOCOLS = {"paper": PAPER_PARAMS, "opal": {}}
INPUTS = {"maze": (4, 2), "halfcheetah": (17, 6)}
ROWS, BATCH = 50_000, 256


def interleaved(fns: dict, repeats: int = 5) -> dict[str, float]:
    """Best-of *process CPU time* per call of each fn, round-robin (1 thread: CPU time is what
    the work costs; on a machine shared by many jobs wall time mostly measures the queue)."""
    for fn in fns.values():
        fn()
    best = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.process_time()
            fn()
            best[name] = min(best[name], time.process_time() - t)
    return best


def synthetic_dataset(n: int, obs_dim: int, act_dim: int) -> TransitionDataset:
    """n contiguous rows of one episode (next obs = following obs), random values."""
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n + 1, obs_dim)).astype(np.float32)
    ids = np.zeros(n, dtype=np.int64)
    return TransitionDataset(obs[:-1].copy(), rng.uniform(-1, 1, (n, act_dim)).astype(np.float32), obs[1:].copy(),
                             np.zeros(n, bool), np.zeros(n, bool), ids, ids.copy(),
                             rng.standard_normal(n).astype(np.float32))


def step_indices(params: dict, k: int) -> list[int]:
    """k update indices: AWR paper 1/3 in the critic phase and 2/3 in the actor phase."""
    critic = params.get("critic_steps", 0)
    if not critic:
        return list(range(k))
    return list(range(k // 3)) + list(range(critic, critic + k - k // 3))


class SingleSteps:
    """One policy's trainer steps (draw indices, gather, update), as rl/trainer.train runs them."""

    def __init__(self, params: dict, data: TransitionDataset, rewards: np.ndarray, steps: list[int]) -> None:
        self.algo = make_algorithm("awr", data.obs_dim, data.act_dim, params, 0)
        self.data = DatasetTensors.from_dataset(data, rewards)
        self.extras = self.algo.prepare(self.data)
        self.generator = torch.Generator().manual_seed(minibatch_seed(0))
        self.terminals = self.data.terminals.float()
        self.steps = steps

    def __call__(self) -> None:
        d = self.data
        for step in self.steps:
            idx = torch.randint(len(d), (BATCH,), generator=self.generator)
            self.algo.num_updates = step
            self.algo.update(Batch(d.observations[idx], d.actions[idx], d.rewards[idx], d.next_observations[idx],
                                   self.terminals[idx], {k: v[idx] for k, v in self.extras.items()}))


class StackedSteps:
    """The same steps of P policies as one stacked model."""

    def __init__(self, params: dict, data: TransitionDataset, rewards: np.ndarray, steps: list[int],
                 fields: frozenset[str] | None = None) -> None:
        """fields: the batch fields the drawer gathers; default the stack's own (``reads``), as
        train_stacked gathers them."""
        singles = [make_algorithm("awr", data.obs_dim, data.act_dim, params, s) for s in range(len(rewards))]
        self.stack = STACKS["awr"](singles, torch.device("cpu"))
        self.data = DatasetTensors.from_dataset(data, rewards[0])
        self.rewards = torch.from_numpy(rewards)
        fields = self.stack.reads if fields is None else fields
        rows = {"observations": self.data.observations, "actions": self.data.actions,
                "next_observations": self.data.next_observations, "terminals": self.data.terminals.float()}
        self.drawer = BatchDrawer({k: v for k, v in rows.items() if k in fields},
                                  self.rewards if "rewards" in fields else None,
                                  list(range(len(rewards))), BATCH, torch.device("cpu"))
        self.drawer.extras = self.stack.prepare(self.data, self.rewards)
        self.steps = steps

    def __call__(self) -> None:
        for step in self.steps:
            self.stack.update(self.drawer.draw(), step)


def stacked_vs_one_at_a_time(report: Report, quick: bool) -> None:
    cases = [("maze", "paper", 21), ("halfcheetah", "opal", 7)] if quick else [
        (inp, proto, p) for inp in INPUTS for proto in PROTOCOLS for p in (7, 15, 21)]
    k = 30 if quick else 60
    for inp, proto, p in cases:
        obs_dim, act_dim = INPUTS[inp]
        params = PROTOCOLS[proto]
        data = synthetic_dataset(ROWS, obs_dim, act_dim)
        rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
        steps = step_indices(params, k)
        single, stacked = SingleSteps(params, data, rewards[0], steps), StackedSteps(params, data, rewards, steps)
        t = interleaved({"single": single, "stacked": stacked}, 3 if quick else 5)
        per_single, per_stacked = t["single"] / k, t["stacked"] / k
        report.add(f"rl.stacked_{p}_vs_one_at_a_time.{inp}.{proto}", p * per_single / per_stacked,
                   f"({p} policies, obs {obs_dim}: one at a time {p * per_single * 1e3:.1f} ms vs stacked "
                   f"{per_stacked * 1e3:.1f} ms per update of all; one policy {per_single * 1e3:.2f} ms; 1 thread)")


def refresh_vs_separate(report: Report, quick: bool, p: int = 21) -> None:
    """AWR's dataset-wide refresh of P policies: one batched pass against P single prepares."""
    data = synthetic_dataset(ROWS, 4, 2)
    rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
    stacked = StackedSteps(PAPER_PARAMS, data, rewards, [])
    singles = [make_algorithm("awr", 4, 2, PAPER_PARAMS, s) for s in range(p)]
    tensors = DatasetTensors.from_dataset(data, rewards[0])
    per_policy = [dataclasses.replace(tensors, rewards=torch.from_numpy(rewards[i])) for i in range(p)]
    t = interleaved({"stacked": lambda: stacked.stack.prepare(stacked.data, stacked.rewards),
                     "separate": lambda: [a.prepare(d) for a, d in zip(singles, per_policy)]}, 2 if quick else 3)
    report.add(f"rl.stacked_refresh_{p}_vs_separate", t["separate"] / t["stacked"],
               f"(returns + advantages of {p} policies over {ROWS:,} rows: batched {t['stacked'] * 1e3:.0f} ms "
               f"vs {p} prepares {t['separate'] * 1e3:.0f} ms)")


def gemm_share(report: Report, quick: bool, p: int = 21) -> None:
    """GEMM time of a stacked paper step (maze) against the whole step, and its GFLOP/s vs peak."""
    data = synthetic_dataset(ROWS, 4, 2)
    rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
    k = 30
    stacked = StackedSteps(PAPER_PARAMS, data, rewards, step_indices(PAPER_PARAMS, k))
    step = interleaved({'s': stacked}, 3)['s'] / k
    gemm, flops = 0.0, 0.0
    for sizes, share in (((4, 128, 64, 1), 1 / 3), ((4, 128, 64, 2), 2 / 3)):  # critic, actor steps
        for layer, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            x, w, dy, bias = torch.randn(p, BATCH, a), torch.randn(p, a, b), torch.randn(p, BATCH, b), torch.randn(p, 1, b)
            shapes = [lambda: torch.baddbmm(bias, x, w), lambda: torch.bmm(x.transpose(1, 2), dy)]
            if layer > 0:
                shapes.append(lambda: torch.bmm(dy, w.transpose(1, 2)))
            for fn in shapes:
                gemm += share * interleaved({'g': fn}, 20)['g']
                flops += share * 2 * p * BATCH * a * b
    peak = matmul_peak(1)
    report.add("rl.stacked_gemm_share", gemm / step,
               f"(GEMMs alone {gemm * 1e3:.2f} ms of a {step * 1e3:.2f} ms stacked step, {p} policies, "
               f"[128, 64], maze; they run at {flops / gemm / 1e9:.1f} GFLOP/s = "
               f"{flops / gemm / 1e9 / peak:.2f} of the 1-thread peak {peak:.0f} GFLOP/s)")


def overhead_options(report: Report, quick: bool, p: int = 21) -> None:
    """Preallocated gathers (the library's BatchDrawer) vs plain indexing, same fields; fused SGD vs
    foreach; 2 threads vs 1."""
    data = synthetic_dataset(ROWS, 4, 2)
    rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
    stacked = StackedSteps(PAPER_PARAMS, data, rewards, step_indices(PAPER_PARAMS, 30))
    drawer = stacked.drawer
    rows = drawer.rows

    def plain_draw():
        idx = torch.stack([torch.randint(drawer.n, (BATCH,), generator=g) for g in drawer.generators]).view(-1)
        return {k: v[idx] for k, v in rows.items()}

    buffers = {k: torch.empty((p * BATCH, *v.shape[1:]), dtype=v.dtype) for k, v in rows.items()}

    def prealloc_draw():
        idx = torch.stack([torch.randint(drawer.n, (BATCH,), generator=g) for g in drawer.generators]).view(-1)
        return {k: torch.index_select(v, 0, idx, out=buffers[k]) for k, v in rows.items()}

    t = interleaved({"prealloc": lambda: [prealloc_draw() for _ in range(50)],
                     "plain": lambda: [plain_draw() for _ in range(50)]}, 5)
    report.add("rl.stacked_prealloc_draw_vs_plain", t["plain"] / t["prealloc"],
               f"(draw + gather of {p} x {BATCH} rows: index_select into buffers {t['prealloc'] / 50 * 1e6:.0f} us "
               f"vs fresh indexing {t['plain'] / 50 * 1e6:.0f} us)")
    params = [q for q in stacked.stack.actor.parameters()]
    for q in params:
        q.grad = torch.randn_like(q)
    fused = torch.optim.SGD(params, lr=1e-4, momentum=0.9, fused=True)
    foreach = torch.optim.SGD(params, lr=1e-4, momentum=0.9, foreach=True)
    t = interleaved({"fused": lambda: [fused.step() for _ in range(20)],
                     "foreach": lambda: [foreach.step() for _ in range(20)]}, 5)
    report.add("rl.stacked_fused_sgd_vs_foreach", t["foreach"] / t["fused"],
               f"(SGD momentum step of {p} stacked actors: fused {t['fused'] / 20 * 1e6:.0f} us vs foreach "
               f"{t['foreach'] / 20 * 1e6:.0f} us)")
    one = best_time(stacked, 3)
    torch.set_num_threads(2)
    two = best_time(stacked, 3)
    torch.set_num_threads(1)
    report.note(f"stacked {p} (paper, maze): 2 threads {two / 30 * 1e3:.2f} ms vs 1 thread "
                f"{one / 30 * 1e3:.2f} ms per step ({one / two:.2f}x; shared machine, not asserted)")


def read_fields_vs_all(report: Report, quick: bool, p: int = 9) -> None:
    """Whole stacked AWR steps (paper, HalfCheetah sizes) whose drawer gathers only the fields AWR
    reads (observations, actions, its returns and advantages) against one that also gathers next
    observations, terminals and rewards, as every stacked drawer did before session 8. Same draws,
    same floats; the gathers are random rows of a 50,000-row buffer, which miss the L2 cache."""
    obs_dim, act_dim = INPUTS["halfcheetah"]
    data = synthetic_dataset(ROWS, obs_dim, act_dim)
    rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
    steps = step_indices(PAPER_PARAMS, 60)
    every = frozenset({"observations", "actions", "next_observations", "terminals", "rewards"})
    t = interleaved({"read": StackedSteps(PAPER_PARAMS, data, rewards, steps),
                     "all": StackedSteps(PAPER_PARAMS, data, rewards, steps, fields=every)}, 5)
    report.add(f"rl.stacked_{p}_read_fields_vs_all_fields.halfcheetah.paper", t["all"] / t["read"],
               f"({p} policies: gathering AWR's fields {t['read'] / len(steps) * 1e3:.2f} ms vs every field "
               f"{t['all'] / len(steps) * 1e3:.2f} ms per stacked step; 1 thread)")


def compiled_stacked(report: Report, quick: bool, p: int = 21) -> None:
    """torch.compile of the stacked critic loss + backward (maze, paper): compile seconds against
    the time it saves per step."""
    data = synthetic_dataset(ROWS, 4, 2)
    rewards = np.random.default_rng(1).standard_normal((p, ROWS)).astype(np.float32)
    stacked = StackedSteps(PAPER_PARAMS, data, rewards, [])
    stack = stacked.stack
    batch = stacked.drawer.draw()
    obs, returns = batch.observations, batch.extras["returns"]

    def eager():
        stack.critic_loss(stack.normalize(obs), returns).sum().backward()

    t0 = time.perf_counter()
    try:
        compiled_fn = torch.compile(lambda o, r: stack.critic_loss(stack.normalize(o), r).sum(), dynamic=False)
        compiled_fn(obs, returns).backward()
    except Exception as err:  # no toolchain or an unsupported op
        report.note(f"torch.compile unavailable: {type(err).__name__}: {str(err).splitlines()[0][:120]}")
        return
    compile_s = time.perf_counter() - t0
    t = interleaved({"eager": eager, "compiled": lambda: compiled_fn(obs, returns).backward()}, 30)
    saved = t["eager"] - t["compiled"]
    report.add("rl.stacked_compiled_vs_eager", t["eager"] / t["compiled"],
               f"(critic loss+backward of {p} policies: compiled {t['compiled'] * 1e3:.2f} ms vs eager "
               f"{t['eager'] * 1e3:.2f} ms; compile {compile_s:.0f} s = "
               f"{compile_s / saved if saved > 0 else float('inf'):,.0f} steps of saving)")


def cql_critic_stacked(report: Report, quick: bool, p: int = 7) -> None:
    """Would stacking pay for CQL? The critic pass of one CQL update (twin (256, 256) critics on the
    data action plus 3 x 10 sampled actions per state, 256 states: 7,936 rows per critic) for P
    policies as one EnsembleMLP of 2P members against P passes of 2 members. Forward, backward
    and a fused Adam step; the ratio is one at a time / stacked, so below 1 means stacking loses."""
    from opal_pipeline.rl.modules import EnsembleMLP

    rows = BATCH * 31

    def step_of(members: int):
        net = EnsembleMLP(members, 6, (256, 256), 1, torch.Generator().manual_seed(0))
        x = torch.randn(members, rows, 6)
        optimizer = torch.optim.Adam(net.parameters(), fused=True)

        def step() -> None:
            loss = net(x).pow(2).mean(dim=(1, 2)).sum()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        return step

    t = interleaved({"single": step_of(2), "stacked": step_of(2 * p)}, 3)
    report.add(f"rl.stacked_cql_critic_{p}_vs_one_at_a_time", p * t["single"] / t["stacked"],
               f"(CQL critic pass of {p} policies: one at a time {p * t['single'] * 1e3:.0f} ms vs stacked "
               f"{t['stacked'] * 1e3:.0f} ms; 1 thread)")


def run(report: Report, quick: bool) -> None:
    torch.set_num_threads(1)
    stacked_vs_one_at_a_time(report, quick)
    if not quick:
        refresh_vs_separate(report, quick)
        gemm_share(report, quick)
        overhead_options(report, quick)
        read_fields_vs_all(report, quick)
        compiled_stacked(report, quick)
        cql_critic_stacked(report, quick)
