"""Kill the labeler (SIGKILL) after k answers: after a restart the k answers are intact and
only the rest are asked."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from opal_pipeline.labeling.answers import AnswerStore
from opal_pipeline.labeling.service import read_state

SCRIPT = Path(__file__).with_name("labeler_process.py")
N, K = 5, 3


def _start(store: Path, dataset: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(SCRIPT), str(store), str(dataset), str(N)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_killed_labeler_keeps_its_answers_and_asks_only_the_rest(tmp_path, maze_dataset, helpers):
    store = tmp_path / "store"
    first = _start(store, maze_dataset)
    try:
        state = helpers.wait_for(lambda: (s := read_state(store)) and s["pid"] == first.pid and s, timeout=60)
        client = helpers.Client(state["url"])
        given = {}
        for choice in ("left", "right", "equal"):
            q = client.next_query()
            reply = client.post("/api/answer", {"id": q["id"], "choice": choice})
            given[q["id"]] = reply["label"]
        assert len(given) == K
    finally:
        os.kill(first.pid, signal.SIGKILL)
        first.wait(timeout=30)
    assert first.returncode == -signal.SIGKILL

    saved = {a.hash: a.label for a in AnswerStore(store / "labels" / "answers.sqlite").all()}
    assert saved == given  # durable at the moment the page said "saved"

    second = _start(store, maze_dataset)
    try:
        state = helpers.wait_for(lambda: (s := read_state(store)) and s["pid"] == second.pid and s, timeout=60)
        client = helpers.Client(state["url"])
        progress = helpers.wait_for(lambda: (p := client.get("/api/progress"))["open"] and p)
        assert progress["open"] == N - K and progress["replayed"] == K
        asked = []
        for _ in range(N - K):
            q = client.next_query()
            assert q["id"] not in given
            asked.append(q["id"])
            client.post("/api/answer", {"id": q["id"], "choice": "skip"})
        out, err = second.communicate(timeout=60)
    finally:
        if second.poll() is None:
            second.kill()
    assert second.returncode == 0, err
    result = json.loads(out)
    answers = result["answers"]
    assert answers[:K] == list(given.values())
    assert answers[K:] == [None] * (N - K)
    assert len(set(asked)) == N - K
