"""The human labeler: `label(dataset_path, queries)` blocks until a person has answered.

`HumanLabelerService` has the interface of `orchestration.labeler_service.LabelerService`, so
the reward stage's active loop, every query method and both executors use it unchanged.
Several reward stages may ask at once (a Ray actor with max_concurrency, or threads): their
queries join one queue, oldest first, and the page serves them one at a time.

Life of a query:

1. `label()` looks each pair up in the answer store (its content hash); a saved answer is
   returned as is, so a rerun after a crash asks only what is left.
2. The rest become pending pairs; their display order (which snippet is on the left) is
   drawn once per pair from its hash and recorded with the answer. MuJoCo clips start
   rendering now, ahead of the person.
3. The page (or any client of the JSON API) answers; the answer is committed to SQLite (WAL,
   fsync) before the reply says "saved".
4. When every pair of a call is answered and the last answer is `undo_seconds` old, `label()`
   returns the answers in the learner's orientation; until then `u` may undo the last one.

Who answers: answers are saved and replayed per (annotator, instruction), so another person
(or another instruction) is asked again. With `learn_from` (several annotators) a pair any of
them answered gets their majority (`majority_label`); only pairs none of them answered are
asked, of `annotator`. Two browsers answering one pair: the first answer is saved, the second
gets 409 and is told so. An answer for a pair that was never asked gets 409 too.

Before the first query the page already answers: `set_status()` tells it what the sweep is
doing (the stages still to run before a person is needed, and how far they are).
"""

from __future__ import annotations

import ipaddress
import json
import os
import queue
import random
import secrets
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from opal_pipeline.preference.agreement import majority_label
from opal_pipeline.labeling.answers import Answer, AnswerStore, flip, pair_hash
from opal_pipeline.labeling.errors import LabelingError
from opal_pipeline.labeling.server import make_server
from opal_pipeline.labeling.views import DatasetView, maze_scene, open_view, snippet_payload
from opal_pipeline.preference.labelers import Query
from opal_pipeline.store.atomic import write_text_atomic

CHOICES = ("left", "right", "equal", "skip")
STATE_FILE = "server.json"
ANSWERS_FILE = "answers.sqlite"
DEFAULT_PORT = 8765


__all__ = ["HumanLabelerService", "LabelingError", "choice_to_label", "label_to_choice", "read_state"]


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost': addresses only this machine can reach."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def labels_dir(store_root: Path | str) -> Path:
    """Where a store keeps its human answers, rendered clips and the running server's address."""
    return Path(store_root) / "labels"


def read_state(store_root: Path | str) -> dict[str, Any] | None:
    """The running labeler's state file (url, pid...) of a store, or None."""
    path = labels_dir(store_root) / STATE_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def choice_to_label(choice: str, swapped: bool) -> float | None:
    """A displayed choice -> P(right preferred) in the learner's orientation."""
    if choice == "skip":
        return None
    if choice == "equal":
        return 0.5
    shown_right = choice == "right"
    return 1.0 if shown_right != swapped else 0.0


def label_to_choice(label: float | None, swapped: bool) -> str:
    """P(right preferred) in the learner's orientation -> the displayed choice."""
    if label is None:
        return "skip"
    if label == 0.5:
        return "equal"
    return "right" if (label == 1.0) != swapped else "left"


@dataclass
class Pending:
    """A pair waiting for (or holding, until released) a person's answer."""

    hash: str
    view: DatasetView
    query: Query
    stage: str
    k: int
    n: int
    swapped: bool
    seq: int
    answered: bool = False
    label: float | None = None
    answered_at: float = 0.0
    consumed: bool = False
    waiters: int = 0
    shown_at: float = 0.0  # first time a page was given this pair (response time starts here)


@dataclass
class StageProgress:
    asked: int = 0
    total: int = 0
    round: int = 0
    method: str = ""
    task: str = ""


@dataclass
class _Clip:
    status: str = "queued"  # queued | ready | error
    error: str = ""
    done: threading.Event = field(default_factory=threading.Event)


class HumanLabelerService:
    """Serves the labeling page on 127.0.0.1:`port` (0 = any free port) for the store at
    `store_root` and answers `label()` calls with what the person chose there."""

    def __init__(self, store_root: Path | str, port: int = DEFAULT_PORT, instruction: str = "",
                 undo_seconds: float = 2.0, host: str = "127.0.0.1",
                 announce: Callable[[str], None] | None = None, artifacts: str | None = None,
                 annotator: str = "", learn_from: Sequence[str] = (), token: str | None = None):
        """`store_root`: a local folder (a remote store's local cache); `artifacts`: the store's
        location (folder or URI), to fetch a dataset file named by another node's cache path.
        `annotator`: who answers here; `learn_from`: annotators whose majority answers (empty:
        `annotator` alone). `token`: required on every request (`?token=`); a host that is not
        loopback always gets one (random, made here when None)."""
        if token is None and not is_loopback(host):
            token = secrets.token_urlsafe(24)
        self.token = token or ""
        self.annotator = str(annotator)
        self.learn_from = tuple(learn_from)
        self._status: dict[str, Any] = {}
        self.artifacts = artifacts
        self.root = labels_dir(store_root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.store = AnswerStore(self.root / ANSWERS_FILE)
        self.port = int(port)
        self.host = host
        self.instruction = instruction
        self.undo_seconds = float(undo_seconds)
        self.announce = announce or (lambda message: print(message, file=sys.stderr, flush=True))
        self._cond = threading.Condition()
        self._pending: dict[str, Pending] = {}
        self._history: list[Pending] = []  # answered in this session, newest last (undo stack)
        self._stages: dict[str, StageProgress] = {}
        self._views: dict[str, DatasetView] = {}
        self._seq = 0
        self._callers = 0
        self._replayed = 0
        self._answered = 0
        self._server = None
        self._server_thread: threading.Thread | None = None
        self._clips: dict[str, _Clip] = {}
        self._clip_jobs: queue.Queue = queue.Queue()
        self._clip_thread: threading.Thread | None = None
        self._clip_renderer = None
        self._closed = False

    # ------------------------------------------------------------------ the labeler side

    def label(self, dataset_path: str, queries: Sequence[Query],
              context: dict[str, Any] | None = None) -> list[float | None]:
        """Per query P(right preferred) (1, 0, 0.5) or None (skipped), once a person answered.

        context (optional): stage (a name shown on the page), total (queries that stage will
        ask), method, task (overrides the dataset manifest's task)."""
        if not queries:
            return []
        context = context or {}
        view = self._view(str(dataset_path), str(context.get("task", "")))
        stage_name = str(context.get("stage") or Path(dataset_path).parent.name[:12])
        stage_name = f"{view.task}/{stage_name}" if view.task else stage_name
        results: list[float | None] = [None] * len(queries)
        waiting: list[tuple[int, Pending]] = []
        with self._cond:
            stage = self._stages.setdefault(stage_name, StageProgress())
            stage.total = max(stage.total, int(context.get("total", 0)))
            stage.method, stage.task = str(context.get("method", stage.method)), view.task
            for i, q in enumerate(queries):
                stage.asked += 1
                stage.round = q.round
                key = pair_hash(view.sha, q.left_start, q.right_start, q.length)
                found, label = self._saved_label(key, q.left_start, q.right_start)
                if found:
                    results[i] = label
                    self._replayed += 1
                    continue
                item = self._pending.get(key)
                if item is None or item.consumed:
                    self._seq += 1
                    item = Pending(key, view, q, stage_name, stage.asked, max(stage.total, stage.asked),
                                   swapped=random.Random(key + self.annotator).random() < 0.5, seq=self._seq)
                    self._pending[key] = item
                    self._queue_clips(item)
                item.waiters += 1
                waiting.append((i, item))
            if not waiting:
                return results
            self._ensure_server()
            self._callers += 1
            self._cond.notify_all()
            try:
                self._wait_released([item for _, item in waiting])
            finally:
                self._callers -= 1
                for _, item in waiting:
                    item.waiters -= 1
                    if item.waiters == 0 and self._pending.get(item.hash) is item:
                        del self._pending[item.hash]
                self._cond.notify_all()
        for i, item in waiting:
            q = queries[i]
            same = (q.left_start, q.right_start) == (item.query.left_start, item.query.right_start)
            results[i] = item.label if same else flip(item.label)
        return results

    def _wait_released(self, items: list[Pending]) -> None:
        """Block (holding the condition) until every item is answered and the newest answer is
        `undo_seconds` old; answers saved meanwhile by another process are picked up."""
        while True:
            if self._closed:
                raise RuntimeError("the labeler was closed while queries were waiting")
            if all(item.answered for item in items):
                newest = max(item.answered_at for item in items)
                left = self.undo_seconds - (time.time() - newest)
                if left <= 0:
                    for item in items:
                        item.consumed = True
                    return
                self._cond.wait(left)
                continue
            if not self._cond.wait(1.0):
                self._refresh_from_store(items)

    def _saved_label(self, key: str, left_start: int, right_start: int) -> tuple[bool, float | None]:
        """(found, P(right preferred)) of a saved answer: this annotator's, or with `learn_from`
        the majority of those of its annotators who answered the pair."""
        if self.learn_from:
            answers = self.store.by_annotator(key, self.learn_from, self.instruction)
            if not answers:
                return False, None
            return True, majority_label([a.label_for(left_start, right_start) for a in answers.values()])
        saved = self.store.get(key, self.annotator, self.instruction)
        return (False, None) if saved is None else (True, saved.label_for(left_start, right_start))

    def _refresh_from_store(self, items: list[Pending]) -> None:
        for item in items:
            if not item.answered:
                found, label = self._saved_label(item.hash, item.query.left_start, item.query.right_start)
                if found:
                    item.answered, item.answered_at, item.label = True, 0.0, label

    def _view(self, dataset_path: str, task: str) -> DatasetView:
        key = f"{dataset_path}|{task}"
        with self._cond:
            view = self._views.get(key)
        if view is None:
            path = Path(dataset_path)
            if not path.is_file() and self.artifacts:
                from opal_pipeline.store.artifact_store import ArtifactStore

                path = ArtifactStore(self.artifacts).localize(path) or path
            view = open_view(path, task)
            with self._cond:
                view = self._views.setdefault(key, view)
        return view

    # ------------------------------------------------------------------ clips

    def _queue_clips(self, item: Pending) -> None:
        if item.view.kind != "clip":
            return
        q = item.query
        for start in (q.left_start, q.right_start):
            clip_id = item.view.clip_id(start, q.length)
            if clip_id in self._clips:
                continue
            clip = _Clip()
            self._clips[clip_id] = clip
            path = self._clip_path(clip_id)
            if path.is_file():
                clip.status = "ready"
                clip.done.set()
                continue
            self._clip_jobs.put((clip_id, item.view, int(start), int(q.length)))
        if self._clip_thread is None:
            self._clip_thread = threading.Thread(target=self._render_loop, name="opal-clips", daemon=True)
            self._clip_thread.start()

    def _clip_path(self, clip_id: str) -> Path:
        return self.root / "clips" / f"{clip_id}.jpg"

    def _render_loop(self) -> None:
        from opal_pipeline.labeling.clips import ClipJob, ClipRenderer

        self._clip_renderer = ClipRenderer()
        while True:
            job = self._clip_jobs.get()
            if job is None:
                break
            clip_id, view, start, length = job
            clip = self._clips[clip_id]
            try:
                self._clip_renderer.render(ClipJob(view.env_id, view.path, start, length,
                                                   str(self._clip_path(clip_id))))
                clip.status = "ready"
            except Exception as err:  # shown on the page; the pair can still be answered
                clip.status, clip.error = "error", str(err)
            clip.done.set()
        self._clip_renderer.close()

    def clip_file(self, clip_id: str, wait_s: float = 60.0) -> Path:
        """The rendered sprite sheet of `clip_id`, waiting for its rendering to finish."""
        path = self._clip_path(clip_id)
        with self._cond:
            clip = self._clips.get(clip_id)
        if clip is None:
            if path.is_file():
                return path
            raise LabelingError(404, f"no clip '{clip_id}'")
        if not clip.done.wait(wait_s):
            raise LabelingError(503, f"clip '{clip_id}' is still rendering")
        if clip.status != "ready":
            raise LabelingError(500, f"clip '{clip_id}' could not be rendered: {clip.error}")
        return path

    # ------------------------------------------------------------------ the page's side (JSON API)

    def _first_open(self) -> Pending | None:
        open_items = [p for p in self._pending.values() if not p.answered and not p.consumed]
        return min(open_items, key=lambda p: p.seq) if open_items else None

    def next_query(self, wait_s: float = 0.0) -> dict[str, Any]:
        """The oldest unanswered pair (display orientation + learner orientation), or none."""
        deadline = time.time() + max(0.0, min(wait_s, 30.0))
        with self._cond:
            item = self._first_open()
            while item is None and time.time() < deadline and not self._closed:
                self._cond.wait(deadline - time.time())
                item = self._first_open()
            if self._closed:
                raise LabelingError(503, "the labeler has stopped (the sweep finished or was stopped)")
            state = "query" if item is not None else ("holding" if self._callers else "idle")
            if item is not None and not item.shown_at:
                item.shown_at = time.time()
            progress = self._progress_locked()
            undo = self._undoable_locked() is not None
            status = dict(self._status)
        body: dict[str, Any] = {"state": state, "progress": progress, "undo_available": undo,
                                "instruction": self._instruction(item.view.task if item else ""),
                                "annotator": self.annotator, "sweep": status}
        body["query"] = None if item is None else self._describe(item)
        return body

    def _describe(self, item: Pending) -> dict[str, Any]:
        q, view = item.query, item.view
        first, second = (q.right_start, q.left_start) if item.swapped else (q.left_start, q.right_start)
        described = {
            "id": item.hash, "stage": item.stage, "task": view.task, "kind": view.kind,
            "round": q.round, "k": item.k, "n": item.n, "pair_id": q.pair_id,
            "left_start": q.left_start, "right_start": q.right_start, "length": q.length,
            "swapped": item.swapped, "shown_left_start": first, "shown_right_start": second,
            "left": snippet_payload(view, first, q.length), "right": snippet_payload(view, second, q.length),
        }
        if view.kind == "maze":
            described["scene"] = maze_scene(view.maze, view.task)
        return described

    def _instruction(self, task: str) -> str:
        if self.instruction:
            return self.instruction
        from opal_pipeline.data.tasks import TASKS

        if task in TASKS:
            return f"Which snippet is better at this: {TASKS[task].description}?"
        return "Which snippet do you prefer?"

    def answer(self, query_id: str, choice: str | None = None, label: Any = "missing") -> dict[str, Any]:
        """Save an answer: `choice` as displayed (left, right, equal, skip) or `label` in the
        learner's orientation (P(right preferred): 1, 0, 0.5, or null for a skip)."""
        with self._cond:
            self._check_open()
            item = self._pending.get(query_id)
            if item is None or item.consumed:
                if self.store.get(query_id, self.annotator, self.instruction) is not None:
                    raise LabelingError(409, f"pair {query_id[:12]} was already answered (first answer wins); "
                                             f"yours was not saved")
                raise LabelingError(409, f"pair '{query_id[:16]}' was not asked (no open query has this id); "
                                         f"nothing was saved")
            if item.answered:
                raise LabelingError(409, f"pair {query_id[:12]} was already answered (first answer wins; "
                                         f"another page may have answered it); yours was not saved")
            if choice is not None:
                if choice not in CHOICES:
                    raise LabelingError(400, f"choice '{choice}': expected one of {', '.join(CHOICES)}")
                value = choice_to_label(choice, item.swapped)
            elif label != "missing":
                if label is not None and label not in (0, 0.5, 1):
                    raise LabelingError(400, f"label {label!r}: expected 1 (right preferred), 0, 0.5 or null")
                value = None if label is None else float(label)
                choice = label_to_choice(value, item.swapped)
            else:
                raise LabelingError(400, "send 'choice' (left, right, equal, skip) or 'label' (1, 0, 0.5, null)")
            q = item.query
            now = time.time()
            saved = self.store.put(Answer(
                hash=item.hash, dataset_sha=item.view.sha, dataset_path=item.view.path, task=item.view.task,
                left_start=q.left_start, right_start=q.right_start, length=q.length, label=value,
                choice=choice, swapped=item.swapped, round=q.round, pair_id=q.pair_id, stage=item.stage,
                answered_at=now, annotator=self.annotator, instruction=self.instruction,
                response_s=(now - item.shown_at) if item.shown_at else None), first_wins=True)
            if saved is None:  # another process saved this pair first
                raise LabelingError(409, f"pair {query_id[:12]} was already answered elsewhere; yours was not saved")
            item.answered, item.label, item.answered_at = True, value, time.time()
            self._history.append(item)
            self._answered += 1
            self._cond.notify_all()
            return {"saved": True, "id": item.hash, "choice": choice, "label": value,
                    "left_start": q.left_start, "right_start": q.right_start, "seq": saved.seq,
                    "progress": self._progress_locked()}

    def _undoable_locked(self) -> Pending | None:
        while self._history and not self._history[-1].answered:
            self._history.pop()  # undone already
        if not self._history:
            return None
        last = self._history[-1]
        return None if last.consumed else last

    def undo(self) -> dict[str, Any]:
        """Take back the newest answer of this session if the learner has not used it yet."""
        with self._cond:
            self._check_open()
            while self._history and not self._history[-1].answered:
                self._history.pop()
            if not self._history:
                raise LabelingError(409, "nothing to undo")
            last = self._history[-1]
            if last.consumed:
                raise LabelingError(409, f"the last answer was already used to train the reward model "
                                         f"(round {last.query.round}); it cannot be undone")
            self.store.delete(last.hash, self.annotator, self.instruction)
            self._history.pop()
            last.answered, last.label, last.answered_at = False, None, 0.0
            self._answered -= 1
            self._cond.notify_all()
            return {"undone": True, "id": last.hash, "progress": self._progress_locked()}

    def progress(self) -> dict[str, Any]:
        with self._cond:
            self._check_open()
            return self._progress_locked()

    def _check_open(self) -> None:
        if self._closed:
            raise LabelingError(503, "the labeler has stopped (the sweep finished or was stopped)")

    def _progress_locked(self) -> dict[str, Any]:
        open_items = [p for p in self._pending.values() if not p.answered and not p.consumed]
        return {
            "open": len(open_items),
            "answered_this_session": self._answered,
            "replayed": self._replayed,
            "saved_total": self.store.count(self.annotator),
            "annotator": self.annotator,
            "waiting_callers": self._callers,
            "stages": [{"stage": name, "task": s.task, "method": s.method, "asked": s.asked,
                        "total": s.total, "round": s.round} for name, s in sorted(self._stages.items())],
        }

    def answers(self) -> list[dict[str, Any]]:
        """Every saved answer, in the learner's orientation (label = P(right preferred))."""
        with self._cond:
            self._check_open()
            return [a.to_json() for a in self.store.all(self.annotator, self.instruction)]

    # ------------------------------------------------------------------ server

    @property
    def url(self) -> str:
        """The page's address ('' until the server started and its state file is written), with
        `?token=` when one is needed; a wildcard host (0.0.0.0, ::) is shown as this machine's name."""
        return "" if self._server is None else self._url_of(self._server)

    def _url_of(self, server: Any) -> str:
        host = socket.gethostname() if self.host in ("0.0.0.0", "::", "") else self.host
        host = f"[{host}]" if ":" in host else host
        query = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{server.server_address[1]}/{query}"

    def check_token(self, given: str | None) -> bool:
        """Whether a request may proceed: always without a token, else only with the same one."""
        return not self.token or (given is not None and secrets.compare_digest(given, self.token))

    def set_status(self, status: dict[str, Any]) -> None:
        """What the sweep is doing, shown while no query waits: {"message": str, "done": int,
        "total": int, "waiting_for": [stage labels still to run before the first query]}."""
        with self._cond:
            self._status = dict(status)
            self._cond.notify_all()

    def start(self) -> str:
        """Start serving now (it also starts by itself when a query must wait); returns the url."""
        with self._cond:
            self._ensure_server()
        return self.url

    def _ensure_server(self) -> None:
        if self._server is not None:
            return
        try:
            server = make_server(self, self.host, self.port)
        except OSError as err:
            raise RuntimeError(f"the labeling page cannot listen on {self.host}:{self.port} ({err}); "
                               f"set another port (workflow key labeling.port, 0 = any free port)") from None
        self._server_thread = threading.Thread(target=server.serve_forever, name="opal-label-http", daemon=True)
        self._server_thread.start()
        state = {"url": self._url_of(server), "host": self.host, "port": server.server_address[1],
                 "pid": os.getpid(), "started_at": time.time(), "answers": str(self.store.path)}
        write_text_atomic(self.root / STATE_FILE, json.dumps(state, indent=1), mode=0o600)  # holds the token
        self._server = server  # `url` is set once `opal-pipe label` can find the state file
        who = f" for annotator '{self.annotator}'" if self.annotator else ""
        self.announce(f"labeler{who}: open {self.url} (answers saved in {self.store.path})")

    def close(self) -> None:
        """Stop the server and the clip renderer; waiting `label()` calls raise."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
            server, self._server = self._server, None
        if server is not None:
            server.shutdown()
            server.server_close()
            state = read_state(self.root.parent)
            if state and state.get("pid") == os.getpid():
                try:
                    (self.root / STATE_FILE).unlink()
                except OSError:
                    pass
        if self._clip_thread is not None:
            self._clip_jobs.put(None)
            self._clip_thread.join(timeout=10)
            self._clip_thread = None
        with self._cond:  # requests still in flight finish first; later ones get 503
            self.store.close()
