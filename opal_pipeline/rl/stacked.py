"""Train P policies of one algorithm on one dataset at once, as one stacked model.

Every policy of a sweep cell group reads the same transitions and differs only in its reward
and its seed. Here policy i's networks are member i of ``EnsembleMLP`` stacks (weights
(P, fan_in, fan_out)), so each layer is one ``baddbmm`` over all P policies, one optimiser of
the algorithm's own kind steps all of them, and the dataset-wide refresh (AWR's returns and
advantages) runs over all P critics in one pass per chunk. Only the rewards are per policy
((P, N)); the observations, actions and next observations exist once.

Equivalence with the single-policy path (rl/trainer.train + stages/policy): policy i starts
from ``make_algorithm(algorithm, obs_dim, act_dim, params, seeds[i])``'s weights, draws its
minibatch indices from its own ``torch.Generator`` seeded ``trainer.minibatch_seed(seeds[i])``
(as the stage seeds the trainer), and its losses are the single algorithm's, summed over
policies (the parameters are disjoint, so each policy's gradient is its own loss's). Adam and
SGD act elementwise, so the updates agree with P separate runs up to float32 rounding of the
batched GEMMs (tests/rl/test_stacked.py: allclose after 60 updates). The result of each policy
is the single algorithm's ``state_dict()`` (weights, optimiser state, counter), so evaluation
and resume load it unchanged.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.rl.awr import action_bound_loss, returns_and_advantages
from opal_pipeline.rl.base import DatasetTensors, optimizer_step
from opal_pipeline.rl.modules import LOG_2PI, EnsembleMLP
from opal_pipeline.rl.registry import make_algorithm
from opal_pipeline.rl.stacked_batches import ROW_FIELDS, BatchDrawer, StackedBatch
from opal_pipeline.rl.trainer import refresh_schedule

STACKABLE: frozenset[str] = frozenset({"awr", "bc", "iql"})
"""Algorithms ``train_stacked`` supports; the others train one at a time."""

ESTIMATE_MARGIN = 1.3
"""estimate_group_bytes' margin over its itemised sum: at 1M rows x 21 AWR policies the sum was
0.66 GB and the measured peak RSS 1.18 GB, 0.35 GB of it the interpreter and torch (allocator
slack, autograd and numpy temporaries make up the rest)."""

REFRESH_CHUNK = 1024
"""Rows per chunk of the dataset-wide critic pass (cache-sized GEMMs)."""


@dataclass
class StackedResult:
    """One policy of a stacked group: its single-algorithm state and its training series."""

    state: dict[str, torch.Tensor]
    """Loadable by make_algorithm(algorithm, obs_dim, act_dim, params, seed).load_state_dict."""
    history: list[dict[str, float]]
    """Same format as rl.trainer.train returns."""


# ---------------------------------------------------------------- stacking parameters


View = Callable[[torch.Tensor, int], torch.Tensor]
"""(stacked tensor, policy index) -> that policy's view, shaped like its single parameter."""


class Links:
    """Which slice of which stacked tensor each single policy's parameter is."""

    def __init__(self) -> None:
        self.entries: list[tuple[torch.Tensor, torch.Tensor, View, int]] = []
        self.by_id: dict[int, tuple[torch.Tensor, View, int]] = {}

    def add(self, singles: Sequence[torch.Tensor], stacked: torch.Tensor, view: View) -> None:
        """Copy each single tensor into its view of `stacked` and remember the link."""
        with torch.no_grad():
            for i, single in enumerate(singles):
                view(stacked.data, i).copy_(single.data)
                self.entries.append((single, stacked, view, i))
                self.by_id[id(single)] = (stacked, view, i)

    def write_back(self) -> None:
        """Copy every stacked view back into its single parameter."""
        with torch.no_grad():
            for single, stacked, view, i in self.entries:
                single.data.copy_(view(stacked.data, i))


def _member_view(members: int) -> tuple[View, View]:
    """(weight view, bias view) of policy i in an EnsembleMLP of `members` per policy."""
    if members == 1:  # a single nn.Linear: weight (out, in) = W[i].T, bias (out,) = b[i, 0]
        return (lambda t, i: t[i].T), (lambda t, i: t[i, 0])
    return (lambda t, i: t[members * i:members * (i + 1)]), (lambda t, i: t[members * i:members * (i + 1)])


def stack_mlps(mlps: Sequence[nn.Sequential], links: Links) -> EnsembleMLP:
    """One EnsembleMLP of len(mlps) members holding the weights of plain ``mlp`` networks."""
    linears = [[m for m in net if isinstance(m, nn.Linear)] for net in mlps]
    widths = [linears[0][0].in_features] + [lin.out_features for lin in linears[0]]
    stack = EnsembleMLP(len(mlps), widths[0], widths[1:-1], widths[-1], torch.Generator())
    weight_view, bias_view = _member_view(1)
    for k in range(len(widths) - 1):
        links.add([layers[k].weight for layers in linears], stack.weights[k], weight_view)
        links.add([layers[k].bias for layers in linears], stack.biases[k], bias_view)
    return stack


def stack_ensembles(ensembles: Sequence[EnsembleMLP], links: Links) -> EnsembleMLP:
    """One EnsembleMLP of P * E members: policy i's E members are rows [E i, E (i + 1))."""
    first = ensembles[0]
    members = first.n_members
    widths = [first.weights[0].shape[1]] + [w.shape[2] for w in first.weights]
    stack = EnsembleMLP(members * len(ensembles), widths[0], widths[1:-1], widths[-1], torch.Generator())
    weight_view, bias_view = _member_view(members)
    for k in range(len(widths) - 1):
        links.add([e.weights[k] for e in ensembles], stack.weights[k], weight_view)
        links.add([e.biases[k] for e in ensembles], stack.biases[k], bias_view)
    return stack


def stack_vectors(vectors: Sequence[torch.Tensor], links: Links | None) -> torch.Tensor:
    """(P, k) stack of per-policy (k,) tensors; a Parameter (linked) when they are parameters."""
    stacked = torch.stack([v.detach() for v in vectors]).clone()
    if links is None:
        return stacked
    stacked = nn.Parameter(stacked)
    links.add(vectors, stacked, lambda t, i: t[i])
    return stacked


UNFUSED = {"fused": None, "foreach": True}
"""The stacked optimiser's kernels: foreach, not fused. The fused CPU kernels split each tensor
into a vector loop and a scalar tail, whose roundings differ, and a stacked tensor's length
grows with P, so a policy's floats would depend on how many others it trained with (a member
retrained alone after a kill would differ from its group self; the chaos soak found it).
With foreach kernels a member's update is the same to the bit at any P."""


def stack_optimizer(single: torch.optim.Optimizer, links: Links) -> torch.optim.Optimizer:
    """An optimiser of `single`'s type and hyper-parameters over the stacked tensors its
    parameters (policy 0's) live in, group by group, with foreach kernels (UNFUSED)."""
    groups = []
    for group in single.param_groups:
        params, seen = [], set()
        for p in group["params"]:
            stacked = links.by_id[id(p)][0]
            if id(stacked) not in seen:
                seen.add(id(stacked))
                params.append(stacked)
        groups.append({**{k: v for k, v in group.items() if k not in ("params", *UNFUSED)}, "params": params})
    return type(single)(groups, **{**single.defaults, **UNFUSED})


def unstack_optimizer_state(
    single: torch.optim.Optimizer, stacked: torch.optim.Optimizer, links: Links
) -> None:
    """Load into `single` (one policy's optimiser) its slices of `stacked`'s state."""
    state: dict[int, dict[str, Any]] = {}
    params = itertools.chain.from_iterable(g["params"] for g in single.param_groups)
    for index, p in enumerate(params):
        source, view, i = links.by_id[id(p)]
        if source not in stacked.state:
            continue
        state[index] = {
            name: (view(value, i).clone() if torch.is_tensor(value) and value.shape == source.shape
                   else value.clone() if torch.is_tensor(value) else value)
            for name, value in stacked.state[source].items()
        }
    single.load_state_dict({"state": state, "param_groups": single.state_dict()["param_groups"]})


# ---------------------------------------------------------------- stacked batches


@torch.inference_mode()
def members_inference(net: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """(C, in) rows shared by every member -> (E, C, out), one ``addmm`` per member and layer.

    For the no-grad dataset pass: measured 1.7x faster than the stacked ``baddbmm`` over an
    expanded input at 21 members of [128, 64] (1,024-row chunks, 1 thread)."""
    out = torch.empty((net.n_members, x.shape[0], net.weights[-1].shape[-1]), dtype=x.dtype, device=x.device)
    last = len(net.weights) - 1
    for member in range(net.n_members):
        h = x
        for k, (w, b) in enumerate(zip(net.weights, net.biases)):
            h = torch.addmm(b[member], h, w[member])
            if k < last:
                h = h.relu_()
        out[member] = h
    return out


def stacked_values(
    value_fn: Callable[[torch.Tensor], torch.Tensor], data: DatasetTensors, n_policies: int,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """V(s_t) and V(s'_t) of all P critics, two (P, N) float32 CPU tensors (rl.returns.dataset_values
    for a stack: V(s'_t) is read from V(s_{t+1}) where the next row follows; 0 at terminals).
    value_fn: (C, D) raw observations on `device` -> (P, C) values."""
    n = len(data)

    def forward(x: torch.Tensor) -> torch.Tensor:
        out = torch.empty((n_policies, x.shape[0]), dtype=torch.float32)
        for start in range(0, x.shape[0], REFRESH_CHUNK):
            chunk = x[start:start + REFRESH_CHUNK].to(device)
            out[:, start:start + REFRESH_CHUNK] = value_fn(chunk).cpu()
        return out

    with torch.inference_mode():
        values = forward(data.observations)
        next_values = torch.zeros((n_policies, n), dtype=torch.float32)
        next_values[:, :-1] = values[:, 1:]
        rows = torch.nonzero(~data.next_is_following & ~data.terminals).reshape(-1)
        if rows.numel() > 0:
            next_values[:, rows] = forward(data.next_observations[rows])
        next_values[:, data.terminals] = 0.0
    return values, next_values


# ---------------------------------------------------------------- stacked algorithms


class _Stack:
    """What every stacked algorithm shares: the singles, the links, the shared normaliser."""

    reads: frozenset[str] = frozenset({"observations", "actions"})
    """The StackedBatch fields `update` reads (ROW_FIELDS and "rewards"); the drawer gathers only these."""

    def __init__(self, singles: Sequence[Any], device: torch.device) -> None:
        self.singles, self.device, self.links = list(singles), device, Links()
        self.config = singles[0].config
        self.mean = self.std = None

    def _finish_init(self, modules: Sequence[nn.Module], vectors: Sequence[nn.Parameter] = ()) -> None:
        """Move the stacked tensors to the device, then stack the optimisers over them."""
        for module in modules:
            module.to(self.device)
        for vector in vectors:
            vector.data = vector.data.to(self.device)
        self.optimizers = {name: stack_optimizer(opt, self.links)
                           for name, opt in self._single_optimizers(self.singles[0]).items()}

    @staticmethod
    def _single_optimizers(single: Any) -> dict[str, torch.optim.Optimizer]:
        return getattr(single, "optimizers", None) or {"optimizer": single.optimizer}

    def fit_normalizer(self, data: DatasetTensors) -> None:
        """Fit policy 0's observation normaliser once and give every policy the same statistics."""
        first = self.singles[0].obs_norm
        first.fit_once(data.observations, self.config.normalize_observations)
        for single in self.singles[1:]:
            single.obs_norm.load_state_dict(first.state_dict())
        self.mean, self.std = first.mean.to(self.device), first.std.to(self.device)

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / self.std

    def prepare(self, data: DatasetTensors, rewards: torch.Tensor) -> dict[str, torch.Tensor]:
        """Dataset-level refresh; per-policy fields (P, N). Default: the normaliser only."""
        self.fit_normalizer(data)
        return {}

    def finish(self, n_updates: int) -> list[dict[str, torch.Tensor]]:
        """Each policy's single-algorithm state_dict after `n_updates` stacked updates."""
        self.links.write_back()
        states = []
        for single in self.singles:
            for name, opt in self._single_optimizers(single).items():
                unstack_optimizer_state(opt, self.optimizers[name], self.links)
            single.num_updates = n_updates
            states.append({k: v.detach().cpu().contiguous() for k, v in single.state_dict().items()})
        return states


def _gaussian_log_prob(out: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor,
                       squash: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(log pi (P, B), mean (P, B, A)) of GaussianPolicy for raw outputs (P, B, A), log-std (P, A)."""
    mean = torch.tanh(out) if squash else out
    log_std = log_std.clamp(-5.0, 1.0).unsqueeze(1)
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(dim=-1), mean


class StackedAWR(_Stack):
    """AWR (joint or alternating schedule) over P policies."""

    def __init__(self, singles: Sequence[Any], device: torch.device) -> None:
        super().__init__(singles, device)
        self.actor = stack_mlps([s.actor.net for s in singles], self.links)
        self.critic = stack_mlps([s.critic for s in singles], self.links)
        self.log_std = stack_vectors([s.actor.log_std for s in singles],
                                     self.links if self.config.learn_std else None)
        self._finish_init([self.actor, self.critic], [self.log_std])
        self.phase = singles[0].phase
        self._log_clip = math.log(self.config.weight_clip)

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        values = members_inference(self.critic, self.normalize(obs)).squeeze(-1)
        return values * self.config.value_scale if self.config.value_scale != 1.0 else values

    def prepare(self, data: DatasetTensors, rewards: torch.Tensor) -> dict[str, torch.Tensor]:
        """Returns and advantages of every policy, each (P, N) float32 (AWR.prepare, stacked)."""
        self.fit_normalizer(data)
        values, next_values = stacked_values(self._values, data, len(self.singles), self.device)
        out = {k: torch.empty(values.shape, dtype=torch.float32) for k in ("returns", "advantages")}
        for i in range(len(self.singles)):  # float64 for one policy at a time (memory)
            fields = returns_and_advantages(self.config, dataclasses.replace(data, rewards=rewards[i]),
                                            values[i].double().numpy(), next_values[i].double().numpy())
            for key, value in fields.items():
                out[key][i] = value
        return out

    def critic_loss(self, obs_n: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        target = returns / self.config.value_scale if self.config.value_scale != 1.0 else returns
        return 0.5 * (target - self.critic(obs_n).squeeze(-1)).pow(2).mean(dim=1)

    def update(self, batch: StackedBatch, step: int) -> dict[str, torch.Tensor]:
        """One stacked step; returns (P,) metrics (AWR.update's keys)."""
        returns, advantages = batch.extras["returns"], batch.extras["advantages"]
        phase = self.phase(step)
        obs_n = self.normalize(batch.observations)
        if phase == "critic":
            loss = self.critic_loss(obs_n, returns)
            optimizer_step(self.optimizers["critic_optimizer"], loss.sum())
            loss = loss.detach()
            return {"loss": loss, "critic_loss": loss, "returns_mean": returns.mean(dim=1)}
        weights = torch.exp((advantages / self.config.temperature).clamp_max(self._log_clip))
        logp, mean = _gaussian_log_prob(self.actor(obs_n), self.log_std, batch.actions.clamp(-1.0, 1.0),
                                        self.config.squash_mean)
        actor_loss = -(weights * logp).mean(dim=1)
        if self.config.action_bound_weight > 0:
            actor_loss = actor_loss + self.config.action_bound_weight * action_bound_loss(mean)
        metrics = {}
        if phase == "actor":
            loss = actor_loss
            optimizer_step(self.optimizers["actor_optimizer"], loss.sum())
        else:
            critic_loss = self.critic_loss(obs_n, returns)
            loss = critic_loss + actor_loss
            optimizer_step(self.optimizers["optimizer"], loss.sum())
            metrics["critic_loss"] = critic_loss.detach()
        with torch.no_grad():
            clip = self.config.weight_clip * (1 - 1e-6)
            return {"loss": loss.detach(), "actor_loss": actor_loss.detach(),
                    "weight_mean": weights.mean(dim=1),
                    "weight_clip_frac": (weights >= clip).float().mean(dim=1),
                    "action_mse": (mean - batch.actions).pow(2).mean(dim=(1, 2)),
                    "returns_mean": returns.mean(dim=1), **metrics}


class StackedBC(_Stack):
    """Behaviour cloning over P policies."""

    def __init__(self, singles: Sequence[Any], device: torch.device) -> None:
        super().__init__(singles, device)
        self.actor = stack_mlps([s.actor.net for s in singles], self.links)
        self.log_std = stack_vectors([s.actor.log_std for s in singles],
                                     self.links if self.config.learn_std else None)
        self._finish_init([self.actor], [self.log_std])

    def update(self, batch: StackedBatch, step: int) -> dict[str, torch.Tensor]:
        logp, mean = _gaussian_log_prob(self.actor(self.normalize(batch.observations)), self.log_std,
                                        batch.actions.clamp(-1.0, 1.0), True)
        loss = -logp.mean(dim=1)
        optimizer_step(self.optimizers["optimizer"], loss.sum())
        with torch.no_grad():
            loss = loss.detach()
            return {"loss": loss, "actor_loss": loss,
                    "action_mse": (mean - batch.actions).pow(2).mean(dim=(1, 2))}


class StackedIQL(_Stack):
    """IQL over P policies: P values, 2P critics (policy i's are members 2i, 2i + 1), P actors."""

    reads = frozenset({*ROW_FIELDS, "rewards"})

    def __init__(self, singles: Sequence[Any], device: torch.device) -> None:
        super().__init__(singles, device)
        self.value = stack_mlps([s.value for s in singles], self.links)
        self.critic = stack_ensembles([s.critic.net for s in singles], self.links)
        self.critic_target = stack_ensembles([s.critic_target.net for s in singles], self.links)
        self.critic_target.requires_grad_(False)
        self.actor = stack_mlps([s.actor.net for s in singles], self.links)
        self.log_std = stack_vectors([s.actor.log_std for s in singles], self.links)
        self._finish_init([self.value, self.critic, self.critic_target, self.actor], [self.log_std])
        self._log_clip = math.log(self.config.weight_clip)

    def _q(self, net: EnsembleMLP, obs_n: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(P, 2, B) Q values of each policy's twin critics."""
        x = torch.cat([obs_n, actions], dim=-1).repeat_interleave(2, dim=0)
        return net(x).view(obs_n.shape[0], 2, obs_n.shape[1])

    def update(self, batch: StackedBatch, step: int) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs_n = self.normalize(batch.observations)
        with torch.no_grad():
            target_q = self._q(self.critic_target, obs_n, batch.actions).min(dim=1).values
            next_v = self.value(self.normalize(batch.next_observations)).squeeze(-1)
            td_target = batch.rewards + cfg.gamma * (1.0 - batch.terminals) * next_v
        u = target_q - self.value(obs_n).squeeze(-1)
        value_loss = (torch.where(u < 0, 1.0 - cfg.expectile, cfg.expectile) * u.square()).mean(dim=1)
        u = u.detach()
        critic_loss = (self._q(self.critic, obs_n, batch.actions) - td_target.unsqueeze(1)).square().mean(dim=(1, 2))
        weights = torch.exp((u * cfg.temperature).clamp_max(self._log_clip))
        logp, mean = _gaussian_log_prob(self.actor(obs_n), self.log_std, batch.actions.clamp(-1.0, 1.0), True)
        actor_loss = -(weights * logp).mean(dim=1)
        loss = value_loss + critic_loss + actor_loss
        self.singles[0].num_updates = step
        self.optimizers["optimizer"].param_groups[2]["lr"] = self.singles[0].actor_lr()
        optimizer_step(self.optimizers["optimizer"], loss.sum())
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), cfg.tau)
            return {"loss": loss.detach(), "value_loss": value_loss.detach(),
                    "critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach(),
                    "advantage_mean": u.mean(dim=1), "weight_mean": weights.mean(dim=1),
                    "action_mse": (mean - batch.actions).square().mean(dim=(1, 2)),
                    "q_data": target_q.mean(dim=1)}


STACKS: dict[str, type[_Stack]] = {"awr": StackedAWR, "bc": StackedBC, "iql": StackedIQL}


# ---------------------------------------------------------------- the loop


class _StackedWindow:
    """Per-policy running sums of (P,) metrics; each key averaged over the steps reporting it."""

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, int] = {}

    def add(self, metrics: Mapping[str, torch.Tensor]) -> None:
        for key, value in metrics.items():
            self.sums[key] = self.sums[key] + value if key in self.sums else value.clone()
            self.counts[key] = self.counts.get(key, 0) + 1

    def rows(self, step: int, n_policies: int) -> list[dict[str, float]]:
        """One {"step", metric: mean} dict per policy; then a fresh window."""
        means = {k: (v.double() / self.counts[k]).cpu().tolist() for k, v in self.sums.items()}
        self.sums, self.counts = {}, {}
        return [{"step": step, **{k: float(v[i]) for k, v in means.items()}} for i in range(n_policies)]


def _checked(algorithm: str, data: TransitionDataset, rewards: np.ndarray, seeds: Sequence[int],
             ints: Mapping[str, Any]) -> np.ndarray:
    """`rewards` as a C-contiguous (P, N) float32 array, after checking every argument."""
    if algorithm not in STACKABLE:
        raise ValueError(f"train_stacked: '{algorithm}' cannot be stacked; stackable: {sorted(STACKABLE)}")
    for name, value in ints.items():
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise ValueError(f"train_stacked: '{name}' must be a positive int (got {value!r})")
    rewards = np.asarray(rewards)
    if len(seeds) == 0 or rewards.shape != (len(seeds), len(data)):
        raise ValueError(f"train_stacked: rewards have shape {rewards.shape}; expected "
                         f"({len(seeds)}, {len(data)}) = (policies, transitions), at least one policy")
    if not np.issubdtype(rewards.dtype, np.floating) or not np.isfinite(rewards).all():
        raise ValueError(f"train_stacked: rewards must be finite floats (got dtype {rewards.dtype})")
    return np.ascontiguousarray(rewards, dtype=np.float32)


def train_stacked(
    algorithm: str,
    params: Mapping[str, Any],
    data: TransitionDataset,
    rewards: np.ndarray,
    seeds: Sequence[int],
    *,
    n_updates: int,
    batch_size: int,
    log_every: int,
    device: str = "cpu",
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[StackedResult]:
    """Train len(seeds) policies of `algorithm` at once; result i is the policy of seed seeds[i].

    rewards: (P, N) float32, row i policy i's reward (already normalised / buffered by the
    caller); seeds: init seeds as ``make_algorithm`` takes them (minibatches use
    ``minibatch_seed``); n_updates, batch_size, log_every: as rl.trainer.train; threads: torch
    threads for the run (restored after); progress(step, n_updates) after each logged window.
    """
    rewards = _checked(algorithm, data, rewards, seeds, {"n_updates": n_updates,
                                                         "batch_size": batch_size, "log_every": log_every})
    previous_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        target = torch.device(device)
        singles = [make_algorithm(algorithm, data.obs_dim, data.act_dim, dict(params), s) for s in seeds]
        stack = STACKS[algorithm](singles, target)
        tensors = DatasetTensors.from_dataset(data, rewards[0])
        rewards_t = torch.from_numpy(rewards)
        rows = {"observations": tensors.observations, "actions": tensors.actions,
                "next_observations": tensors.next_observations, "terminals": tensors.terminals}
        drawer = BatchDrawer({k: (v.float() if k == "terminals" else v).to(target)
                              for k, v in rows.items() if k in stack.reads},
                             rewards_t.to(target) if "rewards" in stack.reads else None,
                             seeds, batch_size, target)
        histories = _loop(stack, drawer, tensors, rewards_t, refresh_schedule(singles[0]),
                          n_updates, log_every, progress)
        states = stack.finish(n_updates)
    finally:
        torch.set_num_threads(previous_threads)
    return [StackedResult(state=s, history=h) for s, h in zip(states, histories)]


def _loop(stack: _Stack, drawer: BatchDrawer, tensors: DatasetTensors, rewards: torch.Tensor,
          refresh_due: Callable[[int], bool], n_updates: int, log_every: int,
          progress: Callable[[int, int], None] | None) -> list[list[dict[str, float]]]:
    """The update loop of train_stacked; returns each policy's series."""
    n_policies = len(stack.singles)
    histories: list[list[dict[str, float]]] = [[] for _ in range(n_policies)]
    window = _StackedWindow()
    for step in range(n_updates):
        if refresh_due(step):
            drawer.extras = {k: v.to(drawer.device) for k, v in stack.prepare(tensors, rewards).items()}
        window.add(stack.update(drawer.draw(), step))
        if (step + 1) % log_every == 0 or step + 1 == n_updates:
            for history, row in zip(histories, window.rows(step + 1, n_policies)):
                history.append(row)
            if progress is not None:
                progress(step + 1, n_updates)
    return histories


# ---------------------------------------------------------------- memory


def estimate_group_bytes(
    algorithm: str, params: Mapping[str, Any], obs_dim: int, act_dim: int, n_policies: int,
    n_transitions: int, batch_size: int,
) -> int:
    """Upper estimate of the bytes train_stacked holds for a group (the caller's dataset and
    rewards included; the interpreter and torch runtime, ~300 MB, not).

    Shared rows once (obs, next obs, actions, flags); rewards twice (caller's and ours) and AWR's
    returns/advantages plus the refresh's float32 values per policy (float64 only for the
    policy whose returns are being computed); weights, gradients and two
    optimiser moments per parameter; activations of a step (about 4 copies of every layer's
    output, IQL's twin critics double their share).
    """
    single = make_algorithm(algorithm, obs_dim, act_dim, dict(params), 0)
    n_params = sum(p.numel() for m in vars(single).values() if isinstance(m, nn.Module)
                   for p in m.parameters())
    widths = sum(p.shape[0] for m in vars(single).values() if isinstance(m, nn.Module)
                 for name, p in m.named_parameters() if name.endswith("bias"))
    rows = n_transitions * ((2 * obs_dim + act_dim) * 4 + 8)
    per_policy_rows = n_transitions * 4 * 2
    if algorithm == "awr":  # returns, advantages, float32 values and next values per policy
        per_policy_rows += n_transitions * 4 * 4
        rows += n_transitions * 8 * 8  # one policy's float64 TD(lambda) temporaries at a time
    model = n_params * 4 * 4
    activations = batch_size * (widths + 2 * obs_dim + act_dim) * 4 * 4 * (2 if algorithm == "iql" else 1)
    return int(ESTIMATE_MARGIN * (rows + n_policies * (per_policy_rows + model + activations)))
