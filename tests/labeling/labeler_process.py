"""A labeler in its own process, for the kill test: label N pairs, print the answers as JSON.

    python labeler_process.py STORE DATASET N
"""

from __future__ import annotations

import json
import sys

from opal_pipeline.labeling.service import HumanLabelerService
from opal_pipeline.preference.labelers import Query


def main() -> None:
    store, dataset, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    service = HumanLabelerService(store, port=0, undo_seconds=0.0, announce=lambda message: None)
    queries = [Query(i, 40 * i, 40 * i + 20, 10, 0) for i in range(n)]
    answers = service.label(dataset, queries, {"stage": "kill-test", "total": n, "task": "maze2d-umaze"})
    print(json.dumps({"answers": answers, "progress": service.progress()}), flush=True)
    service.close()


if __name__ == "__main__":
    main()
