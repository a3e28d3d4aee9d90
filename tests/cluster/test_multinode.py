"""The cluster recipe, for real, on this machine: a Ray head and two worker nodes (separate
processes, all bound to 127.0.0.1), an MLflow tracking server serving artifacts, a store on a
`file://` URI (through pyarrow, with a cache per node), and `opal-pipe sweep --address`.
One worker node is SIGKILLed (its whole process group) mid-sweep; the sweep must finish with
the same file hashes as a serial run, and the server must hold the runs.

Teardown kills exactly the process groups this test started (never `ray stop`, which would
stop every Ray process of this user on the machine).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
NODE = Path(__file__).with_name("ray_node.py")
LOOPBACK = ("127.0.0.1", "::1", "::ffff:127.0.0.1")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout: float, what: str, procs=()):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: process {p.args[:4]} exited with {p.returncode}")
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _file_hashes(root: Path) -> dict[str, dict[str, str]]:
    out = {}
    for manifest in (root / "artifacts").glob("*/*/manifest.json"):
        files = json.loads(manifest.read_text())["files"]
        out[manifest.parent.name] = {name: meta["sha256"] for name, meta in files.items()}
    return out


class Processes:
    """Processes started in their own session; killed by process group, always."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []

    def start(self, args, log: Path, env=None) -> subprocess.Popen:
        proc = subprocess.Popen(args, stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, cwd=ROOT)
        self.procs.append(proc)
        return proc

    @staticmethod
    def kill(proc: subprocess.Popen) -> None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)

    def close(self) -> None:
        for proc in reversed(self.procs):
            self.kill(proc)


@pytest.fixture
def procs():
    started = Processes()
    yield started
    started.close()


def test_sweep_on_three_node_cluster_survives_a_lost_node(tmp_path, procs):
    # Ray's unix socket paths must stay under 108 bytes: short temp dirs under /tmp
    short = Path(tempfile.mkdtemp(prefix="opalc", dir="/tmp"))
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONUNBUFFERED": "1",
           # Ray's default 5 s for a node to reach its GCS: on a loaded 2-core machine (session 8,
           # a benchmark beside the suite) the head's own GCS was not up in time and Ray aborted; 60 s
           # was short too as the first test of a fresh machine's first suite on one core beside a
           # CQL run (session 28, AMD EPYC family 26 model 2): the same test passed warm in 131 s
           "RAY_gcs_rpc_server_connect_timeout_s": "240"}
    env.pop("RAY_ADDRESS", None)
    store_uri = (tmp_path / "store").as_uri()
    try:
        # -- MLflow tracking server on 127.0.0.1, one worker, artifacts through the server
        mlflow_port = _free_port()
        procs.start([sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(mlflow_port),
                     "--workers", "1", "--backend-store-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
                     "--serve-artifacts", "--artifacts-destination", (tmp_path / "mlartifacts").as_uri()],
                    tmp_path / "mlflow.log", {**env, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"})

        # -- Ray: a head and two worker nodes, each a process group of its own
        gcs_port = _free_port()
        ready = {name: short / f"{name}.json" for name in ("head", "w1", "w2")}
        head = procs.start([sys.executable, str(NODE), "--head", "--port", str(gcs_port), "--num-cpus", "1",
                            "--temp-dir", str(short / "head"), "--ready", str(ready["head"])],
                           tmp_path / "head.log", {**env, "OPAL_CACHE_DIR": str(short / "cache-head")})
        # 300 s, not 120: as the suite's first test on one shared core beside a benchmark (session 19,
        # AMD EPYC Zen 3) a cold head (first import of ray from disk) took longer than 120 s to come up
        _wait(ready["head"].exists, 300, "the Ray head", [head])
        workers = {}
        for name in ("w1", "w2"):
            workers[name] = procs.start(
                [sys.executable, str(NODE), "--address", f"127.0.0.1:{gcs_port}", "--num-cpus", "1",
                 "--temp-dir", str(short / name), "--ready", str(ready[name])],
                tmp_path / f"{name}.log", {**env, "OPAL_CACHE_DIR": str(short / f"cache-{name}")})
        for name, proc in workers.items():
            _wait(ready[name].exists, 120, f"Ray worker node {name}", [proc])

        def mlflow_up():
            try:
                return urllib.request.urlopen(f"http://127.0.0.1:{mlflow_port}/health", timeout=2).status == 200
            except OSError:
                return False

        _wait(mlflow_up, 180, "the MLflow server")

        # -- the sweep, driven from this machine against the cluster
        sweep_log = tmp_path / "sweep.log"
        start = time.perf_counter()
        sweep = procs.start([sys.executable, "-m", "opal_pipeline.cli", "sweep", str(ROOT / "workflows/tiny.yaml"),
                             "--store", store_uri, "--address", f"127.0.0.1:{gcs_port}",
                             "--tracking-uri", f"http://127.0.0.1:{mlflow_port}"],
                            sweep_log, {**env, "OPAL_CACHE_DIR": str(short / "cache-driver")})

        # kill worker node w1 (raylet, its workers, its agents: its process group) while it
        # runs a stage, once a few stages are done (or after a while, whatever it runs then)
        sys.path.insert(0, str(ROOT / "tests" / "faults"))
        from test_exposure import _descendants, _listening

        def busy(proc) -> bool:
            for pid in _descendants(proc.pid):
                try:
                    if open(f"/proc/{pid}/cmdline").read().startswith("ray::_ray_execute"):
                        return True
                except OSError:
                    continue
            return False

        _wait(lambda: sweep_log.read_text().count(" computed ") >= 2, 300, "the sweep's first stages", [sweep])
        deadline = time.time() + 120
        while not busy(workers["w1"]) and time.time() < deadline and sweep.poll() is None:
            time.sleep(0.2)
        was_busy = busy(workers["w1"])
        Processes.kill(workers["w1"])
        killed_at = sweep_log.read_text().count(" computed ")
        try:
            rc = sweep.wait(timeout=400)
        except subprocess.TimeoutExpired:
            pytest.fail("the sweep did not finish after the node was killed:\n" + sweep_log.read_text()[-3000:])
        wall = time.perf_counter() - start
        log = sweep_log.read_text()
        assert rc == 0, log[-4000:]
        assert "0 failed, 0 skipped" in log, log[-2000:]
        print(f"3-node sweep: {wall:.1f} s; node w1 killed after {killed_at} computed stages, "
              f"{'while' if was_busy else 'not while'} running one")

        # every Ray server this test started listened on loopback only
        pids = set().union(*[_descendants(p.pid) for p in (head, workers["w2"])])
        listening = _listening(pids)
        assert listening, "saw no listening socket of the Ray nodes: the check saw nothing"
        exposed = [(a, p) for _, a, p in listening if a not in LOOPBACK]
        assert not exposed, f"Ray listens beyond loopback: {exposed}"

        # -- the same artifacts as a serial run into a local store
        serial = tmp_path / "serial"
        assert run_sweep(load_sweep(ROOT / "workflows/tiny.yaml"), str(serial), executor="serial",
                         printer=lambda *a: None).ok
        remote = _file_hashes(tmp_path / "store")
        assert remote and remote == _file_hashes(serial)

        # -- the MLflow server holds the sweep's runs (through its REST API)
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"http://127.0.0.1:{mlflow_port}")
        experiment = client.get_experiment_by_name("tiny")
        runs = client.search_runs([experiment.experiment_id])
        parents = [r for r in runs if "opal.sweep_key" in r.data.tags]
        cells = [r for r in runs if "opal.cell_key" in r.data.tags]
        assert len(parents) == 1 and parents[0].info.status == "FINISHED"
        assert len(cells) == len(load_sweep(ROOT / "workflows/tiny.yaml").experiments())
        assert all(r.info.status == "FINISHED" and "eval/return" in r.data.metrics for r in cells)
        assert experiment.artifact_location.startswith("mlflow-artifacts:")
        names = {f.path for f in client.list_artifacts(parents[0].info.run_id)}
        assert "table2_normalized.md" in names
        assert (tmp_path / "mlartifacts").is_dir()  # uploaded through the server
    finally:
        procs.close()
        subprocess.run(["rm", "-rf", str(short)], check=False)
