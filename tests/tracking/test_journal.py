"""The tracking journal without a server: records queue while the tracker fails, are sent once in
order when it answers, and a killed driver's journal (half-written last line too) is replayed."""

import http.client

from opal_pipeline.tracking.journal import JOURNAL_DIR, JournaledTracker, is_unreachable


class FlakyTracker:
    """Records every call; raises "connection refused" while `down`."""

    def __init__(self):
        self.down = False
        self.calls = []
        self.stamps = []
        self.now_ms = lambda: 0

    def resync(self):
        pass

    def __getattr__(self, op):
        def call(*args):
            if self.down:
                raise ConnectionError("Connection refused")
            self.calls.append((op, args))
            self.stamps.append(self.now_ms())
        return call


def test_records_queue_during_an_outage_and_flush_once_in_order(tmp_path):
    inner, printed = FlakyTracker(), []
    tracker = JournaledTracker(lambda: inner, tmp_path, printer=printed.append, flush_wait_s=5, backoff_s=(0.0, 0.0))
    tracker.start_sweep("s", "name", {}, {})
    inner.down = True
    tracker.start_cell("c", "cell", {})
    tracker.log_cell_metrics("c", {"m": 1.0})
    assert [op for op, _ in inner.calls] == ["start_sweep"]
    inner.down = False
    tracker.finish_sweep("FINISHED")
    assert [op for op, _ in inner.calls] == ["start_sweep", "start_cell", "log_cell_metrics", "finish_sweep"]
    assert sum("unreachable" in line for line in printed) == 1 and sum("server back" in line for line in printed) == 1
    assert not list((tmp_path / JOURNAL_DIR).glob("*.jsonl"))


def test_an_unsent_journal_is_replayed_by_the_next_run_with_its_timestamps(tmp_path):
    first = FlakyTracker()
    first.down = True
    tracker = JournaledTracker(lambda: first, tmp_path, printer=lambda m: None, flush_wait_s=0)
    tracker.start_sweep("s", "name", {}, {})
    tracker.log_stage("c", "reward", "k", "computed", {"m": 2.0}, {"loss": [[1, 0.5]]}, "a")
    stamp = tracker.pending[-1]["ts"]
    tracker.finish_sweep("FINISHED")
    journal = next((tmp_path / JOURNAL_DIR).glob("*.jsonl"))
    with journal.open("a") as handle:
        handle.write('{"seq": 9, "op": "log_cell_metrics", "args": [')  # killed mid-write
    second = FlakyTracker()
    JournaledTracker(lambda: second, tmp_path, printer=lambda m: None, flush_wait_s=0).finish_sweep("FINISHED")
    assert [op for op, _ in second.calls] == ["start_sweep", "log_stage", "finish_sweep", "finish_sweep"]
    assert second.stamps[1] == stamp
    assert not journal.exists()


def test_only_unreachable_errors_are_retried():
    assert is_unreachable(ConnectionError("x"))
    assert is_unreachable(RuntimeError("API request to http://h/api failed: Max retries exceeded"))
    assert not is_unreachable(ValueError("Invalid metric name: 'a b'"))
    # the server killed while it answers (the chaos soak met it): MLflow wraps requests' error
    assert is_unreachable(RuntimeError("API request to http://h/api/2.0/mlflow/runs/log-inputs failed with exception "
                                       "('Connection broken: IncompleteRead(0 bytes read, 2 more expected)')"))
    try:
        try:
            raise http.client.IncompleteRead(b"", 2)
        except http.client.IncompleteRead as cause:
            raise RuntimeError("API request failed") from cause
    except RuntimeError as wrapped:
        assert is_unreachable(wrapped)


def _leave_unsent_journal(tmp_path, uri):
    """A driver of `uri` whose server never answered: its journal stays behind."""
    dead = FlakyTracker()
    dead.down = True
    tracker = JournaledTracker(lambda: dead, tmp_path, tracking_uri=uri, printer=lambda m: None, flush_wait_s=0)
    tracker.start_sweep("s", "name", {}, {})
    tracker.finish_sweep("FINISHED")


def test_a_journal_is_replayed_only_by_a_run_that_logs_to_its_server(tmp_path):
    _leave_unsent_journal(tmp_path, "http://a:5000")
    other = FlakyTracker()
    JournaledTracker(lambda: other, tmp_path, tracking_uri="http://b:5000", printer=lambda m: None,
                     flush_wait_s=0).finish_sweep("FINISHED")
    assert [op for op, _ in other.calls] == ["finish_sweep"]  # b's own record only
    assert len(list((tmp_path / JOURNAL_DIR).glob("*.jsonl"))) == 1
    same = FlakyTracker()
    JournaledTracker(lambda: same, tmp_path, tracking_uri="http://a:5000/", printer=lambda m: None,
                     flush_wait_s=0).finish_sweep("FINISHED")
    assert [op for op, _ in same.calls] == ["start_sweep", "finish_sweep", "finish_sweep"]
    assert not list((tmp_path / JOURNAL_DIR).glob("*.jsonl"))


def test_a_sqlite_destination_is_named_by_its_absolute_path(tmp_path, monkeypatch):
    from opal_pipeline.tracking.journal import destination_tag

    monkeypatch.chdir(tmp_path)
    assert destination_tag("sqlite:///runs/x.db") == destination_tag(f"sqlite:///{tmp_path}/runs/x.db")
    assert destination_tag("sqlite:///runs/x.db") != destination_tag("sqlite:///runs/y.db")


def test_a_journal_named_before_destinations_is_replayed_by_any_run(tmp_path):
    _leave_unsent_journal(tmp_path, "http://a:5000")
    journal = next((tmp_path / JOURNAL_DIR).glob("*.jsonl"))
    journal.rename(journal.with_name(journal.name.split("-", 1)[1]))  # the old name: time-pid-id
    any_run = FlakyTracker()
    JournaledTracker(lambda: any_run, tmp_path, tracking_uri="http://b:5000", printer=lambda m: None,
                     flush_wait_s=0).finish_sweep("FINISHED")
    assert [op for op, _ in any_run.calls] == ["start_sweep", "finish_sweep", "finish_sweep"]


def _adopt_in_child(folder, own, start, out):
    from opal_pipeline.tracking.journal import adopt_orphans

    start.wait()
    try:
        out.put(len(adopt_orphans(folder, own, "uabc")))
    except Exception as err:  # noqa: BLE001 - the parent reports it
        out.put(repr(err))


def test_two_drivers_starting_at_once_adopt_each_orphan_once(tmp_path):
    """Two sweeps started together on one store (the case that crashed with FileNotFoundError
    when both saw the same orphan): every orphan's records go to exactly one of them."""
    import json
    import multiprocessing

    folder = tmp_path / JOURNAL_DIR
    folder.mkdir()
    for i in range(400):
        (folder / f"uabc-20260101T0000{i:03d}-1-x.jsonl").write_text(json.dumps(
            {"seq": 1, "op": "log_stage", "args": [i], "ts": i}) + "\n")
    context = multiprocessing.get_context("fork")
    start, out = context.Event(), context.Queue()
    children = [context.Process(target=_adopt_in_child, args=(folder, folder / f"own{k}.jsonl", start, out))
                for k in range(2)]
    for child in children:
        child.start()
    start.set()
    got = [out.get(timeout=60) for _ in children]
    for child in children:
        child.join(timeout=60)
    assert all(isinstance(n, int) for n in got), got
    assert sum(got) == 400 and not list(folder.glob("*.jsonl"))
