"""Mask check picture: the analytic mask drawn over MuJoCo's RGB render from the same camera pose.

    python -m viz.mask_check --out docs/mask_check.png [--seed 0]

Renders the drone's own cameras (cam_left, cam_right: the SPEC §8 rig in the MJCF) with mujoco.Renderer at
150 x 84 and paints the analytic mask's pixels red on top, left view first, upscaled 4x.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def mask_over_render(pos, quat, gate, scale: int = 4):
    """(84*scale, 300*scale, 3) uint8: MuJoCo RGB of both cameras with the analytic mask in red."""
    import mujoco

    from mjx_gap.physics import build_model
    from mjx_gap.render import render_masks

    m = build_model(shape=gate.name)
    d = mujoco.MjData(m)
    d.qpos[:3], d.qpos[3:7] = np.asarray(pos), np.asarray(quat)
    d.mocap_pos[0], d.mocap_quat[0] = np.asarray(gate.center), np.asarray(gate.quat)
    d.mocap_pos[1] = np.asarray(gate.center) + 100.0  # goal marker out of view
    mujoco.mj_forward(m, d)
    r = mujoco.Renderer(m, 84, 150)
    try:
        views = []
        for cam in ("cam_left", "cam_right"):
            r.update_scene(d, camera=cam)
            views.append(r.render())
    finally:
        r.close()
    rgb = np.concatenate(views, axis=1).copy()
    mask = np.asarray(render_masks(pos, quat, gate))
    rgb[mask] = (255, 0, 0)
    return np.kron(rgb, np.ones((scale, scale, 1), np.uint8))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="mask_check.png")
    ap.add_argument("--roll-deg", type=float, default=30.0)
    a = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import jax.numpy as jnp
    from PIL import Image

    from mjx_gap import math as qm
    from mjx_gap.geometry import Gate

    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), np.radians(a.roll_deg), np.radians(5.0))
    pos = jnp.array([-1.2, 0.1, 1.35])
    quat = qm.euler_quat(0.1, 0.05, 0.08)
    Image.fromarray(mask_over_render(pos, quat, gate)).save(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
