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


def test_manifest_records_the_code_that_made_it_and_status_notices_other_code(store):
    from opal_pipeline.store import provenance

    s = ArtifactStore(store)
    with s.publishing("stage", "k9", {"params": {}}) as out:
        (out / "a.txt").write_text("x")
    made = s.open("stage", "k9").manifest["made_by"]
    assert made == provenance.made_by() and made["version"] and made["commit"]
    assert provenance.older_than_this(made) is None
    assert provenance.older_than_this({"version": "0.0.1", "commit": "0" * 40}) == "made by 0.0.1 at 000000000000"
    assert "older" in provenance.older_than_this(None)  # manifests from before made_by


def test_sub_seeds_keep_their_fixed_offsets_and_new_purposes_are_derived():
    from opal_pipeline.store.keys import FIXED_OFFSETS, sub_seed

    assert sub_seed(5, "rl/minibatches") == 6 and sub_seed(5, "reward/scoring") == 7  # artifacts' bytes depend on these
    assert all(sub_seed(0, purpose) == offset for purpose, offset in FIXED_OFFSETS.items())
    assert sub_seed(5, "something/new") == derive_seed(5, "something/new") != sub_seed(6, "something/new")
