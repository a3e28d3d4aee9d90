"""(a) Reward learning: achieved GFLOP/s of the ensemble against the matmul peak, and
training throughput batched vs a per-member loop vs the authors' style (batch 1 per pair);
(b) query scoring: one round's scoring of a pool, snippet-dedup vs naive per-pair, 7 members
and 30 dropout passes, and pool-size scaling.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from benchmarks.common import Report, best_time, interleaved, matmul_peak
from opal_pipeline.preference.acquisition import disagreement, information_gain
from opal_pipeline.preference.reward_models import EnsembleRewardNet, make_reward_model
from opal_pipeline.preference.training import PreferenceTrainer

HIDDEN = (512, 256, 128, 64, 32)  # the paper's reward MLP
OBS_DIM = 4  # maze2d
LENGTH = 50


def forward_flops(obs_dim: int = OBS_DIM, hidden: tuple[int, ...] = HIDDEN) -> int:
    """Multiply-adds x 2 of one state through one member."""
    sizes = (obs_dim, *hidden, 1)
    return 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def backward_flops(obs_dim: int = OBS_DIM, hidden: tuple[int, ...] = HIDDEN) -> int:
    """Weight gradients of every layer plus input gradients of all but the first."""
    sizes = (obs_dim, *hidden, 1)
    return 2 * forward_flops(obs_dim, hidden) - 2 * sizes[0] * sizes[1]


def _ensemble(members: int = 7, seed: int = 0) -> EnsembleRewardNet:
    return EnsembleRewardNet(OBS_DIM, HIDDEN, members, seed)


def _model(kind: str, members: int = 7, passes: int = 30, seed: int = 0) -> torch.nn.Module:
    zeros = torch.zeros(OBS_DIM)
    model = make_reward_model(kind, OBS_DIM, HIDDEN, members, 0.5, passes, seed, zeros, zeros + 1)
    model.eval()
    return model


def compute_bound(report: Report, quick: bool) -> dict[str, float]:
    """GFLOP/s of the batched forward, forward+backward and relabelling against the GEMM peak."""
    peaks = {}
    gen = torch.Generator().manual_seed(0)
    states = torch.randn(4096 if quick else 65536, OBS_DIM, generator=gen)
    relabel_states = torch.randn(16384 if quick else 262144, OBS_DIM, generator=gen)
    model = _ensemble()
    pairs = 8 if quick else 64
    batch = torch.randn(7, pairs * 2, LENGTH, OBS_DIM, generator=gen)
    labels = torch.rand(7, pairs, generator=gen).round()
    params = list(model.parameters())

    def fwd_bwd():
        r = model.member_rewards(batch).reshape(7, pairs, 2, LENGTH).sum(-1)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(r[..., 1] - r[..., 0], labels)
        torch.autograd.grad(loss, params)

    for threads in (1, 2):
        peak = matmul_peak(threads)
        torch.set_num_threads(threads)
        t_fwd = best_time(lambda: model.predict_rewards(states), 2 if quick else 5)
        t_fb = best_time(fwd_bwd, 2 if quick else 5)
        t_relabel = best_time(lambda: model.mean_reward(relabel_states), 2 if quick else 3)
        peak = max(peak, matmul_peak(threads))  # before and after: the best of both
        torch.set_num_threads(1)
        peaks[threads] = peak
        fwd = forward_flops() * len(states) * 7 / t_fwd / 1e9
        fb = (forward_flops() + backward_flops()) * 7 * pairs * 2 * LENGTH / t_fb / 1e9
        report.note(f"matmul peak {threads} thread(s): {peak:.1f} GFLOP/s float32")
        report.add(f"reward.forward_vs_peak.t{threads}", fwd / peak,
                   f"(ensemble of 7 forward {fwd:.1f} GFLOP/s, {len(states) * 7 / t_fwd / 1e6:.2f} M member-states/s)")
        relabel = forward_flops() * len(relabel_states) * 7 / t_relabel / 1e9
        report.add(f"reward.relabel_vs_peak.t{threads}", relabel / peak,
                   f"(relabel stage's mean_reward over {len(relabel_states):,} states: {relabel:.1f} GFLOP/s, "
                   f"1M transitions in {t_relabel * 1e6 / len(relabel_states):.1f} s)")
        report.add(f"reward.fwd_bwd_vs_peak.t{threads}", fb / peak,
                   f"(BT step, {pairs} pairs x 2 x 50 states x 7 members: {fb:.1f} GFLOP/s, {t_fb * 1e3:.0f} ms/step)")
    report.note(f"forward {forward_flops() / 1e6:.3f} MFLOP per state per member (obs dim {OBS_DIM}), "
                f"forward+backward {(forward_flops() + backward_flops()) / 1e6:.3f} MFLOP")
    return peaks


def _trainers(members: int, stacked: bool, batch_size: int, snippets: torch.Tensor) -> list[PreferenceTrainer]:
    if stacked:
        return [PreferenceTrainer(_ensemble(members), snippets, 1e-4, 0.0, batch_size, seed=1)]
    return [PreferenceTrainer(_ensemble(1, seed=m), snippets, 1e-4, 0.0, batch_size, seed=1 + m) for m in range(members)]


def training(report: Report, quick: bool) -> None:
    """Labelled pairs per second through one epoch, for all 7 members."""
    gen = torch.Generator().manual_seed(1)
    snippets = torch.randn(200, LENGTH, OBS_DIM, generator=gen)
    rng = np.random.default_rng(0)
    k = 64 if quick else 512
    left, right = rng.integers(0, 200, k), rng.integers(0, 200, k)
    labels = rng.integers(0, 2, k).astype(np.float32)
    k1 = 8 if quick else 64  # batch-1 epochs are K gradient steps: fewer labels keep them short
    variants = {
        "batched_b64": (_trainers(7, True, 64 if not quick else 16, snippets), k),
        "member_loop_b64": (_trainers(7, False, 64 if not quick else 16, snippets), k),
        "batched_b1": (_trainers(7, True, 1, snippets), k1),
        "authors_b1_loop": (_trainers(7, False, 1, snippets), k1),
    }

    def epoch(trainers, n):
        return lambda: [t.epoch(left[:n], right[:n], labels[:n]) for t in trainers]

    times = interleaved({name: epoch(tr, n) for name, (tr, n) in variants.items()}, 2 if quick else 3)
    rate = {name: variants[name][1] / t for name, t in times.items()}  # pairs/s, all members
    for name, r in rate.items():
        report.note(f"reward training {name}: {r:.1f} labelled pairs/s (7 members)")
    report.add("reward.train_batched_vs_member_loop", rate["batched_b64"] / rate["member_loop_b64"],
               "(batch 64, 7 members stacked vs a loop over 7 single nets)")
    report.add("reward.train_batched_vs_member_loop_b1", rate["batched_b1"] / rate["authors_b1_loop"],
               "(batch 1 per pair, the default schedule: stacked vs the authors' per-member loop)")
    report.add("reward.train_b64_vs_authors", rate["batched_b64"] / rate["authors_b1_loop"],
               "(pairs/s: batched batch 64 vs the authors' batch 1 per pair per member in a Python loop)")


def score_round(model: torch.nn.Module, snippets: torch.Tensor, left: np.ndarray, right: np.ndarray,
                value_fn, dedup: bool) -> np.ndarray:
    """One round's scoring as the active loop does it: returns, then the value of every pair."""
    gen = torch.Generator().manual_seed(2)
    if dedup:
        returns = model.predict_returns(snippets, gen).double().numpy()
        return value_fn(returns[left], returns[right])
    lr = model.predict_returns(snippets[left], gen).double().numpy()
    rr = model.predict_returns(snippets[right], gen).double().numpy()
    return value_fn(lr, rr)


def _pool(n_snippets: int, n_pairs: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    snippets = torch.randn(n_snippets, LENGTH, OBS_DIM, generator=gen)
    return snippets, rng.integers(0, n_snippets, n_pairs), rng.integers(0, n_snippets, n_pairs)


def scoring(report: Report, quick: bool, threads: int = 2) -> None:
    """A 10,000-pair pool from 2,000 snippets (quick: 2,000 pairs from 400), dedup vs naive."""
    torch.set_num_threads(threads)
    try:
        n_snip, n_pairs = (200, 1000) if quick else (2000, 10000)
        snippets, left, right = _pool(n_snip, n_pairs)
        naive_pairs = 50 if quick else 1000  # naive is linear in pairs: a slice of the pool prices it
        for kind, label, value_fn in (("ensemble", "7 members", information_gain),
                                      ("dropout", "30 passes", information_gain)):
            model = _model(kind)
            t = interleaved({
                "dedup": lambda: score_round(model, snippets, left, right, value_fn, True),
                "naive": lambda: score_round(model, snippets, left[:naive_pairs], right[:naive_pairs], value_fn, False),
            }, 1 if quick else 2)
            per_pair_dedup, per_pair_naive = t["dedup"] / n_pairs, t["naive"] / naive_pairs
            at_10k = per_pair_dedup * 10000 * (n_snip / n_pairs) / 0.2  # scale to 10k pairs / 2k snippets
            target = 5.0 if kind == "ensemble" else 1.0
            report.add(f"scoring.{kind}.dedup_vs_naive", per_pair_naive / per_pair_dedup,
                       f"({label}: {t['dedup']:.2f} s for {n_pairs} pairs / {n_snip} snippets, naive "
                       f"{per_pair_naive * 1e3:.2f} ms/pair; {threads} threads)")
            report.note(f"scoring {kind} ({label}) of a 10,000-pair / 2,000-snippet pool: "
                        f"{at_10k:.2f} s{' (extrapolated)' if quick else ''}; target {target:.0f} s "
                        f"-> {'meets' if at_10k < target else 'misses'} it ({target / at_10k:.2f}x)")
    finally:
        torch.set_num_threads(1)


def _dropout_returns_float_masks(model, snippets: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """The dropout scoring as it was before 16-bit masks: one torch.rand float per mask element."""
    s, length, d = snippets.shape
    w = model.head.weight.reshape(-1)
    out = []
    with torch.no_grad():
        for chunk in snippets.reshape(s * length, d).split(model.chunk_states):
            hw = model._features(chunk) * w / (1.0 - model.p)
            keep = torch.rand(chunk.shape[0], model.n_samples, hw.shape[1], generator=generator) >= model.p
            out.append(torch.bmm(keep.to(hw.dtype), hw.unsqueeze(-1)).squeeze(-1) + model.head.bias)
    return torch.cat(out).reshape(s, length, -1).sum(1)


def dropout_masks(report: Report, quick: bool) -> None:
    """Before/after of the dropout scoring change (16-bit masks vs float uniforms), 1 thread."""
    model = _model("dropout")
    snippets, _, _ = _pool(200 if quick else 2000, 10)
    t = interleaved({
        "float_masks": lambda: _dropout_returns_float_masks(model, snippets, torch.Generator().manual_seed(0)),
        "int16_masks": lambda: model.predict_returns(snippets, torch.Generator().manual_seed(0)),
    }, 3)
    report.add("scoring.dropout.int16_masks_vs_float_masks", t["float_masks"] / t["int16_masks"],
               f"({len(snippets)} snippets x 30 passes, 1 thread: {t['int16_masks']:.2f} s now, "
               f"{t['float_masks']:.2f} s with one torch.rand per mask element as before)")


def _authors_pair_returns(model, snippets: torch.Tensor, left: np.ndarray, right: np.ndarray,
                          generator: torch.Generator) -> torch.Tensor:
    """The authors' query-time dropout scoring (`utils.py:239-267`, `DropoutNet.cum_return`): for
    each pair and pass, one mask and a full forward of both snippets through the whole net."""
    out = torch.empty(len(left), 2, model.n_samples)
    with torch.no_grad():
        for i, (a, b) in enumerate(zip(left, right)):
            for k in range(model.n_samples):
                keep = (torch.rand(model.head.in_features, generator=generator) >= model.p).float() / (1 - model.p)
                for side, rows in enumerate((snippets[a], snippets[b])):
                    out[i, side, k] = model._activate(model.head(model._features(rows) * keep).squeeze(-1)).sum()
    return out


def dropout_relu_head(report: Report, quick: bool) -> None:
    """The authors' ReLU dropout head, per-pair masks (protocol paper), 1 thread: opal-pipe's
    trunk-once scoring against the authors' forward per pair and pass, and against the linear head."""
    n_snip, n_pairs = (200, 1000) if quick else (2000, 10000)
    snippets, left, right = _pool(n_snip, n_pairs)
    authors_pairs = 4 if quick else 20  # linear in pairs: a slice prices it
    zeros = torch.zeros(OBS_DIM)
    heads = {out: make_reward_model("dropout", OBS_DIM, HIDDEN, 1, 0.5, 30, 0, zeros, zeros + 1, "per_pair", out)
             for out in ("linear", "relu")}
    lt, rt = torch.from_numpy(left), torch.from_numpy(right)
    t = interleaved({
        **{out: (lambda m=m: m.predict_pair_returns(snippets, lt, rt, torch.Generator().manual_seed(0)))
           for out, m in heads.items()},
        "authors": lambda: _authors_pair_returns(heads["relu"], snippets, left[:authors_pairs], right[:authors_pairs],
                                                 torch.Generator().manual_seed(0)),
    }, 2 if quick else 3)
    per_pair_ours, per_pair_authors = t["relu"] / n_pairs, t["authors"] / authors_pairs
    report.add("scoring.dropout.relu_head_vs_authors_forward", per_pair_authors / per_pair_ours,
               f"(ReLU head, per-pair masks, 30 passes, 1 thread: {t['relu']:.2f} s for {n_pairs} pairs / "
               f"{n_snip} snippets, the authors' forward per pair and pass {per_pair_authors * 1e3:.1f} ms/pair)")
    report.add("scoring.dropout.relu_head_vs_linear_head", t["linear"] / t["relu"],
               f"(the same pool: linear head {t['linear']:.2f} s, ReLU head {t['relu']:.2f} s; below 1: the ReLU "
               f"head costs more)")


def _ensemble_rewards_batched(model: EnsembleRewardNet, states: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
    """The ensemble inference as it was before per-member GEMMs: one baddbmm per layer over
    all members (the first layer one GEMM against all members side by side), 4096-state chunks."""
    out = []
    with torch.no_grad():
        for x in states.split(chunk):
            h = (x - model.obs_mean) / model.obs_std
            w0, b0 = model.weights[0], model.biases[0]
            m, d, width = w0.shape
            h = (h @ w0.permute(1, 0, 2).reshape(d, m * width)).reshape(-1, m, width).transpose(0, 1) + b0
            for w, b in zip(model.weights[1:], model.biases[1:]):
                h = torch.baddbmm(b, torch.relu(h), w)
            out.append(h.squeeze(-1).T)
    return torch.cat(out)


def ensemble_gemm_paths(report: Report, quick: bool) -> None:
    """Before/after of the ensemble inference change (per-member addmm vs batched baddbmm)."""
    model = _ensemble()
    states = torch.randn(8192 if quick else 65536, OBS_DIM, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(model.predict_rewards(states), _ensemble_rewards_batched(model, states),
                               rtol=1e-4, atol=1e-5)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        t = interleaved({
            "batched": lambda: _ensemble_rewards_batched(model, states),
            "per_member": lambda: model.predict_rewards(states),
        }, 2 if quick else 3)
        torch.set_num_threads(1)
        report.add(f"reward.forward_per_member_vs_batched.t{threads}", t["batched"] / t["per_member"],
                   f"({len(states):,} states x 7 members, {threads} thread(s): {t['per_member']:.2f} s now, "
                   f"{t['batched']:.2f} s with one baddbmm per layer as before)")


def scaling(report: Report, quick: bool, threads: int = 2) -> None:
    """Scoring time vs pool size at 5 pairs per snippet; linear means constant time per pair."""
    torch.set_num_threads(threads)
    try:
        sizes = (300, 1000, 3000) if quick else (1000, 10000, 100000)
        kinds = ("dropout",) if quick else ("dropout", "ensemble")
        for kind in kinds:
            model = _model(kind)
            per_pair = []
            for n_pairs in sizes:
                snippets, left, right = _pool(n_pairs // 5, n_pairs)
                reps = 1 if quick or n_pairs > 10000 else 2
                t = best_time(lambda: score_round(model, snippets, left, right, information_gain, True), reps)
                per_pair.append(t / n_pairs)
                report.note(f"scoring scaling {kind}: {n_pairs:>6} pairs / {n_pairs // 5:>5} snippets "
                            f"{t:7.2f} s ({t / n_pairs * 1e6:.1f} us/pair)")
            report.add(f"scoring.{kind}.linearity", per_pair[0] / per_pair[-1],
                       f"(time per pair at {sizes[0]} / at {sizes[-1]}; 1.0 = linear, below = superlinear)")
    finally:
        torch.set_num_threads(1)


def run(report: Report, quick: bool) -> None:
    compute_bound(report, quick)
    training(report, quick)
    scoring(report, quick)
    dropout_masks(report, quick)
    dropout_relu_head(report, quick)
    ensemble_gemm_paths(report, quick)
    scaling(report, quick)
