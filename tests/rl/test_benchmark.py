"""The updates/s benchmark runs every registered algorithm (tiny sizes, a blink of CPU time)."""

from __future__ import annotations

import pytest

from opal_pipeline.rl.benchmark import updates_per_second
from opal_pipeline.rl.registry import ALGORITHMS


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_benchmark_reports_positive_rates(name):
    cpu_rate, wall_rate, count = updates_per_second(
        name, seconds=0.02, batch_size=8, obs_dim=3, act_dim=2)
    assert count >= 1 and cpu_rate > 0 and wall_rate > 0
