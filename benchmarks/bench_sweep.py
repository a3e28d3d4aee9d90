"""(g) The sweep end to end: wall time per stage and the share spent outside the stages' own
computation (DAG, store, executor, MLflow), plus how the costs scale with dataset size and seeds.

overhead = (sweep wall time - sum of the computed stages' own wall_s) / sweep wall time, with
the serial executor (one stage at a time, so the sum is comparable to the wall time). With
Ray (2 stages at a time on 2 cores) the stages' wall_s overlap; there the figure is the busy
share sum(wall_s) / (wall x CPUs) and the wall time against the serial run.
"""

from __future__ import annotations

import tempfile
import time
from collections import defaultdict
from pathlib import Path

from benchmarks.common import Report, cpu_count
from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep
from opal_pipeline.tracking.mlflow_tracker import MlflowTracker, default_tracking_uri

ROOT = Path(__file__).resolve().parents[1]
QUICK = ["seeds=[0]", "methods=[ensemble-disagreement]", "dataset.steps=5000", "queries.pool_snippets=60",
         "queries.pool_pairs=300", "queries.heldout_pairs=20", "reward.rounds=2", "reward.correlation_sample=1000",
         "reward.hidden_sizes=[64,32]", "rl.updates=300", "evaluation.episodes=3", "evaluation.max_steps=100"]


def _sweep(overrides: list[str], executor: str) -> tuple[float, dict[str, float], int]:
    sweep = load_sweep(ROOT / "workflows" / "quickstart.yaml", overrides)
    with tempfile.TemporaryDirectory() as tmp:
        tracker = MlflowTracker(default_tracking_uri(Path(tmp)), sweep.name, artifact_root=Path(tmp) / "mlruns")
        t0 = time.perf_counter()
        result = run_sweep(sweep, tmp, tracker, executor=executor, printer=lambda line: None)
        wall = time.perf_counter() - t0
    if not result.ok:
        raise RuntimeError(f"benchmark sweep failed: {[o.error for o in result.outcomes.values() if o.error][:1]}")
    per_stage: dict[str, float] = defaultdict(float)
    for outcome in result.outcomes.values():
        if outcome.status == "computed":
            per_stage[outcome.stage] += outcome.wall_s
    return wall, dict(per_stage), result.count("computed")


def sweep_overhead(report: Report, quick: bool) -> None:
    overrides = QUICK if quick else []
    label = "quickstart scaled down (" + ", ".join(QUICK) + ")" if quick else "workflows/quickstart.yaml"
    wall, stages, computed = _sweep(overrides, "serial")
    busy = sum(stages.values())
    report.note(f"sweep {label}, serial executor, MLflow on SQLite: {wall:.1f} s for {computed} stages; "
                + ", ".join(f"{k} {v:.1f} s" for k, v in sorted(stages.items(), key=lambda kv: -kv[1])))
    report.add("sweep.stage_share_serial", busy / wall,
               f"(stages' own wall_s {busy:.1f} s of {wall:.1f} s: overhead {100 * (1 - busy / wall):.1f}%; "
               f"target < 5%)")
    if not quick:
        wall_ray, stages_ray, _ = _sweep(overrides, "ray")
        busy_ray = sum(stages_ray.values())
        report.add("sweep.ray_vs_serial", wall / wall_ray,
                   f"(Ray {wall_ray:.1f} s vs serial {wall:.1f} s; busy share sum(wall_s)/(wall x "
                   f"{cpu_count()} CPUs) = {busy_ray / (wall_ray * cpu_count()):.2f})")


def seeds_scaling(report: Report, quick: bool) -> None:
    """Wall time of the scaled-down quickstart (policies 3,000 updates) on Ray at 1, 2 and 4
    seeds: each seed adds 3 policies and 4 evaluations, spread over the cores."""
    walls = {}
    for seeds in (1, 2, 4):
        overrides = [o for o in QUICK if not o.startswith(("seeds=", "rl.updates="))]
        overrides += [f"seeds=[{','.join(str(k) for k in range(seeds))}]", "rl.updates=3000"]
        walls[seeds], stages, computed = _sweep(overrides, "ray")
        report.note(f"seeds scaling: {seeds} seed(s), {computed} stages on Ray: {walls[seeds]:.1f} s "
                    f"(policy {stages.get('policy', 0.0):.1f} s of stage time)")
    report.add("sweep.seeds_linearity", 4 * walls[1] / walls[4],
               f"(4 x the 1-seed wall time / the 4-seed wall time: {4 * walls[1]:.1f} / {walls[4]:.1f} s; "
               f"1.0 = linear in seeds, above = the cores absorb them)")


def run(report: Report, quick: bool) -> None:
    sweep_overhead(report, quick)
    if not quick:
        seeds_scaling(report, quick)
