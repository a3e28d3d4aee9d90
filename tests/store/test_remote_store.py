"""The store on a pyarrow filesystem URI: same publish/verify guarantees as the local one.

`file://` goes through pyarrow's LocalFileSystem (publish by a rename); pyarrow's in-memory
mock filesystem stands in for an object store (no rename: the manifest is one write, last).
"""

import json
import re
from pathlib import Path

import pyarrow.fs as pafs
import pytest

from opal_pipeline.store.artifact_store import ArtifactStore
from opal_pipeline.store.filesystems import is_uri

KEY = "ab" * 32
TINY = Path(__file__).resolve().parents[2] / "workflows" / "tiny.yaml"


def _publish(store, payload=b"x" * 1000, key=KEY):
    with store.publishing("reward", key, {"params": {"a": 1}}) as out:
        (out / "model.bin").write_bytes(payload)
        (out / "sub").mkdir()
        (out / "sub" / "labels.txt").write_text("1,0\n")


@pytest.fixture(params=["file", "mock"])
def make_store(request, tmp_path):
    """store factory: each call is a new node (its own cache) on the same remote store."""
    mock = pafs._MockFileSystem() if request.param == "mock" else None
    uri = "mock:///bucket/opal" if mock else (tmp_path / "remote").as_uri()
    count = iter(range(100))
    return lambda: ArtifactStore(uri, cache_dir=tmp_path / f"cache{next(count)}", filesystem=mock)


def test_is_uri():
    assert is_uri("s3://bucket/x") and is_uri("file:///tmp/x") and is_uri("gs://b")
    assert not is_uri("stores") and not is_uri("/abs/path") and not is_uri("C:/x")


def test_publish_then_open_on_another_node(make_store):
    writer, reader = make_store(), make_store()
    assert reader.open("reward", KEY) is None and not reader.exists("reward", KEY)
    _publish(writer)
    assert reader.exists("reward", KEY)
    art = reader.open("reward", KEY)
    assert art is not None and art.path.is_relative_to(reader.root)
    assert art.file("model.bin").read_bytes() == b"x" * 1000
    assert (art.path / "sub" / "labels.txt").read_text() == "1,0\n"
    assert art.manifest["params"] == {"a": 1} and art.manifest["blobs"].startswith("blobs/reward/")
    assert art.location.endswith(f"/artifacts/reward/{KEY}/manifest.json") and is_uri(art.location)
    assert sorted(art.manifest["files"]) == ["model.bin", "sub/labels.txt"]


def test_partial_fetch_downloads_only_named_files(make_store):
    _publish(make_store())
    reader = make_store()
    art = reader.open("reward", KEY, files=["sub/labels.txt"])
    assert (art.path / "sub" / "labels.txt").is_file() and not art.file("model.bin").exists()


def test_failed_stage_publishes_nothing(make_store):
    store = make_store()
    with pytest.raises(RuntimeError):
        with store.publishing("reward", KEY, {}) as out:
            (out / "model.bin").write_bytes(b"half")
            raise RuntimeError("stage crashed")
    assert not store.exists("reward", KEY) and store.open("reward", KEY) is None
    assert list((store.root / "tmp").iterdir()) == []


def test_tampered_blob_is_quarantined_and_never_used(make_store):
    writer = make_store()
    _publish(writer)
    remote = writer.remote
    manifest = remote.read_manifest("reward", KEY)
    with remote.fs.open_output_stream(f"{remote.base}/{manifest['blobs']}/model.bin") as handle:
        handle.write(b"y" * 1000)  # same size, other bytes
    assert make_store().open("reward", KEY) is None
    assert not writer.exists("reward", KEY)
    quarantined = remote.fs.get_file_info(pafs.FileSelector(f"{remote.base}/quarantine"))
    assert len(quarantined) == 1


def test_cached_copy_is_reverified(make_store):
    _publish(make_store())
    reader = make_store()
    art = reader.open("reward", KEY)
    art.file("model.bin").write_bytes(b"z" * 1000)  # the local cache got corrupted
    again = reader.open("reward", KEY)
    assert again.file("model.bin").read_bytes() == b"x" * 1000  # downloaded again


def test_second_publisher_keeps_the_first_and_leaves_no_blobs(make_store):
    first, second = make_store(), make_store()
    _publish(first)
    _publish(second)
    remote = first.remote
    prefixes = remote.fs.get_file_info(pafs.FileSelector(f"{remote.base}/blobs/reward"))
    assert [p.base_name.split(".")[0] for p in prefixes] == [KEY]
    assert make_store().open("reward", KEY).manifest["blobs"].endswith(prefixes[0].base_name)


def test_gc_removes_unreferenced_blobs_only(make_store):
    store = make_store()
    _publish(store)
    orphan = store.remote.new_blob_prefix("reward", "cd" * 32)  # a killed upload
    (store.root / "o.bin").write_bytes(b"o")
    store.remote.upload(store.root / "o.bin", orphan, "o.bin")
    assert store.clean_tmp(older_than_s=3600) == 0  # too young
    assert store.clean_tmp(older_than_s=0) == 1
    remaining = store.remote.fs.get_file_info(pafs.FileSelector(f"{store.remote.base}/blobs/reward"))
    assert len(remaining) == 1 and make_store().open("reward", KEY) is not None


def test_file_uri_layout_is_plain_files(tmp_path):
    store = ArtifactStore((tmp_path / "remote").as_uri(), cache_dir=tmp_path / "cache")
    _publish(store)
    manifest = json.loads((tmp_path / "remote" / "artifacts" / "reward" / KEY / "manifest.json").read_text())
    assert (tmp_path / "remote" / manifest["blobs"] / "model.bin").read_bytes() == b"x" * 1000
    assert not list((tmp_path / "remote" / "artifacts" / "reward" / KEY).glob("*.part"))


def test_cli_store_uri_needs_a_tracking_server(tmp_path):
    from typer.testing import CliRunner

    from opal_pipeline.cli import app

    result = CliRunner().invoke(app, ["sweep", str(TINY), "--store", (tmp_path / "s").as_uri()])
    assert result.exit_code == 2
    assert "a store URI needs --tracking-uri" in result.output


def test_cli_status_reads_a_uri_store(tmp_path):
    from typer.testing import CliRunner

    from opal_pipeline.cli import app

    result = CliRunner().invoke(app, ["status", str(TINY), "--store", (tmp_path / "s").as_uri()])
    assert result.exit_code == 0, result.output
    assert re.search(r"\n0/\d+ stages done", result.output)
