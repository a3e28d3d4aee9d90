"""A ReLU dropout head that is dead at initialisation is re-drawn (reward.dropout_dead_head: redraw)."""

from __future__ import annotations

import pytest
import torch

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.preference.dead_head import MAX_DEAD_SHARE, draw_live_head, zero_share
from opal_pipeline.preference.dropout_model import DropoutRewardNet
from opal_pipeline.store.keys import derive_seed

ROOT_STATES = torch.randn(2000, 4, generator=torch.Generator().manual_seed(0))


def paper_net(seed: int, draw: int = 0) -> DropoutRewardNet:
    """The paper's dropout reward net for maze-sized states, as the reward stage seeds it."""
    return DropoutRewardNet(4, (512, 256, 128, 64, 32), 0.5, 30, seed=derive_seed("reward", seed),
                            mask_mode="per_pair", output="relu", init_draw=draw)


def test_seed_2s_dead_paper_head_is_redrawn_alive_and_seed_0s_is_kept():
    dead = draw_live_head(lambda draw: paper_net(2, draw), ROOT_STATES)
    assert dead.zero_shares[0] == 1.0  # the authors' init: 0 on every state (the analysis page)
    assert dead.draw >= 1 and dead.zero_shares[dead.draw] <= MAX_DEAD_SHARE
    assert len(dead.zero_shares) == dead.draw + 1  # stops at the first live draw
    assert zero_share(dead.model, ROOT_STATES) == dead.zero_shares[dead.draw]
    alive = draw_live_head(lambda draw: paper_net(0, draw), ROOT_STATES)
    assert alive.draw == 0 and alive.zero_shares == (0.0,)


def test_a_redraw_changes_the_initial_weights_not_the_training_masks():
    first, second = paper_net(2), paper_net(2, draw=1)
    assert not torch.equal(first.head.weight, second.head.weight)
    assert torch.equal(paper_net(2).head.weight, first.head.weight)  # each draw is reproducible
    masks = [torch.rand(5, generator=net.train_generator) for net in (first, second)]
    assert torch.equal(*masks)


def test_when_every_draw_is_dead_the_least_dead_is_kept():
    def make(draw: int) -> DropoutRewardNet:
        """0 on every state, but draw 2: relu(relu(-x_0) - 0.84), positive on about 1 state in 5."""
        net = DropoutRewardNet(4, (8,), 0.5, 3, seed=draw, output="relu")
        with torch.no_grad():
            net.trunk[0].weight.zero_()
            net.trunk[0].bias.zero_()
            net.head.weight.zero_()
            net.head.bias.fill_(-1.0)
            if draw == 2:
                net.trunk[0].weight[0, 0] = -1.0
                net.head.weight.fill_(1.0)
                net.head.bias.fill_(-0.84)
        return net

    kept = draw_live_head(make, ROOT_STATES, max_draws=4)
    assert len(kept.zero_shares) == 4 and kept.draw == 2  # every draw tried, the least dead kept
    assert kept.zero_shares[0] == 1.0 and MAX_DEAD_SHARE < kept.zero_shares[2] < 1.0
    with pytest.raises(ValueError, match="max_draws"):
        draw_live_head(make, ROOT_STATES, max_draws=0)


def test_redraw_needs_a_relu_head(tiny_workflow):
    from opal_pipeline.config.validate import ConfigError

    with pytest.raises(ConfigError, match=r"reward.dropout_dead_head.*redraw applies to a relu head"):
        load_sweep(tiny_workflow, ["reward.dropout_dead_head=redraw"])
    with pytest.raises(ConfigError, match="dropout_dead_head"):
        load_sweep(tiny_workflow, ["reward.dropout_output=relu", "reward.dropout_dead_head=sometimes"])
    sweep = load_sweep(tiny_workflow, ["reward.dropout_output=relu", "reward.dropout_dead_head=redraw"])
    assert sweep.experiments()[0].settings.reward.dropout_dead_head == "redraw"


def test_redraw_under_the_paper_protocol_is_tagged_as_an_override():
    from pathlib import Path

    workflow = Path(__file__).resolve().parents[2] / "workflows" / "table2-umaze.yaml"
    assert "reward.dropout_dead_head" not in load_sweep(workflow, []).protocol_overrides
    assert "reward.dropout_dead_head" in load_sweep(workflow, ["reward.dropout_dead_head=redraw"]).protocol_overrides


def test_the_draws_script_reads_redrawn_models_and_skips_kept_ones(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "draws", Path(__file__).resolve().parents[2] / "scripts" / "dead_head_draws.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    for key, label, metrics in (("a", "umaze/dropout-disagreement/seed2", {"reward/init_draw": 3.0,
                                 "reward/zero_share_at_first_draw": 1.0, "reward/zero_share_at_init": 0.0,
                                 "reward/labels_final": 10.0}),
                                ("b", "umaze/dropout-disagreement/seed0", {"reward/labels_final": 10.0})):
        folder = tmp_path / "artifacts" / "reward" / key
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({"label": label}))
        (folder / "metrics.json").write_text(json.dumps({"metrics": metrics}))
    assert script.redraw_records(tmp_path) == [("umaze/dropout-disagreement/seed2", 3, 1.0, 0.0, 10)]
