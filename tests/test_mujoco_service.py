"""An MJCF model served by ``qpik serve --robot PATH.xml:TIP``, over real zenoh."""

from __future__ import annotations

import numpy as np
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
