"""Which initial draw each redrawn ReLU dropout reward model kept (`reward.dropout_dead_head: redraw`).

Reads the reward artifacts of a store and prints, per reward model that was learned with
redraw on, the draw kept (0 = the authors' own initialisation), the share of states its first
draw gave 0 and the share the kept draw gives 0 (the reward stage's `reward/init_draw`,
`reward/zero_share_at_first_draw`, `reward/zero_share_at_init`).

    python scripts/dead_head_draws.py --store stores/paper
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def redraw_records(store: Path) -> list[tuple[str, int, float, float, int]]:
    """(label, draw kept, zero share of draw 0, zero share kept, labels) per redrawn reward model, sorted."""
    records = []
    for manifest in sorted((store / "artifacts" / "reward").glob("*/manifest.json")):
        metrics = json.loads((manifest.parent / "metrics.json").read_text()).get("metrics", {})
        if "reward/init_draw" not in metrics:
            continue  # learned with the initial head as drawn (keep)
        label = json.loads(manifest.read_text()).get("label", manifest.parent.name)
        records.append((label, int(metrics["reward/init_draw"]), metrics["reward/zero_share_at_first_draw"],
                        metrics["reward/zero_share_at_init"], int(metrics.get("reward/labels_final", 0))))
    return sorted(records)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("stores"))
    args = parser.parse_args()
    records = redraw_records(args.store)
    if not records:
        raise SystemExit(f"{args.store}: no reward model learned with reward.dropout_dead_head: redraw")
    print("| reward model | labels | draw kept | states at 0, draw 0 | states at 0, kept draw |")
    print("|---|---|---|---|---|")
    for label, draw, first, kept, labels in records:
        print(f"| {label} | {labels} | {draw} | {first:.2f} | {kept:.2f} |")


if __name__ == "__main__":
    main()
