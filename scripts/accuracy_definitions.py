"""Table 3's accuracy, measured two ways on the same reward models: ours and the authors' code's.

    python scripts/accuracy_definitions.py WORKFLOW --store STORE [--set KEY=VALUE ...] [--rounds 5 10]

opal-pipe's held-out accuracy (`stages/reward.heldout_accuracy`) scores the ensemble mean (the
dropout net without dropout) on 500 oracle pairs from snippets outside the query pool. The
authors' `calc_accuracy` (TREX_ensemble.py:154,257; docs/protocol.md) scores ensemble member 0
on the query pool's own pairs. This reads every finished reward model of the workflow from the
store (the checkpoint after each of `--rounds`) and prints both, per method, mean over seeds, as
a Markdown table. Ground-truth ties are dropped on both sides. Nothing is trained.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from opal_pipeline.config.workflow import load_sweep  # noqa: E402
from opal_pipeline.data.schema import read_parquet  # noqa: E402
from opal_pipeline.data.snippets import QueryPool, snippet_rows  # noqa: E402
from opal_pipeline.orchestration.dag import build_dag  # noqa: E402
from opal_pipeline.preference.labelers import snippet_sums  # noqa: E402
from opal_pipeline.preference.reward_models import EnsembleRewardNet  # noqa: E402
from opal_pipeline.stages.dataset import DATASET_FILE  # noqa: E402
from opal_pipeline.stages.reward import heldout_accuracy, load_reward_model, reward_states  # noqa: E402
from opal_pipeline.store.artifact_store import ArtifactStore  # noqa: E402


def member0_pool_accuracy(model, states: torch.Tensor, pool: QueryPool, gt: np.ndarray) -> float:
    """The authors' definition: ensemble member 0 (the dropout net in eval mode) on the query
    pool's pairs, ground-truth ties dropped. Each pool snippet's return is computed once."""
    rows = snippet_rows(pool.snippet_starts, pool.length).reshape(-1)
    with torch.no_grad():
        if isinstance(model, EnsembleRewardNet):
            rewards = model.predict_rewards(states[rows])[:, 0]
        else:
            rewards = model.mean_reward(states[rows])
    predicted = rewards.reshape(-1, pool.length).sum(1).double().numpy()  # (S,)
    true = snippet_sums(gt, pool.snippet_starts, pool.length)
    keep = true[pool.left] != true[pool.right]
    agree = (predicted[pool.right] > predicted[pool.left]) == (true[pool.right] > true[pool.left])
    return float(np.mean(agree[keep]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workflow")
    parser.add_argument("--store", required=True)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--rounds", type=int, nargs="+", default=[5, 10])
    args = parser.parse_args()
    torch.set_num_threads(1)
    dag = build_dag(load_sweep(args.workflow, args.overrides))
    store = ArtifactStore(args.store)
    results: dict[tuple[str, int], list[tuple[float, float]]] = {}
    cache: dict[str, tuple[torch.Tensor, np.ndarray]] = {}
    for node in dag.nodes.values():
        if node.stage != "reward":
            continue
        reward = store.open("reward", node.key, verify=False)
        pool_art = store.open("query_pool", node.inputs["pool"], verify=False)
        data_art = store.open("dataset", node.inputs["dataset"], verify=False)
        if reward is None or pool_art is None or data_art is None:
            continue
        if data_art.key not in cache:
            data = read_parquet(data_art.file(DATASET_FILE))
            cache[data_art.key] = (reward_states(data), data.gt_rewards)
        states, gt = cache[data_art.key]
        pool = QueryPool.read(pool_art.path)
        for round_index in args.rounds:
            try:
                model = load_reward_model(reward.path, round_index)
            except FileNotFoundError:
                continue
            ours = heldout_accuracy(model, states, pool.heldout_left_starts, pool.heldout_right_starts,
                                    pool.length, gt)
            theirs = member0_pool_accuracy(model, states, pool, gt)
            results.setdefault((node.params.method, round_index), []).append((ours, theirs))
    print("| method | rounds | seeds | ours: ensemble mean, 500 held-out pairs | authors' code: member 0, "
          "the query pool's pairs |")
    print("|---|---|---|---|---|")
    for (method, round_index), values in sorted(results.items()):
        ours, theirs = np.array(values).T
        print(f"| {method} | {round_index} | {len(values)} | {ours.mean():.3f} (sd {ours.std():.3f}) | "
              f"{theirs.mean():.3f} (sd {theirs.std():.3f}) |")


if __name__ == "__main__":
    main()
