"""labeler: human under the Ray executor: one labeler actor (max_concurrency) serves two
reward stages waiting at once; the pairs they share are asked once."""

from __future__ import annotations

import time

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.labeling.service import read_state
from opal_pipeline.orchestration.sweep_runner import run_sweep

pytestmark = pytest.mark.slow


def test_two_reward_stages_wait_on_one_human_labeler_actor(tmp_path, tiny_workflow, helpers):
    store = tmp_path / "store"
    sweep = load_sweep(tiny_workflow, ["labeler=human", "labeling.port=0", "labeling.undo_seconds=0",
                                       "methods=[random, ensemble-disagreement]", "baselines=[gt]",
                                       "reward.initial_pairs=3", "reward.rounds=1"])
    run = helpers.Background(run_sweep, sweep, str(store), executor="ray", printer=lambda line: None)
    state = helpers.wait_for(lambda: read_state(store), timeout=120)
    client = helpers.Client(state["url"])
    callers, stages, answered = 0, set(), 0
    patience = time.time() + 120  # on a loaded machine the second stage may start late: wait for it
    while run.thread.is_alive() and answered < 5:
        body = client.get("/api/next?wait=2")
        callers = max(callers, body["progress"]["waiting_callers"])
        if callers < 2 and time.time() < patience:
            continue  # answer nothing until both stages have been seen waiting at once
        if body["query"] is not None:
            stages.add(body["query"]["stage"])
            client.post("/api/answer", {"id": body["query"]["id"], "choice": "left"})
            answered += 1
    result = run.join(timeout=120)
    assert result.ok
    assert answered == 5  # 3 initial pairs shared by both methods (same seed), then 1 round each
    assert callers == 2  # both reward stages blocked in the actor at the same time
    assert stages == {"maze2d-umaze/random/seed0", "maze2d-umaze/ensemble-disagreement/seed0"}
