"""Chaos soak, bounded in time: OPAL_SOAK_RUNS (default 10) runs of a small sweep, each on a fresh
store and each hit by one SIGKILL at a random moment: of a Ray worker mid-stage (Ray retries it), of
the driver (the sweep is started again), or of the tracking server (restarted a few seconds later).
After each run the artifacts' hashes equal a clean run's and every cell run's metric series has
each point exactly once. The counts (kills of each kind, stages recomputed, time lost) are printed.
OPAL_SOAK_SEED picks the kill schedule."""

import os
import random
import signal
import threading
import time
from collections import Counter

import pytest

from tests.faults.drivers import artifact_hashes, computed_count, run_driver, start_driver
from tests.faults.tracking_server import TrackingServer, metric_points

pytestmark = pytest.mark.slow
RUNS = int(os.environ.get("OPAL_SOAK_RUNS", "10"))
SEED = int(os.environ.get("OPAL_SOAK_SEED", "21"))
SMALL = ["--set", "methods=[random]", "--set", "baselines=[gt]"]  # 10 stages
STAGES = 10


def busy_ray_workers() -> list[int]:
    """Pids of Ray workers running a stage (their process title is `ray::_ray_execute`)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as handle:
                    if handle.read().startswith(b"ray::_ray_execute"):
                        pids.append(int(entry))
            except OSError:
                continue
    return pids


def run_with_kill(kind, rng, workflow, store, server, name, after=None):
    """One sweep hit by one kill of `kind` once `after` stage outcomes are printed (random when None);
    returns (stages computed in all, kills done, wall s)."""
    extra = [*SMALL, "--set", f"name={name}", "--tracking-uri", server.uri]
    executor = ["--executor", "ray" if kind == "worker" else "serial"]
    drawn = rng.randint(1, STAGES - 2)  # kill once this many stage outcomes are printed ...
    if kind == "worker":  # ... while a stage still runs in a worker: after 6 outcomes only the
        drawn = min(drawn, 5)  # quick policy group and evaluations are left, and an idle machine finishes them first
    delay = rng.uniform(0.0, 1.5)       # ... plus this long
    after = drawn if after is None else after
    seen, fired = [0], threading.Event()
    start = time.perf_counter()

    def kill(proc):
        time.sleep(delay)
        if kind == "driver":
            os.killpg(proc.pid, signal.SIGKILL)
        elif kind == "tracking":
            server.kill()
            time.sleep(rng.uniform(1.0, 4.0))
            server.start()
        else:
            while not busy_ray_workers() and proc.poll() is None:  # until a stage runs or the sweep ends
                time.sleep(0.02)
            for pid in busy_ray_workers()[:1]:
                os.kill(pid, signal.SIGKILL)
                fired.set()  # Ray runs the killed task again
            return
        fired.set()

    holder = {}

    def on_line(line):
        if line.startswith("[") and "/" in line.split("]")[0]:
            seen[0] += 1
            if seen[0] == after and "killer" not in holder:
                holder["killer"] = threading.Thread(target=kill, args=(holder["proc"],), daemon=True)
                holder["killer"].start()

    proc, lines, reader = start_driver(workflow, store, *extra, *executor, on_line=on_line,
                                       env={"OPAL_TRACKING_FLUSH_WAIT_S": "120"})
    holder["proc"] = proc
    if after == 0:  # kill in the first stage: start watching now
        holder["killer"] = threading.Thread(target=kill, args=(proc,), daemon=True)
        holder["killer"].start()
    rc = proc.wait(timeout=900)
    reader.join(timeout=30)
    if "killer" in holder:
        holder["killer"].join()
    computed = computed_count(lines) if rc == 0 else sum(" computed " in line for line in lines)
    computed += kind == "worker" and fired.is_set()
    if kind == "driver":
        assert rc == -signal.SIGKILL or rc == 0, "\n".join(lines)
        rc, lines = run_driver(workflow, store, *extra, "--executor", "serial")
        computed += computed_count(lines)
    assert rc == 0, "\n".join(lines)
    return computed, fired.is_set(), time.perf_counter() - start


def test_chaos_soak(tiny_workflow, tmp_path):
    server = TrackingServer(tmp_path / "server").start()
    rng = random.Random(SEED)
    kinds = [("worker", "driver", "tracking")[i % 3] for i in range(RUNS)]
    rng.shuffle(kinds)
    try:
        clean = tmp_path / "clean"
        start = time.perf_counter()
        rc, lines = run_driver(tiny_workflow, clean, *SMALL, "--set", "name=soak-clean", "--executor", "serial",
                               "--tracking-uri", server.uri)
        clean_s = time.perf_counter() - start
        assert rc == 0 and computed_count(lines) == STAGES, "\n".join(lines)
        expected_hashes = artifact_hashes(clean)
        expected_points = Counter({(run, key, step, value): n for (run, key, step, value), n
                                   in metric_points(server.uri, "soak-clean").items()})
        kills, recomputed, lost_s, rescheduled = Counter(), 0, 0.0, 0
        for i, kind in enumerate(kinds):
            store = tmp_path / f"run{i}"
            computed, fired, wall_s = run_with_kill(kind, rng, tiny_workflow, store, server, f"soak-{i}")
            if kind == "worker" and not fired:  # the sweep ended before a worker was caught busy (a fast
                rescheduled += 1               # machine finishes the last stages first): again, mid first stage
                store = tmp_path / f"run{i}-again"
                computed, fired, wall_s = run_with_kill(kind, rng, tiny_workflow, store, server,
                                                        f"soak-{i}-again", after=0)
                expected_run = f"soak-{i}-again"
            else:
                expected_run = f"soak-{i}"
            kills[kind] += fired
            recomputed += computed - STAGES
            lost_s += wall_s - clean_s
            assert artifact_hashes(store) == expected_hashes, f"run {i} ({kind})"
            assert metric_points(server.uri, expected_run) == expected_points, f"run {i} ({kind})"
    finally:
        server.kill()
    print(f"\nchaos soak: {RUNS} runs, kills {dict(kills)} (worker = a busy Ray worker; tracking = the "
          f"server, restarted), {recomputed} stages recomputed, {lost_s:+.1f} s lost in all vs a clean "
          f"{clean_s:.1f} s serial run (worker runs use Ray: its start-up counts as lost); {rescheduled} worker "
          f"kill(s) found no busy worker and ran again with the kill in the first stage")
    assert sum(kills.values()) == RUNS
