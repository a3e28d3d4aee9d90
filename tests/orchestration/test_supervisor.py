"""A user's own preference: `dataset.supervisor: module:function` from the workflow's folder."""

from pathlib import Path

import numpy as np
import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.config.yaml_source import ConfigError
from opal_pipeline.data.schema import read_parquet
from opal_pipeline.orchestration.sweep_runner import run_sweep

ROOT = Path(__file__).resolve().parents[2]


def write_workflow(tmp_path, supervisor: str) -> Path:
    text = (ROOT / "workflows/tiny.yaml").read_text().replace("dataset:\n", f"dataset:\n  supervisor: {supervisor}\n")
    path = tmp_path / "wf.yaml"
    path.write_text(text)
    return path


def test_user_supervisor_becomes_the_ground_truth(tmp_path):
    (tmp_path / "my_prefs.py").write_text(
        "import numpy as np\n\ndef go_right(next_observations):\n    return next_observations[:, 0]\n")
    sweep = load_sweep(write_workflow(tmp_path, "my_prefs:go_right"))
    assert sweep.settings["maze2d-umaze"].dataset.supervisor.endswith("my_prefs.py:go_right")
    store = tmp_path / "store"
    result = run_sweep(sweep, str(store), executor="serial", printer=lambda *a: None)
    assert result.ok
    dataset_key = next(k for k, n in result.dag.nodes.items() if n.stage == "dataset")
    data = read_parquet(store / "artifacts/dataset" / dataset_key / "dataset.parquet")
    np.testing.assert_allclose(data.gt_rewards, data.next_observations[:, 0])


@pytest.mark.parametrize("spec, expected", [
    ("nosuch_module:f", "module 'nosuch_module' not found"),
    ("my_prefs:missing", "has no attribute 'missing'"),
    ("my_prefs:wrong_shape", "expected (3,), one score per transition"),
    ("not-a-spec", "expected 'module:function'"),
])
def test_bad_supervisor_fails_before_any_work(tmp_path, spec, expected):
    (tmp_path / "my_prefs.py").write_text("def wrong_shape(next_observations):\n    return next_observations\n")
    with pytest.raises(ConfigError) as err:
        load_sweep(write_workflow(tmp_path, spec))
    assert "'dataset.supervisor'" in str(err.value) and expected in str(err.value)
