"""What the page draws for each task family, and the MuJoCo clips rendered offscreen."""

from __future__ import annotations

import numpy as np
import pytest

from opal_pipeline.labeling.clips import HEIGHT, WIDTH, locomotion_states, sheet_geometry
from opal_pipeline.labeling.views import maze_path, maze_scene, open_view, snippet_payload, view_kind


def test_view_kinds_by_task_family():
    assert view_kind("maze2d-umaze") == ("maze", "umaze", "")
    assert view_kind("maze2d-medium-constrained") == ("maze", "medium", "")
    assert view_kind("open-maze-ccw-orbit") == ("maze", "open", "")
    assert view_kind("halfcheetah-random") == ("clip", "", "HalfCheetah-v5")
    assert view_kind("hopper-random") == ("clip", "", "Hopper-v5")
    assert view_kind("cartpole-balance") == ("cartpole", "", "")
    assert view_kind("kitchen-complete")[0] == "series"
    assert view_kind("")[0] == "series"


def test_maze_path_uses_map_cells():
    from opal_pipeline.data.maze2d import get_maze

    spec = get_maze("umaze")
    centre = spec.cell_xy((1, 3))  # row 1, column 3
    assert maze_path(centre[None], spec.shape) == [[3.5, 1.5]]
    scene = maze_scene("umaze", "maze2d-umaze")
    assert scene["goal"] == [1, 1] and [0, 0] in scene["walls"] and [1, 1] not in scene["walls"]
    assert maze_scene("open", "open-maze-top")["goal"] is None
    assert maze_scene("medium", "maze2d-medium-constrained")["blocked"] == [[3, 3]]


def test_maze_payload_stays_in_free_cells(maze_dataset):
    view = open_view(maze_dataset, "maze2d-umaze")
    payload = snippet_payload(view, 100, 25)
    path = np.array(payload["path"])
    assert payload["kind"] == "maze" and path.shape == (25, 2)
    from opal_pipeline.data.maze2d import get_maze

    free = get_maze("umaze").free
    assert all(free[int(v), int(u)] for u, v in path)


def test_cartpole_and_series_payloads(tmp_path):
    from opal_pipeline.data.cartpole import CARTPOLE_SCORES, generate_cartpole
    from opal_pipeline.data.schema import write_parquet

    path = tmp_path / "cartpole.parquet"
    write_parquet(generate_cartpole(400, 0, CARTPOLE_SCORES["balance"]), path)
    payload = snippet_payload(open_view(path, "cartpole-balance"), 10, 20)
    assert payload["kind"] == "cartpole" and len(payload["frames"]) == 20 and payload["fps"] == 50
    series = snippet_payload(open_view(path), 10, 20)
    assert series["kind"] == "series" and series["dims"] == 5 and len(series["series"][0]) == 20


def test_locomotion_states_rebuild_the_root_x():
    obs = np.zeros((3, 17))
    obs[:, 8] = 2.0  # HalfCheetah: nq = 9, so qvel starts at column 8; root x velocity 2 m/s
    qpos, qvel = locomotion_states(obs, nq=9, dt=0.05)
    assert qpos.shape == (3, 9) and qvel.shape == (3, 9)
    np.testing.assert_allclose(qpos[:, 0], [0.1, 0.2, 0.3])
    assert sheet_geometry(50) == (10, 5) and sheet_geometry(7) == (7, 1)


@pytest.mark.mujoco
def test_mujoco_clip_is_rendered_ahead_and_served(tmp_path, helpers):
    from PIL import Image

    from opal_pipeline.data.mujoco_random import generate_locomotion_random
    from opal_pipeline.data.schema import write_parquet
    from opal_pipeline.labeling.service import HumanLabelerService
    from opal_pipeline.preference.labelers import Query

    path = tmp_path / "hopper.parquet"
    write_parquet(generate_locomotion_random("hopper", 300, 0), path)
    service = HumanLabelerService(tmp_path / "store", port=0, undo_seconds=0.0, announce=lambda m: None)
    try:
        call = helpers.Background(service.label, str(path), [Query(0, 10, 100, 12, 0)], {"task": "hopper-random"})
        client = helpers.Client(helpers.wait_for(lambda: service.url))
        q = client.next_query()
        assert q["kind"] == "clip" and q["left"]["frames"] == 12
        status, jpeg = client.request(q["left"]["url"])
        assert status == 200
        sheet = tmp_path / "sheet.jpg"
        sheet.write_bytes(jpeg)
        assert Image.open(sheet).size == (10 * WIDTH, 2 * HEIGHT)  # 12 frames: 10 + 2 per row
        assert client.request(q["right"]["url"])[0] == 200
        client.post("/api/answer", {"id": q["id"], "choice": "left"})
        assert len(call.join()) == 1
        clips = sorted(p.name for p in (service.root / "clips").iterdir())
        assert len(clips) == 2 and all(name.endswith(".jpg") for name in clips)
    finally:
        service.close()
