"""Fixtures for the human labeler: a tiny maze dataset file and a JSON client for the API."""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from opal_pipeline.preference.labelers import Query


@pytest.fixture(scope="session")
def maze_dataset(tmp_path_factory) -> Path:
    """400 maze2d-umaze transitions as a plain Parquet file (no manifest: hashed on open)."""
    from opal_pipeline.data.maze2d import generate_maze2d
    from opal_pipeline.data.schema import write_parquet

    path = tmp_path_factory.mktemp("data") / "umaze.parquet"
    write_parquet(generate_maze2d("umaze", 400, seed=0), path)
    return path


def queries(n: int, length: int = 10, round_index: int = 0, offset: int = 0) -> list[Query]:
    """n distinct pairs of snippets (starts 0, 20, 40, ...)."""
    return [Query(i, offset + 40 * i, offset + 40 * i + 20, length, round_index) for i in range(n)]


class Client:
    """The JSON API over real HTTP."""

    def __init__(self, url: str):
        self.url = url.rstrip("/")

    def request(self, path: str, body: dict | None = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=30) as response:
                raw = response.read()
                kind = response.headers.get("Content-Type", "")
                return response.status, json.loads(raw) if "json" in kind else raw
        except urllib.error.HTTPError as err:
            return err.code, json.loads(err.read())

    def get(self, path: str) -> Any:
        status, body = self.request(path)
        assert status == 200, body
        return body

    def post(self, path: str, body: dict) -> Any:
        status, reply = self.request(path, body)
        assert status == 200, reply
        return reply

    def next_query(self, wait: float = 10.0) -> dict | None:
        return self.get(f"/api/next?wait={wait}")["query"]


class Background:
    """Runs fn in a thread and keeps its result or exception."""

    def __init__(self, fn, *args, **kwargs):
        self.result: Any = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(fn, args, kwargs), daemon=True)
        self.thread.start()

    def _run(self, fn, args, kwargs) -> None:
        try:
            self.result = fn(*args, **kwargs)
        except BaseException as err:  # re-raised in join
            self.error = err

    def join(self, timeout: float = 60.0) -> Any:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "still running"
        if self.error is not None:
            raise self.error
        return self.result


def wait_for(predicate, timeout: float = 30.0, every: float = 0.05):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError("timed out waiting")


@pytest.fixture
def helpers():
    """The helpers above, for tests (conftest modules are not importable by name)."""

    class H:
        Client = Client
        Background = Background
        queries = staticmethod(queries)
        wait_for = staticmethod(wait_for)

    return H
