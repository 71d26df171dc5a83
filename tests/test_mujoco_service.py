"""An MJCF model served by ``qpik serve --robot PATH.xml:TIP``, over real zenoh."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import load_mjcf
from qpik.service import Client
from qpik.solvers import DiffIK, FrameTask
from service_helpers import start_worker, stop_worker
from test_mujoco_backend import ARM_MJCF


def test_serve_an_mjcf_model(tmp_path, rng):
    path = tmp_path / "slider_arm.xml"
    path.write_text(ARM_MJCF)
    worker = start_worker(tmp_path, "--robot", f"{path}:tool")
    try:
        library = load_mjcf(path, "tool")
        with Client(connect=worker.endpoint, timeout=20.0) as client:
            info = client.info("slider_arm")
            assert info["backend"] == "mujoco"
            assert [j["name"] for j in info["joints"]] == ["yaw", "slide", "pitch"]
            assert info["joints"][2]["lower"] is None  # unlimited: null on the wire
            q = library.random(rng)
            np.testing.assert_allclose(client.fk("slider_arm", q), library.fk(q), atol=1e-12)
            target = library.fk(library.random(rng))
            reply = client.step(
                "slider_arm",
                q,
                [
                    {
                        "type": "frame",
                        "frame": "tool",
                        "target": {"matrix": target.tolist()},
                        "position_cost": 1.0,
                        "orientation_cost": 0.0,
                    }
                ],
                0.01,
            )
            expected = DiffIK(library).step(
                q, [FrameTask("tool", target, position_cost=1.0, orientation_cost=0.0)], 0.01
            )
            np.testing.assert_allclose(reply.velocity, expected.velocity, atol=1e-12)
    finally:
        stop_worker(worker)


def test_an_mjcf_model_with_and_without_collision_geometry(tmp_path, rng):
    # The same arm twice: as written (its geoms collide), and with no geom that collides.
    from qpik.robots import InvalidInput, Sphere
    from qpik.service.requests.obstacles import obstacle_to_json

    solid = tmp_path / "slider_arm.xml"
    solid.write_text(ARM_MJCF)
    ghost = tmp_path / "ghost_arm.xml"
    ghost.write_text(
        ARM_MJCF.replace('model="slider_arm"', 'model="ghost_arm"').replace(
            "<geom ", '<geom contype="0" conaffinity="0" '
        )
    )
    worker = start_worker(tmp_path, "--robot", f"{solid}:tool", "--robot", f"{ghost}:tool")
    try:
        library = load_mjcf(solid, "tool")
        ball = Sphere((0.3, 0.1, 0.3), 0.05, name="ball")
        with Client(connect=worker.endpoint, timeout=20.0) as client:
            q = library.random(rng)
            reply = client.distances("slider_arm", q, [ball])
            expected = library.distances(q, [ball])
            assert [(p.a, p.b, p.distance) for p in reply.pairs] == [
                (p.a, p.b, p.distance) for p in expected
            ]
            with pytest.raises(InvalidInput) as info:  # a ModelError: invalid_request
                client.distances("ghost_arm", q)
            assert "no colliding geoms" in str(info.value)
            body = {"type": "frame", "frame": "tool", "target": {"matrix": library.fk(q).tolist()}}
            with pytest.raises(InvalidInput, match="no colliding geoms"):
                client.step("ghost_arm", q, [body], 0.01, obstacles=[obstacle_to_json(ball)])
            # The robot without geometry is served all the same, its info saying it has none.
            assert client.info("ghost_arm")["collision"] is None
            assert client.info("slider_arm")["collision"]["pairs"] == (
                library.collision_pair_counts()._asdict()
            )
            assert client.step("ghost_arm", q, [body], 0.01).collision is None
            np.testing.assert_allclose(client.fk("ghost_arm", q), library.fk(q), atol=1e-12)
        assert "ghost_arm: no distances: ModelError" in worker.log_text()
    finally:
        stop_worker(worker)
