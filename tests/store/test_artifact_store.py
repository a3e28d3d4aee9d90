import pytest

from opal_pipeline.store.artifact_store import ArtifactStore
from opal_pipeline.store.keys import derive_seed, stage_key


def test_key_is_canonical_and_chains():
    a = stage_key("s", 1, {"x": 1, "y": [1, 2]}, {"in": "k"})
    assert a == stage_key("s", 1, {"y": [1, 2], "x": 1}, {"in": "k"})
    assert a != stage_key("s", 2, {"x": 1, "y": [1, 2]}, {"in": "k"})
    assert a != stage_key("s", 1, {"x": 1, "y": [1, 2]}, {"in": "other"})
    assert derive_seed(0, "reward") == derive_seed(0, "reward") != derive_seed(1, "reward")


def test_publish_is_atomic_and_verified(store):
    s = ArtifactStore(store)
    with s.publishing("stage", "k1", {"params": {}}) as out:
        (out / "a.txt").write_text("hello")
        assert not s.exists("stage", "k1")  # not visible before the body ends
    art = s.open("stage", "k1")
    assert art is not None and art.file("a.txt").read_text() == "hello"
    assert art.manifest["files"]["a.txt"]["bytes"] == 5


def test_failed_body_publishes_nothing(store):
    s = ArtifactStore(store)
    with pytest.raises(RuntimeError):
        with s.publishing("stage", "k2", {}) as out:
            (out / "half.bin").write_bytes(b"\0" * 10)
            raise RuntimeError("killed mid-write")
    assert not s.exists("stage", "k2")
    assert list((store / "tmp").iterdir()) == []


def test_tampered_artifact_is_quarantined(store):
    s = ArtifactStore(store)
    with s.publishing("stage", "k3", {}) as out:
        (out / "a.txt").write_text("good")
    s.artifact_dir("stage", "k3").joinpath("a.txt").write_text("evil")
    assert s.open("stage", "k3") is None
    assert not s.exists("stage", "k3")
    assert len(list((store / "quarantine").iterdir())) == 1
