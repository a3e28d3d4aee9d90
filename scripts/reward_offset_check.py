"""Does a learned reward's free offset decide the score? Each cell's training reward, its sign, its return.

    python scripts/reward_offset_check.py WORKFLOW --store STORE [--set KEY=VALUE ...] \
        [--against KEY=VALUE ...]

Bradley-Terry fixes a learned reward only up to a constant: adding c to every step leaves
every preference probability unchanged. With terminals (hopper falls) the constant is not
harmless: a positive c pays c / (1 - gamma) for staying alive, a negative one pays for falling.
This reads every policy cell of the workflow from the store and prints, per cell, what its AWR
run was trained on (the rewards of its buffer, as given: mean / std and the share of positive
steps, and how closely it follows the true reward step by step) and the return it scored.
With `--against`, the same cells under extra overrides (for example `rl.normalize_reward=true`:
the same rewards shifted to zero mean) are set beside it, paired by method and seed. Nothing is trained; cells not in the store are skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from opal_pipeline.config.workflow import load_sweep  # noqa: E402
from opal_pipeline.data.schema import read_parquet  # noqa: E402
from opal_pipeline.orchestration.dag import build_dag  # noqa: E402
from opal_pipeline.stages.dataset import DATASET_FILE  # noqa: E402
from opal_pipeline.stages.policy import reward_variant, training_data  # noqa: E402
from opal_pipeline.stages.relabel import REWARDS_FILE, is_constant, read_rewards  # noqa: E402
from opal_pipeline.store.artifact_store import ArtifactStore  # noqa: E402


def eval_return(store: ArtifactStore, key: str) -> float | None:
    artifact = store.open("evaluate", key, verify=False)
    if artifact is None:
        return None
    return float(json.loads((artifact.path / "metrics.json").read_text())["metrics"]["eval/return"])


def cells(workflow: str, overrides: list[str], store: ArtifactStore) -> dict[tuple[str, int], dict]:
    """{(method, seed): {"mean_over_std", "positive", "return", "learned"}} for every evaluated cell."""
    dag = build_dag(load_sweep(workflow, overrides))
    datasets: dict[str, object] = {}
    out: dict[tuple[str, int], dict] = {}
    for cell in dag.cells:
        score = eval_return(store, cell.nodes["evaluate"])
        if score is None:
            continue
        policy = dag.nodes[cell.nodes["policy"]].params
        dataset_key = cell.nodes["dataset"]
        if dataset_key not in datasets:
            datasets[dataset_key] = read_parquet(store.open("dataset", dataset_key, verify=False).file(DATASET_FILE))
        data = datasets[dataset_key]
        learned = None
        if "relabel" in cell.nodes:
            learned = read_rewards(store.open("relabel", cell.nodes["relabel"], verify=False).file(REWARDS_FILE))
        if policy.reward_source == "zero":
            rewards = reward_variant("zero", data, None)
        else:
            _, rewards = training_data(replace(policy, normalize_reward=False), data, learned)
        mean, std = float(rewards.mean()), float(rewards.std())
        constant = is_constant(mean, std)
        _, gt_rewards = training_data(replace(policy, reward_source="gt", normalize_reward=False), data, None)
        out[(cell.experiment.method, cell.experiment.seed)] = {
            "mean_over_std": float("nan") if constant else mean / std,
            "gt_correlation": float("nan") if constant else float(np.corrcoef(rewards, gt_rewards)[0, 1]),
            "positive": float(np.mean(rewards > 0)), "return": score, "learned": learned is not None}
    return out


def number_text(value: float, undefined: str) -> str:
    """`value` to two places, or `undefined` where a constant reward leaves it NaN."""
    return undefined if not np.isfinite(value) else f"{value:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workflow")
    parser.add_argument("--store", required=True)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--against", action="append", default=[],
                        help="extra overrides of the cells set beside (e.g. rl.normalize_reward=true)")
    args = parser.parse_args()
    store = ArtifactStore(args.store)
    base = cells(args.workflow, args.overrides, store)
    other = cells(args.workflow, args.overrides + args.against, store) if args.against else {}
    extra = [f"return with {', '.join(args.against)}"] if other else []
    print("| " + " | ".join(["method", "seed", "buffer reward mean / std", "share of steps > 0",
                                 "per-step correlation with GT", "return", *extra]) + " |")
    print("|---" * (6 + len(extra)) + "|")
    for (method, seed), row in sorted(base.items()):
        fields = [method, str(seed), number_text(row["mean_over_std"], "constant"), f"{row['positive']:.2f}",
                  number_text(row["gt_correlation"], "-"), f"{row['return']:.1f}"]
        if other:
            paired = other.get((method, seed))
            fields.append("not run" if paired is None else f"{paired['return']:.1f}")
        print("| " + " | ".join(fields) + " |")
    print()
    print("| " + " | ".join(["method", "seeds", "buffer reward mean / std", "return", *extra]) + " |")
    print("|---" * (4 + len(extra)) + "|")
    for method in sorted({m for m, _ in base}):
        rows = [(seed, r) for (m, seed), r in sorted(base.items()) if m == method]
        offsets = [r["mean_over_std"] for _, r in rows if np.isfinite(r["mean_over_std"])]
        fields = [method, str(len(rows)), number_text(float(np.mean(offsets)) if offsets else float("nan"), "constant"),
                  f"{np.mean([r['return'] for _, r in rows]):.1f}"]
        if other:
            pairs = [(r["return"], other[(method, seed)]["return"]) for seed, r in rows if (method, seed) in other]
            fields.append(f"{np.mean([b for _, b in pairs]):.1f} against {np.mean([a for a, _ in pairs]):.1f} "
                          f"({len(pairs)} paired seeds)" if pairs else "not run")
        print("| " + " | ".join(fields) + " |")
    learned = [r for r in base.values() if r["learned"]]
    varying = [r for r in learned if np.isfinite(r["mean_over_std"])]  # a constant reward has no offset
    if len(varying) > 2:
        offsets, returns = np.array([[r["mean_over_std"], r["return"]] for r in varying]).T
        constant = len(learned) - len(varying)
        left_out = f" ({constant} constant: left out)" if constant else ""
        print(f"\nOver the {len(varying)} learned-reward cells whose reward varies{left_out}: correlation of "
              f"the offset (mean / std) with the return {np.corrcoef(offsets, returns)[0, 1]:+.2f}; "
              f"{int(np.sum(offsets < 0))} of them trained on a reward whose buffer mean is negative.")


if __name__ == "__main__":
    main()
