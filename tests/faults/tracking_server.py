"""A real local MLflow tracking server for the fault tests: started, SIGKILLed, restarted."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections import Counter
from pathlib import Path


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class TrackingServer:
    """`mlflow server` on 127.0.0.1 over a SQLite file; `kill()` SIGKILLs its whole process group."""

    def __init__(self, folder: Path, port: int | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.proc: subprocess.Popen | None = None
        self.kills = 0

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 120.0) -> "TrackingServer":
        from opal_pipeline.tracking.mlflow_tracker import seed_sqlite_database

        seed_sqlite_database(f"sqlite:///{self.folder / 'mlflow.db'}")  # as `opal-pipe ui` does
        command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri",
                   f"sqlite:///{self.folder / 'mlflow.db'}", "--host", "127.0.0.1", "--port", str(self.port),
                   "--workers", "1", "--default-artifact-root", (self.folder / "artifacts").as_uri()]
        env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
        log = open(self.folder / "server.log", "ab")
        self.proc = subprocess.Popen(command, env=env, stdout=log, stderr=log, start_new_session=True)
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            try:
                urllib.request.urlopen(self.uri + "/health", timeout=2).read()
                return self
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"mlflow server exited: {(self.folder / 'server.log').read_text()[-2000:]}")
                time.sleep(0.3)
        raise TimeoutError(f"mlflow server not up on {self.uri} after {timeout_s} s")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            self.kills += 1
        self.proc = None


def metric_points(tracking_uri: str, experiment: str) -> Counter:
    """Every metric point of the cell runs as (run name, key, step, value) with its multiplicity: a
    doubled point counts 2, a lost one is absent. The parent run is left out: its summary
    (`sweep/computed`, `sweep/cached`) rightly differs between a fresh and a resumed run."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    found = client.get_experiment_by_name(experiment)
    points: Counter = Counter()
    for run in client.search_runs([found.experiment_id], "tags.`mlflow.parentRunId` != ''", max_results=1000):
        for key in run.data.metrics:
            for m in client.get_metric_history(run.info.run_id, key):
                points[(run.info.run_name, key, m.step, repr(m.value))] += 1
    return points
