"""Shared fixtures: single-threaded torch, the tiny workflow, a fresh store per test."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "workflows" / "tiny.yaml"


@pytest.fixture(autouse=True, scope="session")
def _own_cache_folder(tmp_path_factory):
    """opal-pipe's cache (the migrated MLflow template, tracking/sqlite_template.py) in a folder of
    this test session, not the user's: built once per session, inherited by driver subprocesses."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("OPAL_CACHE_DIR", str(tmp_path_factory.mktemp("opal-cache")))
        yield


@pytest.fixture(autouse=True)
def _single_thread():
    torch.set_num_threads(1)


@pytest.fixture
def tiny_workflow() -> Path:
    return TINY


@pytest.fixture
def store(tmp_path) -> Path:
    path = tmp_path / "store"
    path.mkdir()
    return path
