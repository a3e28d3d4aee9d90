"""What each stage asks Ray for, the device choice, and CUDA vs CPU agreement (where a GPU exists)."""

import numpy as np
import pytest
import torch

from opal_pipeline.orchestration.dag import Node
from opal_pipeline.orchestration.executors import RayExecutor, _on_loopback
from opal_pipeline.rl.device import pick_device, to_device
from opal_pipeline.stages.registry import STAGES


def _resources(stage: str, threads: int, gpus: float) -> dict:
    executor = RayExecutor.__new__(RayExecutor)  # no Ray needed to compute a request
    executor.gpus_per_stage = gpus
    return executor.resources(Node(stage, {}, {}, threads, "x", "k"))


def test_stage_requests():
    assert _resources("reward", 2, 0.0) == {"num_cpus": 2, "memory": 1024 * 1024 * 1024}
    assert _resources("policy", 1, 0.0) == {"num_cpus": 1, "memory": 1024 * 1024 * 1024}
    assert _resources("policy", 1, 0.5)["num_gpus"] == 0.5
    assert _resources("evaluate", 1, 1.0)["num_gpus"] == 1.0
    assert "num_gpus" not in _resources("reward", 1, 1.0)  # the reward stage has no GPU path
    assert {s for s, d in STAGES.items() if d.gpu} == {"policy", "evaluate"}


def test_loopback_addresses():
    assert _on_loopback("127.0.0.1:6379") and _on_loopback("ray://localhost:10001")
    assert not _on_loopback("auto") and not _on_loopback("10.0.0.5:6379")


def test_device_choice(monkeypatch):
    assert pick_device(False) == "cpu"
    monkeypatch.setenv("OPAL_DEVICE", "cpu")
    assert pick_device(True) == "cpu"
    monkeypatch.delenv("OPAL_DEVICE")
    assert pick_device(True) == ("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_awr_on_cuda_matches_cpu():
    from opal_pipeline.rl.registry import make_algorithm
    from opal_pipeline.rl.trainer import train
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("rl_problems", Path(__file__).parents[1] / "rl" / "conftest.py")
    problems = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(problems)
    make_mixed_dataset = problems.make_mixed_dataset

    data, rewards = make_mixed_dataset()
    runs = {}
    for device in ("cpu", "cuda"):
        algo = make_algorithm("awr", data.obs_dim, data.act_dim, {"refresh_period": 100}, seed=3)
        used = to_device(algo, device)
        assert used.startswith(device)
        history = train(algo, data, rewards, n_updates=300, batch_size=64, seed=4, log_every=100, device=used)
        runs[device] = (history, algo.act(data.observations[:32]))
    (h_cpu, a_cpu), (h_gpu, a_gpu) = runs["cpu"], runs["cuda"]
    assert np.allclose([r["loss"] for r in h_cpu], [r["loss"] for r in h_gpu], rtol=1e-3, atol=1e-4)
    assert np.allclose(a_cpu, a_gpu, atol=1e-3)
