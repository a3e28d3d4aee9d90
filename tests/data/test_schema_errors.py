"""Bad dataset files: a clear message naming the file and the field, and nothing written."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from opal_pipeline.cli import app
from opal_pipeline.data.schema import DatasetError, TransitionDataset, read_parquet, to_table, write_parquet


def tiny(n=20, obs=None) -> TransitionDataset:
    rng = np.random.default_rng(0)
    o = rng.normal(size=(n, 3)).astype(np.float32) if obs is None else obs
    return TransitionDataset(o, rng.uniform(-1, 1, (n, 2)).astype(np.float32), o.copy(), np.zeros(n, bool),
                             np.zeros(n, bool), np.zeros(n, np.int64), np.zeros(n, np.int64),
                             np.zeros(n, np.float32))


def test_round_trip(tmp_path):
    data = tiny()
    write_parquet(data, tmp_path / "d.parquet")
    back = read_parquet(tmp_path / "d.parquet")
    np.testing.assert_array_equal(back.observations, data.observations)


def test_truncated_parquet(tmp_path):
    path = tmp_path / "d.parquet"
    write_parquet(tiny(), path)
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(DatasetError, match=r"d.parquet: not a readable Parquet file"):
        read_parquet(path)


def test_missing_column_and_wrong_type(tmp_path):
    table = to_table(tiny())
    pq.write_table(table.drop(["timeouts"]), tmp_path / "a.parquet")
    with pytest.raises(DatasetError, match=r"a.parquet: missing column\(s\) \['timeouts'\]"):
        read_parquet(tmp_path / "a.parquet")
    bad = table.set_column(table.column_names.index("terminals"), "terminals", pa.array(np.zeros(20, np.int32)))
    pq.write_table(bad, tmp_path / "b.parquet")
    with pytest.raises(DatasetError, match=r"b.parquet: column 'terminals' has type int32; expected bool"):
        read_parquet(tmp_path / "b.parquet")


def test_nan_observations_and_mismatched_lengths():
    obs = np.zeros((20, 3), np.float32)
    obs[7, 1] = np.nan
    with pytest.raises(DatasetError, match=r"field 'observations' has NaN or infinite values \(first at row 7\)"):
        tiny(obs=obs)
    data = tiny()
    with pytest.raises(DatasetError, match=r"field 'actions' has 19 rows; expected 20"):
        TransitionDataset(data.observations, data.actions[:19], data.next_observations, data.terminals,
                          data.timeouts, data.episode_ids, data.segment_ids, data.gt_rewards)


def test_workflow_with_a_bad_file_fails_before_any_work(tmp_path):
    path = tmp_path / "d.parquet"
    write_parquet(tiny(), path)
    path.write_bytes(path.read_bytes()[:100])
    workflow = tmp_path / "wf.yaml"
    workflow.write_text(f"tasks: [maze2d-umaze]\nbaselines: [gt]\ndataset:\n  path: {path}\n")
    store = tmp_path / "store"
    result = CliRunner().invoke(app, ["sweep", str(workflow), "--store", str(store)])
    assert result.exit_code == 2
    assert "wf.yaml:4: 'dataset.path'" in result.output and "d.parquet: not a readable Parquet file" in result.output
    assert not store.exists()
