"""opal-pipe benchmarks: every figure a ratio measured side by side in one run.

    python benchmarks/run.py --quick          # CI: small sizes, a few minutes on 2 cores
    python benchmarks/run.py                  # full sizes (the figures in benchmarks/README.md)
    python benchmarks/run.py --only reward rl # some groups: reward, rl, env_data, sweep, groups

Prints one line `name: ratio (floor F)` per figure and exits 1 if any ratio is below its
floor in FLOORS (or a benchmark crashed). Floors are about half of what was measured on the
project's 2-core machine under load, so that noise does not fail CI but a real regression
does. A figure with no floor is printed and not asserted. The d3rlpy peer needs its own
environment: `python benchmarks/peer_d3rlpy.py --setup` (in --quick mode a missing peer is
skipped, never installed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from benchmarks.common import Report, loadavg  # noqa: E402
from opal_pipeline.reporting.results_data import cpu_model  # noqa: E402

# name -> floor. A ratio above 1 means "ours is faster" (or "at/above the bound") unless its
# line says otherwise.
FLOORS: dict[str, float] = {
    "reward.forward_vs_peak.t1": 0.30,
    "reward.forward_vs_peak.t2": 0.05,  # 2 threads on 2 shared cores: the peak and the forward rarely get both
    "reward.relabel_vs_peak.t1": 0.30,
    "reward.relabel_vs_peak.t2": 0.05,
    "reward.fwd_bwd_vs_peak.t1": 0.25,
    "reward.fwd_bwd_vs_peak.t2": 0.05,
    "reward.train_batched_vs_member_loop": 0.40,
    "reward.train_batched_vs_member_loop_b1": 0.60,
    "reward.train_b64_vs_authors": 0.50,
    "scoring.ensemble.dedup_vs_naive": 4.0,
    "scoring.dropout.dedup_vs_naive": 4.0,
    "scoring.dropout.linearity": 0.30,  # one best-of run per size: noisy at 100k pairs
    "scoring.ensemble.linearity": 0.30,
    "rl.awr_vs_d3rlpy": 1.5,
    "rl.iql_vs_d3rlpy": 0.75,
    "rl.bc_vs_d3rlpy": 0.5,
    "rl.cql_vs_d3rlpy": 0.5,
    "rl.bcq_vs_d3rlpy": 0.5,
    "rl.bear_vs_d3rlpy": 0.5,
    "rl.awr_matmul_bound_vs_update": 0.30,
    "rl.stacked_21_vs_one_at_a_time.maze.paper": 1.85,  # measured 3.75 idle (session 5), 3.16-3.67 in loaded quick runs
    "rl.stacked_7_vs_one_at_a_time.halfcheetah.opal": 0.6,  # measured 1.28: (256, 256) Adam is GEMM-bound either way
    "rl.awr_compiled_vs_eager": 0.50,
    "eval.maze2d-umaze.lockstep_vs_one_at_a_time": 1.5,
    "eval.maze2d-umaze.lockstep_vs_sync_vector": 0.5,
    "eval.halfcheetah-random.lockstep_vs_one_at_a_time": 1.2,
    "eval.halfcheetah-random.lockstep_vs_sync_vector": 0.5,
    "data.parquet_read_vs_npz": 0.03,
    "scoring.dropout.int16_masks_vs_float_masks": 0.85,
    "scoring.dropout.relu_head_vs_authors_forward": 150.0,  # measured 350 (quick, beside a sweep, session 15)
    "scoring.dropout.relu_head_vs_linear_head": 0.4,  # measured 0.82: the ReLU head's extra (L, H) x (H, passes)
    "reward.forward_per_member_vs_batched.t1": 0.85,  # measured 1.35: guards the change itself
    "reward.forward_per_member_vs_batched.t2": 0.85,  # measured 1.59  # measured 1.25-1.31: guards the change itself
    "sweep.stage_share_serial": 0.3,  # measured 0.61 in --quick since session 3 (was ~0.85): see benchmarks/README (g)
    "sweep.ray_vs_serial": 0.8,
    "sweep.seeds_linearity": 0.5,
    "eval.maze2d-umaze.shared_model_vs_rebuilt_env": 5.0,  # measured ~100+: guards the change itself
    "data.parquet_read.linearity": 0.4,
    "groups.policy_phase_batched_vs_one_at_a_time": 0.9,  # measured 1.84 (quick, opal AWR, 15 policies, idle)
}

GROUPS = ("reward", "rl", "env_data", "sweep", "groups")


def _group(name: str):
    from benchmarks import bench_env_data, bench_groups, bench_reward, bench_rl, bench_sweep

    return {"reward": bench_reward, "rl": bench_rl, "env_data": bench_env_data, "sweep": bench_sweep,
            "groups": bench_groups}[name]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CI mode: small sizes")
    parser.add_argument("--only", nargs="+", choices=GROUPS, default=list(GROUPS))
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"opal-pipe benchmarks ({'quick' if args.quick else 'full'}): torch {torch.__version__}, "
          f"{cpu_model()}, load average {loadavg()}", flush=True)
    report, crashed, start = Report(), [], time.perf_counter()
    for group in args.only:
        t0 = time.perf_counter()
        print(f"== {group}", flush=True)
        try:
            _group(group).run(report, args.quick)
        except Exception:  # a crashed benchmark fails the run, the others still report
            crashed.append(group)
            traceback.print_exc()
        torch.set_num_threads(1)
        print(f"   ({group}: {time.perf_counter() - t0:.0f} s, load average {loadavg()})", flush=True)

    print(f"\nfigures ({time.perf_counter() - start:.0f} s, load average {loadavg()}):")
    failed = []
    for fig in report.figures:
        floor = FLOORS.get(fig.name)
        ok = floor is None or (math.isfinite(fig.ratio) and fig.ratio >= floor)
        print(f"{fig.name}: {fig.ratio:.3f} (floor {'-' if floor is None else f'{floor:g}'})"
              f"{'' if ok else '  BELOW FLOOR'}")
        if not ok:
            failed.append(fig.name)
    if args.json:
        args.json.write_text(json.dumps({"figures": [vars(f) for f in report.figures], "notes": report.notes,
                                         "floors": FLOORS}, indent=1))
    if crashed:
        print(f"benchmark groups that crashed: {crashed}")
    if failed:
        print(f"below their floor: {failed}")
    return 1 if failed or crashed else 0


if __name__ == "__main__":
    sys.exit(main())
