"""Stage `reward`: active preference learning of a Bradley-Terry reward model.

Writes model.safetensors + model.json (how to rebuild it), labels.parquet (every query
asked, its value and its answer) and the per-round series.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from safetensors.torch import load_file, save_file

from opal_pipeline.config.schema import RewardConfig
from opal_pipeline.data.schema import TransitionDataset, read_parquet
from opal_pipeline.data.snippets import QueryPool, snippet_rows
from opal_pipeline.preference.active_learning import run_active_learning
from opal_pipeline.preference.dead_head import draw_live_head
from opal_pipeline.preference.labelers import OracleLabeler, OracleNoise, snippet_sums
from opal_pipeline.preference.reward_models import make_reward_model
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput, write_left_out
from opal_pipeline.stages.dataset import DATASET_FILE, NO_TRUTH
from opal_pipeline.stages.params import StageParams, keyed_when_set, not_keyed
from opal_pipeline.store.keys import sub_seed

MODEL_FILE = "model.safetensors"
MODEL_SPEC_FILE = "model.json"
LABELS_FILE = "labels.parquet"


@dataclass(frozen=True, kw_only=True)
class RewardParams(RewardConfig, StageParams):
    """The workflow's `reward` section (the schedule), the query method, the experiment seed
    and who labels: the oracle (its noise, when not perfect), a person (annotator, the
    answers they learn from, the instruction; their answers' digest goes to the manifest) or
    a labels file (its digest and annotator; `labels_path` says where it is, unkeyed)."""

    method: str
    model: str
    acquisition: str
    seed: int
    labeler: str = "oracle"
    oracle: dict[str, Any] | None = keyed_when_set()
    annotator: str | None = keyed_when_set()
    learn_from: list[str] | None = keyed_when_set()
    instruction: str | None = keyed_when_set()
    labels: dict[str, Any] | None = keyed_when_set()
    dropout_output: str | None = keyed_when_set()
    """A dropout model's head when it is not linear ("relu"); None (linear, and every ensemble)
    keeps the keys of rewards learned before the setting existed."""
    dropout_dead_head: str | None = keyed_when_set()
    """"redraw" when a dead ReLU dropout head's initial weights are re-drawn; None (keep, the
    authors' init) keeps the keys of rewards learned before the setting existed."""
    dropout_sampler: int | None = keyed_when_set()
    """2 for dropout models: their query-time mask sampler changed (16-bit masks), so dropout
    rewards cached with the old sampler are recomputed; ensemble keys are kept."""
    labels_path: str | None = not_keyed(None)
    policy_rounds: list[int] = not_keyed([])
    """Every round's model is saved; this picks which get relabelled (relabel nodes)."""
    last_round_policy: bool = not_keyed(True)
    """Which cells exist (SweepConfig.experiments), not how a reward learns: left out of the key,
    as it was before the setting existed."""
    threads: int = not_keyed(1)

    @property
    def schedule(self) -> RewardConfig:
        """The section as RewardConfig (what the active-learning loop reads)."""
        return self


def reward_states(data: TransitionDataset) -> torch.Tensor:
    """(N, D) the states rewards are learned on: s_{t+1}, so r(s_{t+1}) lines up with gt_rewards[t]."""
    return torch.from_numpy(data.next_observations)


def build_model(spec: dict[str, Any]) -> torch.nn.Module:
    """A fresh reward model from model.json's spec (weights not loaded)."""
    zeros = torch.zeros(spec["obs_dim"])
    return make_reward_model(spec["kind"], spec["obs_dim"], tuple(spec["hidden_sizes"]), spec["ensemble_size"],
                             spec["dropout"], spec["dropout_passes"], spec["seed"], zeros, zeros + 1,
                             spec.get("dropout_mask", "per_state"), spec.get("dropout_output", "linear"),
                             init_draw=spec.get("init_draw", 0))


def round_file(round_index: int) -> str:
    return f"rounds/model_round{round_index:03d}.safetensors"


def load_reward_model(folder: Path, round_index: int | None = None) -> torch.nn.Module:
    """The trained reward model of a reward artifact: after the last round, or after `round_index`."""
    model = build_model(json.loads((folder / MODEL_SPEC_FILE).read_text()))
    path = folder / (MODEL_FILE if round_index is None else round_file(round_index))
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no reward model after round {round_index} (the loop stopped earlier)")
    model.load_state_dict(load_file(path))
    model.eval()
    return model


def heldout_accuracy(model: torch.nn.Module, states: torch.Tensor, left: np.ndarray, right: np.ndarray,
                     length: int, gt: np.ndarray) -> float:
    """Fraction of held-out pairs (ground-truth ties dropped) the model's point estimate orders
    like the ground truth."""
    true_left, true_right = snippet_sums(gt, left, length), snippet_sums(gt, right, length)
    keep = true_left != true_right
    if not keep.any():
        return float("nan")
    rewards = model.mean_reward(states[snippet_rows(np.concatenate([left, right]), length).reshape(-1)])
    returns = rewards.reshape(-1, length).sum(1).double().numpy()
    pred_left, pred_right = returns[: len(left)], returns[len(left):]
    return float(np.mean((pred_right > pred_left)[keep] == (true_right > true_left)[keep]))


def run(ctx: StageContext) -> StageOutput:
    p: RewardParams = ctx.params
    schedule: RewardConfig = p.schedule
    dataset_path = ctx.inputs["dataset"].file(DATASET_FILE)
    data = read_parquet(dataset_path)
    pool = QueryPool.read(ctx.inputs["pool"].path)
    states = reward_states(data)
    train_pool, labeler = pool, None
    if p.labels_path:  # labels from a file: learn from its pairs, in one round
        from opal_pipeline.data.labels_file import TableLabeler, file_pool, read_labels

        table = read_labels(p.labels_path, p.labels["annotator"])
        train_pool, labeler = file_pool(table, pool), TableLabeler(table)
        schedule = dataclasses.replace(schedule, initial_pairs=len(table), rounds=0)
    snippets = states[snippet_rows(train_pool.snippet_starts, train_pool.length)]  # (S, L, D)
    spec = {"kind": p.model, "obs_dim": data.obs_dim, "hidden_sizes": list(schedule.hidden_sizes),
            "ensemble_size": schedule.ensemble_size, "dropout": schedule.dropout,
            "dropout_passes": schedule.dropout_passes, "dropout_mask": schedule.dropout_mask, "seed": ctx.seed,
            "dropout_output": p.dropout_output or "linear"}
    sample = np.random.default_rng(sub_seed(ctx.seed, "reward/correlation_sample")).choice(len(data), min(schedule.correlation_sample, len(data)),
                                                        replace=False)
    obs_mean, obs_std = states.mean(0), states.std(0)

    def initial_model(draw: int = 0) -> torch.nn.Module:
        return make_reward_model(spec["kind"], data.obs_dim, tuple(schedule.hidden_sizes), schedule.ensemble_size,
                                 schedule.dropout, schedule.dropout_passes, ctx.seed, obs_mean, obs_std,
                                 schedule.dropout_mask, spec["dropout_output"], init_draw=draw)

    init_metrics: dict[str, float] = {}
    if p.dropout_dead_head == "redraw":
        kept = draw_live_head(initial_model, states[sample])
        model, spec["init_draw"] = kept.model, kept.draw
        init_metrics = {"reward/init_draw": float(kept.draw),
                        "reward/zero_share_at_init": kept.zero_shares[kept.draw],
                        "reward/zero_share_at_first_draw": kept.zero_shares[0]}
        shares = ", ".join(f"{v:.2f}" for v in kept.zero_shares)
        ctx.progress(0, schedule.rounds, "round", f"initial head: draw {kept.draw} kept (zero shares {shares})")
    else:
        model = initial_model()
    if labeler is None:
        labeler = ctx.labeler_for(dataset_path, p) if ctx.labeler_for else OracleLabeler(
            data.gt_rewards, OracleNoise(**p.oracle) if p.oracle else None)
    gt_sample = data.gt_rewards[sample].astype(np.float64) if data.has_truth else None

    def on_round_end(round_index: int, net: torch.nn.Module) -> dict[str, float]:
        save_file({k: v.detach().clone().contiguous() for k, v in net.state_dict().items()},
                  ctx.out / round_file(round_index))
        if gt_sample is None:
            ctx.progress(round_index, schedule.rounds, "round", "no ground truth: no held-out accuracy")
            return {}
        learned = net.mean_reward(states[sample]).double().numpy()
        corr = float(np.corrcoef(learned, gt_sample)[0, 1]) if learned.std() > 0 and gt_sample.std() > 0 else 0.0
        accuracy = heldout_accuracy(net, states, pool.heldout_left_starts, pool.heldout_right_starts,
                                    pool.length, data.gt_rewards)
        ctx.progress(round_index, schedule.rounds, "round", f"held-out accuracy {accuracy:.3f}")
        ctx.log_metrics(round_index, {"reward/heldout_accuracy": accuracy, "reward/gt_correlation": corr})
        return {"reward/heldout_accuracy": accuracy, "reward/gt_correlation": corr}

    (ctx.out / "rounds").mkdir()
    result = run_active_learning(model, train_pool, snippets, labeler, p.acquisition, schedule, ctx.seed,
                                 on_round_end)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, ctx.out / MODEL_FILE)
    (ctx.out / MODEL_SPEC_FILE).write_text(json.dumps(spec, sort_keys=True))
    rows = result.labels
    pq.write_table(pa.table({
        "round": pa.array([r.round for r in rows], pa.int64()),
        "pair_id": pa.array([r.pair_id for r in rows], pa.int64()),
        "left_start": pa.array([r.left_start for r in rows], pa.int64()),
        "right_start": pa.array([r.right_start for r in rows], pa.int64()),
        "label": pa.array([r.label for r in rows], pa.float64()),
        "value": pa.array([r.value for r in rows], pa.float64()),
    }), ctx.out / LABELS_FILE)
    if gt_sample is None:
        write_left_out(ctx.out, {"reward/heldout_accuracy": NO_TRUTH, "reward/gt_correlation": NO_TRUTH})
    final = {name: points[-1][1] for name, points in result.series.items()}
    return StageOutput(metrics={**{f"{k}_final": v for k, v in final.items()}, **init_metrics}, series=result.series,
                       record=labels_record(p, rows))


def labels_record(params: RewardParams, rows: list) -> dict[str, Any]:
    """The manifest's note of who labelled and a digest of the answers used (in their order)."""
    from opal_pipeline.data.labels_file import answers_digest

    keyed = params.key_fields()
    who = {k: keyed[k] for k in ("labeler", "annotator", "learn_from", "instruction", "oracle", "labels")
           if k in keyed}
    return {"labels_source": who, "answers_sha256": answers_digest([(r.left_start, r.right_start, r.label)
                                                                    for r in rows])}


# 3: the dropout network's weights and training masks come from derive_seed generators (no
# global torch seeding), and the paper protocol's schedule settings exist.
STAGE = StageDef("reward", 3, run, RewardParams, memory_mb=1024)
