"""The OPAL active-learning loop (the paper's Algorithm 1, reward-learning half).

Label `initial_pairs` random pairs and train `initial_epochs`; then each round score
every pool snippet once under every posterior sample, value every candidate pair,
query the best `queries_per_round` (distinct snippets within a batch), and train
`epochs_per_round` more epochs on all labels.

The authors' variants (protocol: paper) are settings of the schedule: each member's own
initial pairs (`member_initial_pairs`), a new Adam each round (`fresh_optimizer`), queried
pairs kept in the pool (`remove_queried: false`), information gain in bits with beta = 10.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from opal_pipeline.config.schema import RewardConfig
from opal_pipeline.data.snippets import QueryPool
from opal_pipeline.preference.acquisition import ACQUISITIONS, select_batch
from opal_pipeline.preference.labelers import Labeler, Query
from opal_pipeline.preference.reward_models import RewardModel
from opal_pipeline.preference.training import PreferenceTrainer
from opal_pipeline.store.keys import derive_seed, sub_seed


@dataclass
class LabelRecord:
    round: int
    pair_id: int
    left_start: int
    right_start: int
    label: float | None
    value: float


@dataclass
class ActiveLearningResult:
    labels: list[LabelRecord] = field(default_factory=list)
    series: dict[str, list[tuple[int, float]]] = field(default_factory=dict)

    def log(self, step: int, metrics: dict[str, float]) -> None:
        for name, value in metrics.items():
            self.series.setdefault(name, []).append((step, float(value)))


RoundHook = Callable[[int, RewardModel], dict[str, float]]


def _initial_pairs(n_pairs: int, schedule: RewardConfig, members: int, seed: int,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """Per member, the pool pair ids it is first trained on: one shared draw (opal), or with
    `member_initial_pairs` each member's own draw, seeded by (seed, member index) as the
    authors' `np.random.seed(member)` per ensemble member."""
    k = min(schedule.initial_pairs, n_pairs)
    if not schedule.member_initial_pairs:
        return [rng.choice(n_pairs, size=k, replace=False)] * members
    return [np.random.default_rng(derive_seed(seed, "reward/initial_pairs", m)).choice(n_pairs, size=k, replace=False)
            for m in range(members)]


def run_active_learning(model: RewardModel, pool: QueryPool, snippets: torch.Tensor, labeler: Labeler,
                        acquisition: str, schedule: RewardConfig, seed: int,
                        on_round_end: RoundHook | None = None) -> ActiveLearningResult:
    """Run the schedule; `snippets` (S, L, D) are the pool snippets' states (row s = pool.snippet_starts[s]).

    `on_round_end(round, model)` returns extra metrics to log at that round (held-out
    accuracy, correlation with the ground truth...); round 0 is after the initial pairs.
    """
    loop = _Loop(model, pool, snippets, labeler, schedule, seed, on_round_end)
    loop.start()
    value_fn = ACQUISITIONS[acquisition]
    for round_index in range(1, schedule.rounds + 1):
        if not loop.query_round(round_index, value_fn):
            break
    return loop.result


class _Loop:
    """The state of one active-learning run: the labels so far (per member: the pair ids it
    trains on), the pairs still open, the trainer and the generators (seeded from `seed`)."""

    def __init__(self, model: RewardModel, pool: QueryPool, snippets: torch.Tensor, labeler: Labeler,
                 schedule: RewardConfig, seed: int, on_round_end: RoundHook | None) -> None:
        self.model, self.pool, self.snippets, self.labeler = model, pool, snippets, labeler
        self.schedule, self.seed, self.on_round_end = schedule, seed, on_round_end
        self.rng = np.random.default_rng(seed)
        self.trainer = PreferenceTrainer(model, snippets, schedule.learning_rate, schedule.weight_decay,
                                         schedule.batch_size, sub_seed(seed, "reward/trainer"))
        self.score_generator = torch.Generator().manual_seed(sub_seed(seed, "reward/scoring"))
        self.result = ActiveLearningResult()
        self.open_pairs = np.ones(len(pool.left), dtype=bool)
        self.answered: dict[int, float] = {}  # pool pair id -> label
        self.own: list[list[int]] = [[] for _ in range(self.trainer.members)]  # per member, its pair ids

    def start(self) -> None:
        """Round 0: label the initial pairs (each member's own, or one shared draw) and train."""
        firsts = _initial_pairs(len(self.pool.left), self.schedule, self.trainer.members, self.seed, self.rng)
        first = np.array(list(dict.fromkeys(int(p) for ids in firsts for p in ids)), dtype=np.int64)
        self.ask(first, np.zeros(len(first)), 0)
        for m, ids in enumerate(firsts):
            self.own[m] += [int(p) for p in ids]
        self.end_round(0, self.train(self.schedule.initial_epochs), np.zeros(0))

    def query_round(self, round_index: int, value_fn: Callable[..., np.ndarray]) -> bool:
        """Score the open pairs, ask the best batch, train on all labels; False when none is open."""
        schedule, pool = self.schedule, self.pool
        candidates = np.flatnonzero(self.open_pairs)
        if len(candidates) == 0:
            return False
        self.model.eval()
        left_ids, right_ids = pool.left[candidates], pool.right[candidates]
        left_returns, right_returns = self.model.predict_pair_returns(
            self.snippets, torch.as_tensor(left_ids), torch.as_tensor(right_ids), self.score_generator)  # (P, n)
        self.model.train()
        values = value_fn(left_returns.double().numpy(), right_returns.double().numpy(), rng=self.rng,
                          beta=schedule.rationality, base=schedule.entropy_base)
        chosen = select_batch(values, left_ids, right_ids, min(schedule.queries_per_round, len(candidates)))
        self.ask(candidates[chosen], values[chosen], round_index)
        for ids in self.own:
            ids += [int(p) for p in candidates[chosen]]
        if schedule.fresh_optimizer:
            self.trainer.reset_optimizer()
        self.end_round(round_index, self.train(schedule.epochs_per_round), values[chosen])
        return True

    def ask(self, pair_ids: np.ndarray, values: np.ndarray, round_index: int) -> None:
        """Put `pair_ids` to the labeler and record every answer (None: skipped)."""
        pool = self.pool
        queries = [Query(int(p), int(pool.snippet_starts[pool.left[p]]), int(pool.snippet_starts[pool.right[p]]),
                         pool.length, round_index) for p in pair_ids]
        answers = self.labeler.label(queries)
        for pair, value, query, answer in zip(pair_ids, values, queries, answers):
            self.result.labels.append(LabelRecord(round_index, int(pair), query.left_start, query.right_start,
                                                  answer, float(value)))
            if answer is not None:
                self.answered[int(pair)] = float(answer)
            if self.schedule.remove_queried:
                self.open_pairs[pair] = False

    def label_sets(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per member (left snippet ids, right snippet ids, labels) of its answered pairs."""
        sets = []
        for ids in self.own:
            kept = np.array([p for p in ids if p in self.answered], dtype=np.int64)
            sets.append((self.pool.left[kept], self.pool.right[kept],
                         np.array([self.answered[p] for p in kept], dtype=np.float32)))
        return sets

    def train(self, epochs: int) -> float:
        loss = float("nan")
        for _ in range(epochs):
            loss = self.trainer.epoch(self.label_sets())
        return loss

    def end_round(self, round_index: int, loss: float, values: np.ndarray) -> None:
        metrics = {"reward/labels": sum(r.label is not None for r in self.result.labels),  # answered queries
                   "reward/train_loss": loss,
                   "reward/query_value": float(np.mean(values)) if len(values) else 0.0}
        if self.on_round_end is not None:
            metrics.update(self.on_round_end(round_index, self.model))
        self.result.log(round_index, metrics)
