"""Analytic binary gate masks from body-mounted pinhole cameras (SPEC §8; paper eqs. distance_to_segment, mask).

Pure JAX; vmaps over environments (and, inside, over cameras). Correct for any convex opening of L corners.
The default rig is SPEC §8's two cameras; ``FORWARD_CAMERA`` is the single-camera ablation (optical axis
along body x). Masks are (H, W * n_cameras), left camera first.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from mjx_gap import math as qm
from mjx_gap.geometry import Gate

WIDTH, HEIGHT = 150, 84
FOCAL = 75.0 / math.tan(math.radians(60.0))  # ≈ 43.30 px, horizontal FOV 120°
LINE_WIDTH = 1.5
NEAR = 1e-3


@dataclasses.dataclass(frozen=True)
class CameraRig:
    """Static camera layout. positions: body-frame offsets (m); yaws: optical-axis yaw from body x (rad)."""

    positions: tuple = ((0.10, 0.042, 0.029), (0.10, -0.042, 0.029))
    yaws: tuple = (math.radians(45.0), math.radians(-45.0))
    width: int = WIDTH
    height: int = HEIGHT
    focal: float = FOCAL
    line_width: float = LINE_WIDTH

    @property
    def n(self) -> int:
        return len(self.yaws)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width * self.n)

    def rotations(self):
        """(n, 3, 3) camera -> body rotations."""
        c = [math.cos(y) for y in self.yaws]
        s = [math.sin(y) for y in self.yaws]
        return jnp.array([[[ci, -si, 0.0], [si, ci, 0.0], [0.0, 0.0, 1.0]] for ci, si in zip(c, s)], jnp.float32)


TWO_CAMERAS = CameraRig()
FORWARD_CAMERA = CameraRig(positions=((0.10, 0.0, 0.029),), yaws=(0.0,))


def points_in_cameras(points_world, pos, quat, rig: CameraRig = TWO_CAMERAS):
    """(L, 3) world points -> (n_cam, L, 3) in each camera frame (x optical axis, y left, z up)."""
    body = (points_world - pos) @ qm.quat_to_rot(quat)  # R^T (p - pos)
    off = jnp.asarray(rig.positions, jnp.float32)
    return (
        jnp.einsum("lj,cjk->clk", body, rig.rotations())[:, :, :]
        - jnp.einsum("cj,cjk->ck", off, rig.rotations())[:, None]
    )


def project(points_cam, rig: CameraRig = TWO_CAMERAS):
    """(..., 3) camera-frame points (x > 0) -> (..., 2) pixel coordinates (u, v)."""
    x = points_cam[..., 0]
    u = 0.5 * rig.width - rig.focal * points_cam[..., 1] / x
    v = 0.5 * rig.height - rig.focal * points_cam[..., 2] / x
    return jnp.stack([u, v], -1)


def corners_in_view(pos, quat, gate: Gate, rig: CameraRig = TWO_CAMERAS):
    """(L,) bool: which of the opening's corners, seen from the drone at pos (3,), quat (4,), lie in front of some
    camera and project inside its image. Where some are out of every view, a single mask shows the gate's pose only
    in part."""
    cams = points_in_cameras(gate.corners_world(), pos, quat, rig)  # (n, L, 3)
    front = cams[..., 0] > NEAR
    uv = project(jnp.where(front[..., None], cams, 1.0), rig)
    inside = front & (uv[..., 0] >= 0) & (uv[..., 0] < rig.width) & (uv[..., 1] >= 0) & (uv[..., 1] < rig.height)
    return jnp.any(inside, 0)


def clip_edges(corners_cam, near: float = NEAR):
    """Cyclic edges of (L, 3) camera-frame corners, endpoints behind x = near slid along the edge onto it.

    Returns a (L, 3), b (L, 3) endpoints and drawn (L,) bool (at least one endpoint in front)."""
    a = corners_cam
    b = jnp.roll(corners_cam, -1, axis=0)
    xa, xb = a[:, 0], b[:, 0]
    drawn = (xa > near) | (xb > near)
    denom = xb - xa
    safe = jnp.where(jnp.abs(denom) > 1e-12, denom, 1.0)
    t = (near - xa) / safe  # parameter of the crossing point along a -> b
    cross = a + t[:, None] * (b - a)
    a2 = jnp.where((xa > near)[:, None], a, cross)
    b2 = jnp.where((xb > near)[:, None], b, cross)
    return a2, b2, drawn


def _mask_one(corners_cam, rig: CameraRig):
    a, b, drawn = clip_edges(corners_cam)
    pa, pb = project(a, rig), project(b, rig)  # (L, 2)
    u = jnp.arange(rig.width, dtype=jnp.float32) + 0.5
    v = jnp.arange(rig.height, dtype=jnp.float32) + 0.5
    pix = jnp.stack(jnp.meshgrid(u, v), -1)  # (H, W, 2): [..., 0] = u (column), [..., 1] = v (row)
    d = pb - pa
    dd = jnp.sum(d * d, -1)
    rel = pix[:, :, None, :] - pa  # (H, W, L, 2)
    s = jnp.clip(jnp.sum(rel * d, -1) / jnp.where(dd > 1e-12, dd, 1.0), 0.0, 1.0)
    diff = rel - s[..., None] * d
    d2 = jnp.sum(diff * diff, -1)
    d2 = jnp.where(drawn, d2, jnp.inf)
    return jnp.min(d2, -1) < (0.5 * rig.line_width) ** 2


def render_masks(pos, quat, gate: Gate, rig: CameraRig = TWO_CAMERAS):
    """Binary gate-opening mask seen from the drone at pos (3,), quat (4,): (84, 150 * n_cameras) bool."""
    if jnp.shape(pos) != (3,) or jnp.shape(quat) != (4,):
        raise ValueError(f"render_masks takes one pose: pos (3,), quat (4,); got {jnp.shape(pos)}, {jnp.shape(quat)}")
    cams = points_in_cameras(gate.corners_world(), pos, quat, rig)
    masks = jax.vmap(lambda c: _mask_one(c, rig))(cams)  # (n, H, W)
    return jnp.concatenate(list(masks), axis=1)


MOMENTS_PER_CAMERA = 14


def mask_moments(mask, rig: CameraRig = TWO_CAMERAS):
    """Fixed image features of masks (..., H, W * n) -> (..., 14 * n), 14 per camera view, left camera first (n
    from the mask's width: ``rig`` gives the size of one view).

    Pixel (row r, column c) sits at x = (c + 0.5 - W/2) / (W/2), y = (r + 0.5 - H/2) / (H/2) (so x, y in (-1, 1),
    y downwards as the rows). Per view: the fraction of pixels set; the centroid (x, y) of the set pixels; their
    central second moments (xx, xy, yy); their bounding box (x min, x max, y min, y max); whether they touch the
    left, right, top and bottom border (1.0 or 0.0). All 14 are zero for an empty view.

    Exact functions of the mask (no learning, no gradient to the pose): the outline's position, size and tilt in
    each image, read without error where a learned encoder must find them (docs/DESIGN.md, "Mask moments")."""
    h, w = rig.height, rig.width
    if len(jnp.shape(mask)) < 2 or jnp.shape(mask)[-2] != h or jnp.shape(mask)[-1] % w or not jnp.shape(mask)[-1]:
        raise ValueError(f"mask_moments takes masks of shape (..., {h}, {w} * cameras); got {jnp.shape(mask)}")
    cams = jnp.shape(mask)[-1] // w
    ys = (jnp.arange(h, dtype=jnp.float32) + 0.5 - 0.5 * h) / (0.5 * h)
    xs = (jnp.arange(w, dtype=jnp.float32) + 0.5 - 0.5 * w) / (0.5 * w)
    views = jnp.stack(jnp.split(jnp.asarray(mask).astype(jnp.float32), cams, axis=-1), -3)  # (..., n, H, W)
    n = views.sum((-2, -1))
    safe = jnp.maximum(n, 1.0)
    col, row = views.sum(-2), views.sum(-1)  # (..., n, W), (..., n, H): pixels per column and per row
    cx, cy = (col * xs).sum(-1) / safe, (row * ys).sum(-1) / safe
    dx, dy = xs - cx[..., None], ys - cy[..., None]
    cxx, cyy = (col * dx**2).sum(-1) / safe, (row * dy**2).sum(-1) / safe
    cxy = jnp.einsum("...hw,...h,...w->...", views, dy, dx) / safe
    on_c, on_r = col > 0, row > 0
    feats = jnp.stack(
        [
            n / (h * w),
            cx,
            cy,
            cxx,
            cxy,
            cyy,
            jnp.where(on_c, xs, 2.0).min(-1),
            jnp.where(on_c, xs, -2.0).max(-1),
            jnp.where(on_r, ys, 2.0).min(-1),
            jnp.where(on_r, ys, -2.0).max(-1),
            views[..., :, 0].max(-1),
            views[..., :, -1].max(-1),
            views[..., 0, :].max(-1),
            views[..., -1, :].max(-1),
        ],
        -1,
    )  # (..., n, 14)
    feats = jnp.where((n > 0)[..., None], feats, 0.0)
    return feats.reshape(feats.shape[:-2] + (MOMENTS_PER_CAMERA * cams,))
