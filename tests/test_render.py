import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_gap import math as qm
from mjx_gap.geometry import SHAPES, Gate
from mjx_gap.physics import build_model
from mjx_gap.render import (
    FOCAL,
    FORWARD_CAMERA,
    TWO_CAMERAS,
    corners_in_view,
    mask_moments,
    points_in_cameras,
    project,
    render_masks,
)


def reference_mask(pos, quat, gate, rig=TWO_CAMERAS, samples=400):
    """Brute force in float64 NumPy: per camera, corners to the camera frame, slide endpoints behind
    x = 0.001 onto it, project, sample every drawn edge densely and take the nearest sample per pixel.
    Returns the mask and each pixel's distance² so the comparison can skip pixels on the threshold."""
    r = np.asarray(qm.quat_to_rot(jnp.asarray(quat)), np.float64)
    corners = np.asarray(gate.corners_world(), np.float64)
    body = (corners - np.asarray(pos, np.float64)) @ r
    out_m, out_d = [], []
    for off, yaw in zip(rig.positions, rig.yaws):
        rc = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        cam = (body - np.asarray(off)) @ rc
        pix_u, pix_v = np.meshgrid(np.arange(rig.width) + 0.5, np.arange(rig.height) + 0.5)
        best = np.full(pix_u.shape, np.inf)
        n = len(cam)
        for i in range(n):
            a, b = cam[i].copy(), cam[(i + 1) % n].copy()
            if a[0] <= 1e-3 and b[0] <= 1e-3:
                continue
            if a[0] <= 1e-3:
                a = a + (1e-3 - a[0]) / (b[0] - a[0]) * (b - a)
            if b[0] <= 1e-3:
                b = b + (1e-3 - b[0]) / (a[0] - b[0]) * (a - b)
            pa = np.array([75 - FOCAL * a[1] / a[0], 42 - FOCAL * a[2] / a[0]]) if rig.width == 150 else None
            pb = np.array([75 - FOCAL * b[1] / b[0], 42 - FOCAL * b[2] / b[0]])
            # keep the part of the segment within 2 px of the image (Liang-Barsky), sample it every 0.01 px
            t0, t1, dd = 0.0, 1.0, pb - pa
            for k, hi in ((0, rig.width), (1, rig.height)):
                for p_, q_ in ((-dd[k], pa[k] + 2.0), (dd[k], hi + 2.0 - pa[k])):
                    if abs(p_) < 1e-12:
                        if q_ < 0:
                            t0, t1 = 1.0, 0.0
                    elif p_ < 0:
                        t0 = max(t0, q_ / p_)
                    else:
                        t1 = min(t1, q_ / p_)
            if t0 > t1:
                continue
            length = np.linalg.norm(dd) * (t1 - t0)
            s = np.linspace(t0, t1, max(samples, int(length * 100)))[:, None]
            pts = pa + s * dd  # samples of the visible projected segment
            d2 = (pix_u[..., None] - pts[:, 0]) ** 2 + (pix_v[..., None] - pts[:, 1]) ** 2
            best = np.minimum(best, d2.min(-1))
        out_d.append(best)
        out_m.append(best < 0.75**2)
    return np.concatenate(out_m, 1), np.concatenate(out_d, 1)


def random_view(rng, shape="rectangle"):
    gate = Gate.shape(shape, jnp.array([0.0, 0.0, 1.4]), rng.uniform(-1.5, 1.5), rng.uniform(-0.3, 0.3))
    local = np.array([rng.uniform(-2.5, 0.05), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
    pos = np.asarray(gate.center) + np.asarray(gate.rot()) @ local
    quat = qm.quat_mul(gate.quat, qm.euler_quat(*rng.uniform(-0.5, 0.5, 3)))
    return jnp.asarray(pos, jnp.float32), quat, gate


@pytest.mark.parametrize("shape", SHAPES)
def test_mask_matches_bruteforce(shape):
    rng = np.random.default_rng(SHAPES.index(shape))
    for _ in range(4):
        pos, quat, gate = random_view(rng, shape)
        m = np.asarray(render_masks(pos, quat, gate))
        ref, d2 = reference_mask(pos, quat, gate)
        assert m.shape == (84, 300) and m.dtype == bool
        # sampling the segment overestimates the distance by < (segment length / samples): skip the few
        # pixels whose reference distance sits within that of the threshold
        differ = (m != ref) & (np.abs(np.sqrt(d2) - 0.75) > 0.02)
        assert differ.sum() == 0, (shape, differ.sum())


def test_corners_in_view_agree_with_the_masks():
    """A corner reported in view has a drawn pixel at its projection in some camera; one reported out of view
    projects outside every image or lies behind every camera (float64 NumPy, as in reference_mask)."""
    rng, seen, missed = np.random.default_rng(7), 0, 0
    for _ in range(24):
        pos, quat, gate = random_view(rng)
        quat = qm.quat_mul(quat, qm.euler_quat(*rng.uniform(-0.9, 0.9, 3)))  # often past the edge of the view
        flags = np.asarray(corners_in_view(pos, quat, gate))
        m = np.asarray(render_masks(pos, quat, gate))
        r = np.asarray(qm.quat_to_rot(quat), np.float64)
        body = (np.asarray(gate.corners_world(), np.float64) - np.asarray(pos, np.float64)) @ r
        for i, flag in enumerate(flags):
            hits = []
            for c, (off, yaw) in enumerate(zip(TWO_CAMERAS.positions, TWO_CAMERAS.yaws)):
                rc = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
                x, y, z = (body[i] - np.asarray(off)) @ rc
                u, v = 75 - FOCAL * y / x, 42 - FOCAL * z / x
                if x > 1e-3 and 0 <= u < 150 and 0 <= v < 84:
                    iu, iv = int(u), int(v)
                    hits.append(m[max(iv - 1, 0) : iv + 2, c * 150 + max(iu - 1, 0) : c * 150 + iu + 2].any())
            assert flag == bool(hits) and (not flag or any(hits))
            seen, missed = seen + flag, missed + (not flag)
    assert seen > 10 and missed > 10  # both cases exercised


def reference_moments(mask, width=150):
    """mask_moments by plain loops over every pixel of every view, in float64."""
    out = []
    for c in range(mask.shape[1] // width):
        view = mask[:, c * width : (c + 1) * width]
        h, w = view.shape
        pts = [
            ((j + 0.5 - w / 2) / (w / 2), (i + 0.5 - h / 2) / (h / 2)) for i in range(h) for j in range(w) if view[i, j]
        ]
        if not pts:
            out += [0.0] * 14
            continue
        x, y = np.array(pts).T
        cx, cy = x.mean(), y.mean()
        out += [
            len(pts) / (h * w),
            cx,
            cy,
            np.mean((x - cx) ** 2),
            np.mean((x - cx) * (y - cy)),
            np.mean((y - cy) ** 2),
            x.min(),
            x.max(),
            y.min(),
            y.max(),
            float(view[:, 0].any()),
            float(view[:, -1].any()),
            float(view[0].any()),
            float(view[-1].any()),
        ]
    return np.array(out)


def test_mask_moments_match_loops_and_the_projected_opening():
    """mask_moments against plain loops on rendered masks (views with the gate partly out of the image and empty
    ones included) and on a hand-made one; where every corner is in view, the outline's bounding box is the projected
    opening's, widened by at most the line's half width (0.75 px), and its centroid lies inside that box."""
    rng, full, cut, empty = np.random.default_rng(3), 0, 0, 0
    for _ in range(12):
        pos, quat, gate = random_view(rng)
        quat = qm.quat_mul(quat, qm.euler_quat(*rng.uniform(-0.9, 0.9, 3)))
        m = np.asarray(render_masks(pos, quat, gate))
        f = np.asarray(mask_moments(m))
        np.testing.assert_allclose(f, reference_moments(m), atol=2e-5)
        uv = np.asarray(project(points_in_cameras(gate.corners_world(), pos, quat)))  # (2, 4, 2)
        for c in range(2):
            view = f[14 * c : 14 * (c + 1)]
            empty += view[0] == 0
            if not np.asarray(corners_in_view(pos, quat, gate)).all():
                cut += view[0] > 0
                continue
            inside = (uv[c, :, 0] >= 0) & (uv[c, :, 0] < 150) & (uv[c, :, 1] >= 0) & (uv[c, :, 1] < 84)
            if not inside.all() or view[10:].any():  # this view shows only part of the opening
                continue
            lo, hi = (uv[c].min(0) - [75, 42]) / [75, 42], (uv[c].max(0) - [75, 42]) / [75, 42]
            tol = np.array([0.75 + 0.5, 0.75 + 0.5]) / [75, 42]  # half the line and half a pixel (pixel centres)
            np.testing.assert_array_less(
                [lo[0] - tol[0], hi[0] - tol[0], lo[1] - tol[1], hi[1] - tol[1]], view[[6, 7, 8, 9]] + 1e-6
            )
            np.testing.assert_array_less(
                view[[6, 7, 8, 9]] - 1e-6, [lo[0] + tol[0], hi[0] + tol[0], lo[1] + tol[1], hi[1] + tol[1]]
            )
            assert lo[0] <= view[1] <= hi[0] and lo[1] <= view[2] <= hi[1]
            full += 1
    assert full >= 2 and cut >= 2 and empty >= 1  # every case exercised
    hand = np.zeros((84, 300), bool)
    hand[10, 20] = hand[0, 160:170] = True  # one pixel in the left view; ten on the right view's top row
    np.testing.assert_allclose(
        np.asarray(mask_moments(hand))[[1, 2, 3, 14 + 1, 14 + 3, 14 + 12]],
        [(20.5 - 75) / 75, (10.5 - 42) / 42, 0.0, (15 - 75) / 75, np.mean(((np.arange(10) - 4.5) / 75) ** 2), 1.0],
        atol=1e-6,
    )
    assert mask_moments(np.stack([hand, hand])).shape == (2, 28) and mask_moments(hand[:, :150]).shape == (14,)
    with pytest.raises(ValueError, match="mask_moments takes"):
        mask_moments(hand[:, :100])


def test_mask_nonempty_in_front_and_edges_behind():
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    ahead = render_masks(jnp.array([-1.5, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), gate)
    assert int(ahead.sum()) > 100
    behind = render_masks(jnp.array([1.5, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), gate)
    assert int(behind.sum()) == 0  # every corner behind both cameras: nothing drawn


def test_single_forward_camera_and_vmap():
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.2, 0.0)
    pos = jnp.tile(jnp.array([-1.0, 0.0, 1.4]), (3, 1))
    quat = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (3, 1))
    m = jax.vmap(lambda p, q: render_masks(p, q, gate, FORWARD_CAMERA))(pos, quat)
    assert m.shape == (3, 84, 150) and int(m[0].sum()) > 100
    with pytest.raises(ValueError, match="one pose"):
        render_masks(pos, quat, gate)


def test_projection_matches_mujoco_cameras():
    """Project the gate corners with MuJoCo's own camera poses and fovy (cam_xpos, cam_xmat) and compare
    with the analytic renderer's projection: MuJoCo cameras look along -z with x right, y up."""
    m = build_model()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    for _ in range(5):
        pos, quat, gate = random_view(rng)
        pos = pos.at[0].set(float(gate.center[0]) - 1.5)
        d.qpos[:3], d.qpos[3:7] = np.asarray(pos), np.asarray(quat)
        d.mocap_pos[0], d.mocap_quat[0] = np.asarray(gate.center), np.asarray(gate.quat)
        mujoco.mj_forward(m, d)
        ours = np.asarray(project(points_in_cameras(gate.corners_world(), pos, quat)))  # (2, 4, 2)
        for ci, name in enumerate(("cam_left", "cam_right")):
            cid = m.camera(name).id
            xpos, xmat = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
            f = 0.5 * m.cam_resolution[cid][1] / np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
            pc = (np.asarray(gate.corners_world()) - xpos) @ xmat
            front = pc[:, 2] < -1e-3
            u = 0.5 * m.cam_resolution[cid][0] + f * pc[:, 0] / -pc[:, 2]
            v = 0.5 * m.cam_resolution[cid][1] - f * pc[:, 1] / -pc[:, 2]
            np.testing.assert_allclose(np.stack([u, v], -1)[front], ours[ci][front], atol=0.02)
