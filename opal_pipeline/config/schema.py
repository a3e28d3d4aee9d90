"""The workflow's sections, every field with its default and one-line doc.

The paper's values are the defaults; a task may carry its own defaults (the mazes ask
1 query per round, the MuJoCo tasks 10), and a workflow overrides both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from opal_pipeline.config.validate import Where, doc_field
from opal_pipeline.config.yaml_source import ConfigError


POOL_LAYOUTS = ("random", "consecutive")
DROPOUT_MASKS = ("per_state", "per_pair")
DROPOUT_OUTPUTS = ("linear", "relu")
DROPOUT_DEAD_HEADS = ("keep", "redraw")
RL_DEVICES = ("cpu", "auto", "cuda")


def _one_of(where: Where, value: str, names: tuple[str, ...]) -> None:
    if value not in names:
        raise ConfigError(f"{where.describe()}: got {value!r}; expected one of {', '.join(names)}")


def _positive(where: Where, **values: float) -> None:
    for name, value in values.items():
        if value <= 0:
            raise ConfigError(f"{where.child(name).describe()}: got {value}; expected a positive number")


@dataclass(frozen=True)
class DatasetConfig:
    steps: int = doc_field(1_000_000, "transitions to generate (paper: 1M)")
    seed: int = doc_field(0, "seed of the data generator; one dataset serves every experiment seed")
    action_noise: float = doc_field(0.5, "std of the Gaussian noise added to the controller's actions")
    path: str | None = doc_field(None, "a dataset used instead of generating: Parquet, Minari folder or D4RL HDF5")
    supervisor: str | None = doc_field(None, "module:function scoring each transition: your own ground truth")

    def check(self, where: Where) -> None:
        _positive(where, steps=self.steps)


@dataclass(frozen=True)
class QueryConfig:
    snippet_length: int = doc_field(50, "states per snippet")
    pool_snippets: int = doc_field(2000, "distinct snippets the candidate pairs are drawn from")
    pool_pairs: int = doc_field(10000, "candidate snippet pairs in the query pool")
    heldout_pairs: int = doc_field(500, "oracle-labelled pairs kept aside for held-out accuracy")
    pool_fraction: float = doc_field(1.0, "pool snippets come from the first this fraction of the dataset "
                                          "(paper: 0.1; held-out pairs come from the rest)")
    pool_layout: str = doc_field("random", "random: distinct snippets at random starts; consecutive: the "
                                           "authors' back-to-back snippets from row 0")

    def check(self, where: Where) -> None:
        _positive(where, snippet_length=self.snippet_length, pool_snippets=self.pool_snippets,
                  pool_pairs=self.pool_pairs, heldout_pairs=self.heldout_pairs)
        if self.pool_snippets < 2:
            raise ConfigError(f"{where.child('pool_snippets').describe()}: expected at least 2")
        if not 0.0 < self.pool_fraction <= 1.0:
            raise ConfigError(f"{where.child('pool_fraction').describe()}: got {self.pool_fraction}; "
                              f"expected 0 < fraction <= 1")
        _one_of(where.child("pool_layout"), self.pool_layout, POOL_LAYOUTS)


@dataclass(frozen=True)
class RewardConfig:
    hidden_sizes: list[int] = doc_field([512, 256, 128, 64, 32], "reward MLP hidden layer sizes")
    ensemble_size: int = doc_field(7, "ensemble members, each from its own init seed")
    dropout: float = doc_field(0.5, "dropout probability on the last hidden layer (dropout models)")
    dropout_passes: int = doc_field(30, "stochastic forward passes per snippet at query time")
    dropout_mask: str = doc_field("per_state", "per_state: a fresh mask per state; per_pair (paper): one mask "
                                               "per pass shared by every state of both snippets of a pair")
    dropout_output: str = doc_field("linear", "the dropout net's output: linear (any sign), or relu (paper: the authors' "
                                              "DropoutNet, every reward >= 0); ensembles are linear either way")
    dropout_dead_head: str = doc_field("keep", "a relu head that gives 0 on most states before any label cannot learn "
                                               "(no pair has a gradient): keep it (paper: the authors' init) or "
                                               "redraw its initial weights until it is alive (a deviation)")
    initial_pairs: int = doc_field(5, "random pairs labelled before the first active round")
    initial_epochs: int = doc_field(5, "training epochs on the initial pairs")
    rounds: int = doc_field(10, "active-learning rounds")
    queries_per_round: int = doc_field(1, "pairs queried per round (a batch when above 1)")
    epochs_per_round: int = doc_field(1, "training epochs after each round")
    batch_size: int = doc_field(1, "pairs per gradient step (the authors' code: 1)")
    learning_rate: float = doc_field(1e-4, "Adam learning rate")
    weight_decay: float = doc_field(0.0, "Adam weight decay")
    fresh_optimizer: bool = doc_field(False, "a new Adam each round (paper) instead of one kept across rounds")
    member_initial_pairs: bool = doc_field(False, "each ensemble member draws its own initial pairs (paper)")
    remove_queried: bool = doc_field(True, "a queried pair leaves the pool")
    rationality: float = doc_field(10.0, "Bradley-Terry rationality beta used by information gain (the authors' "
                                         "10; opal's 1 until #14 scored lower held-out accuracy)")
    entropy_base: float = doc_field(2.718281828459045, "base of information gain's logarithms: e (nats) or "
                                                       "2 (bits, paper)")
    correlation_sample: int = doc_field(20000, "transitions sampled for reward/gt_correlation")
    policy_rounds: list[int] = doc_field([], "earlier rounds whose reward also gets a policy (the last does too, "
                                             "unless last_round_policy is false)")
    last_round_policy: bool = doc_field(True, "a policy on the last round's reward; false trains only "
                                              "policy_rounds' policies, for a curve whose end point another run made")
    threads: int = doc_field(1, "torch threads (and Ray CPUs) of the reward stage")

    @property
    def earlier_policy_rounds(self) -> list[int]:
        """The rounds of `policy_rounds` before the last, sorted: each adds a policy cell."""
        return sorted(set(self.policy_rounds) - {self.rounds})

    def check(self, where: Where) -> None:
        _positive(where, ensemble_size=self.ensemble_size, dropout_passes=self.dropout_passes,
                  initial_pairs=self.initial_pairs, queries_per_round=self.queries_per_round,
                  batch_size=self.batch_size, learning_rate=self.learning_rate, threads=self.threads,
                  correlation_sample=self.correlation_sample)
        if self.rounds < 0 or self.initial_epochs < 0 or self.epochs_per_round < 0:
            raise ConfigError(f"{where.describe()}: rounds and epochs must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"{where.child('dropout').describe()}: got {self.dropout}; expected 0 <= p < 1")
        bad = [r for r in self.policy_rounds if not 0 <= r <= self.rounds]
        if bad:
            raise ConfigError(f"{where.child('policy_rounds').describe()}: rounds {bad} are outside 0..{self.rounds}")
        if not self.hidden_sizes or min(self.hidden_sizes) <= 0:
            raise ConfigError(f"{where.child('hidden_sizes').describe()}: expected positive layer sizes")
        _one_of(where.child("dropout_mask"), self.dropout_mask, DROPOUT_MASKS)
        _one_of(where.child("dropout_output"), self.dropout_output, DROPOUT_OUTPUTS)
        _one_of(where.child("dropout_dead_head"), self.dropout_dead_head, DROPOUT_DEAD_HEADS)
        if self.entropy_base <= 1.0:
            raise ConfigError(f"{where.child('entropy_base').describe()}: got {self.entropy_base}; expected > 1")


@dataclass(frozen=True)
class RLConfig:
    updates: int = doc_field(100_000, "gradient updates per policy (AWR with critic_steps and actor_steps, as under "
                                      "protocol paper: iterations of that many critic then actor updates)")
    batch_size: int = doc_field(256, "transitions per update")
    normalize_reward: Any = doc_field("auto", "true (z-score), false (as given), auto: z-score without terminals, "
                                               "divide by the std only with them (keeps the survival sign), or "
                                               "nonnegative: shift the smallest reward to 0, divide by the std "
                                               "(anchors a learned reward's free offset: surviving never costs)")
    replay_buffer: int | None = doc_field(None, "train on the last N transitions, in order (paper: 50000); null = all")
    log_every: int = doc_field(1000, "updates between logged training metrics")
    checkpoint_every: int | None = doc_field(10_000, "updates between resumable checkpoints of a policy trained "
                                                     "alone (and one at its end): a rerun, or a run of more "
                                                     "updates, goes on from there; null = none")
    threads: int = doc_field(1, "torch threads (and Ray CPUs) of one policy seed")
    device: str = doc_field("auto", "where policies train: cpu, cuda, or auto (cuda if one is available)")
    batched_policies: bool = doc_field(True, "train a task's policies that share data and networks as one stacked model")
    group_size: int | None = doc_field(None, "most policies in one stacked group (groups train side by side, "
                                             "one task each); null = one group of all")
    params: dict[str, Any] = doc_field({}, "per-algorithm settings, e.g. {awr: {temperature: 1.0}}")

    def check(self, where: Where) -> None:
        _positive(where, updates=self.updates, batch_size=self.batch_size,
                  log_every=self.log_every, threads=self.threads)
        if not (isinstance(self.normalize_reward, bool) or self.normalize_reward in ("auto", "nonnegative")):
            raise ConfigError(f"{where.child('normalize_reward').describe()}: got {self.normalize_reward!r}; "
                              f"expected true, false, auto or nonnegative")
        if self.replay_buffer is not None:
            _positive(where, replay_buffer=self.replay_buffer)
        if self.group_size is not None:
            _positive(where, group_size=self.group_size)
        if self.checkpoint_every is not None:
            _positive(where, checkpoint_every=self.checkpoint_every)
        _one_of(where.child("device"), self.device, RL_DEVICES)


@dataclass(frozen=True)
class EvaluationConfig:
    episodes: int = doc_field(10, "rollouts per policy")
    max_steps: int | None = doc_field(None, "episode length; the task's own when unset")
    seed: int = doc_field(1000, "seed of the evaluation start states (shared by all policies)")

    def check(self, where: Where) -> None:
        _positive(where, episodes=self.episodes)
        if self.max_steps is not None:
            _positive(where, max_steps=self.max_steps)


@dataclass(frozen=True)
class StageSettings:
    """The per-stage sections; a task's resolved settings are one of these."""

    dataset: DatasetConfig = doc_field(DatasetConfig(), "dataset section")
    queries: QueryConfig = doc_field(QueryConfig(), "query pool section")
    reward: RewardConfig = doc_field(RewardConfig(), "reward learning section")
    rl: RLConfig = doc_field(RLConfig(), "offline RL section")
    evaluation: EvaluationConfig = doc_field(EvaluationConfig(), "evaluation section")


SECTION_NAMES = ("dataset", "queries", "reward", "rl", "evaluation")


@dataclass(frozen=True)
class Experiment:
    """One cell of the grid: a reward source turned into a policy by one algorithm, one seed.

    `method` is a query method (reward learned from preferences) or a baseline reward
    variant (`gt`, `zero`, `avg`). `round` is the active-learning round whose reward model
    trains the policy; None means the last round (and is None for baselines).
    """

    task: str
    method: str
    algorithm: str
    seed: int
    settings: StageSettings
    round: int | None = None

    @property
    def name(self) -> str:
        suffix = "" if self.round is None else f"/round{self.round}"
        return f"{self.task}/{self.method}/{self.algorithm}/seed{self.seed}{suffix}"


@dataclass(frozen=True)
class OracleConfig:
    """The synthetic labeler's noise (B-Pref's simulated teachers); the defaults never err.
    Every field is part of the reward stage's key. Returns are sums over one snippet."""

    beta: float | None = doc_field(None, "rationality: draw labels with P(right) = sigmoid(beta (R_r - R_l)); unset = always the better one")
    mistake: float = doc_field(0.0, "probability that a label is flipped (epsilon)")
    skip: float | None = doc_field(None, "skip a pair whose better snippet's return is below this")
    equal: float = doc_field(0.0, "answer 'equal' (0.5) when the returns differ by less than this")
    gamma: float = doc_field(1.0, "myopia: weight gamma^(L-1-t) on step t of a snippet before comparing")
    seed: int = doc_field(0, "seed of the noise (one generator per pair, derived from it)")

    def check(self, where: Where) -> None:
        if not 0.0 <= self.mistake <= 1.0:
            raise ConfigError(f"{where.child('mistake').describe()}: got {self.mistake}; expected 0 <= epsilon <= 1")
        if self.beta is not None and self.beta <= 0:
            raise ConfigError(f"{where.child('beta').describe()}: got {self.beta}; expected a positive number "
                              f"(leave it unset for a rational teacher)")
        if self.equal < 0:
            raise ConfigError(f"{where.child('equal').describe()}: got {self.equal}; expected >= 0")
        if not 0.0 < self.gamma <= 1.0:
            raise ConfigError(f"{where.child('gamma').describe()}: got {self.gamma}; expected 0 < gamma <= 1")

    def key_params(self) -> dict[str, Any]:
        """What the reward key holds: nothing for the perfect oracle (its keys stay as before)."""
        from opal_pipeline.config.validate import as_dict

        params = as_dict(self)
        return {} if params == as_dict(OracleConfig(seed=self.seed)) else {"oracle": params}


@dataclass(frozen=True)
class LabelsConfig:
    """Preference labels from a file instead of an oracle or a person (opal-pipe labels export
    writes such files). Columns: left_start, right_start, length, label in [0, 1], and
    optionally annotator."""

    path: str | None = doc_field(None, "a CSV or Parquet labels file; the reward stage learns from its pairs")
    annotator: str | None = doc_field(None, "use only this annotator's rows (unset: all; several on a pair -> majority)")
