"""Gate geometry, the drone's oriented bounding box and the analytic collision test (SPEC §3, §9).

A gate opening is a convex polygon of L corners in the gate's y-z plane (counter-clockwise seen along
+x_g, i.e. clockwise in (y, z) coordinates). The frame is a union of P convex prisms: each a polygon of V
corners in (y, z), extruded over x_g ∈ [-t, t]. The rectangle uses the SPEC's four bars (boxes); other
shapes use one quadrilateral piece per opening edge (inner edge, mitred outer edge).

`box_gate_collision` is the separating-axis test between the drone OBB and each piece; `box_gate_separation`
returns the signed separation along the best axis (> 0 apart, < 0 overlapping), which the cross-check uses
to say how far from touching a pose is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_gap import math as qm

# SPEC §3
DRONE_HALF = (0.18, 0.18, 0.06)
OPENING_HALF_W = 0.24
OPENING_HALF_H = 0.125
BAR_WIDTH = 0.10
HALF_THICKNESS = 0.025
SHAPES = ("rectangle", "ellipse", "trapezoid", "triangle")


def _opening_yz(name: str) -> np.ndarray:
    """(L, 2) opening corners in gate (y, z), clockwise in (y, z) (= CCW seen along +x_g)."""
    if name == "rectangle":
        w, h = OPENING_HALF_W, OPENING_HALF_H
        pts = [(w, h), (w, -h), (-w, -h), (-w, h)]
    elif name == "ellipse":
        # area pi*a*b = 0.12 m^2 (the rectangle's) with the rectangle's aspect ratio
        s = np.sqrt(0.12 / (np.pi * OPENING_HALF_W * OPENING_HALF_H))
        a, b = OPENING_HALF_W * s, OPENING_HALF_H * s
        t = -np.arange(32) * 2 * np.pi / 32  # decreasing angle: clockwise in (y, z)
        pts = list(zip(a * np.cos(t), b * np.sin(t)))
    elif name == "trapezoid":
        # bottom 0.60, top 0.36, height 0.25 -> area 0.12 m^2
        pts = [(0.18, 0.125), (0.30, -0.125), (-0.30, -0.125), (-0.18, 0.125)]
    elif name == "triangle":
        # base 0.80, height 0.30 -> area 0.12 m^2; centroid at the origin
        pts = [(0.0, 0.2), (0.4, -0.1), (-0.4, -0.1)]
    else:
        raise ValueError(f"unknown gate shape {name!r}; expected one of {SHAPES}")
    return np.asarray(pts, np.float64)


def _frame_pieces_yz(name: str, corners: np.ndarray) -> np.ndarray:
    """(P, V, 2) convex frame pieces in gate (y, z)."""
    if name == "rectangle":
        w, h, b = OPENING_HALF_W, OPENING_HALF_H, BAR_WIDTH
        W = w + b

        def box(y0, y1, z0, z1):
            return [(y1, z1), (y1, z0), (y0, z0), (y0, z1)]

        return np.asarray(
            [box(-W, W, h, h + b), box(-W, W, -h - b, -h), box(w, W, -h, h), box(-W, -w, -h, h)], np.float64
        )
    # one mitred quadrilateral per edge: offset every edge line outward by BAR_WIDTH, intersect neighbours
    n = len(corners)
    area2 = sum(corners[i, 0] * corners[(i + 1) % n, 1] - corners[(i + 1) % n, 0] * corners[i, 1] for i in range(n))
    orient = np.sign(area2)  # -1 for clockwise in (y, z)
    outward = []
    for i in range(n):
        e = corners[(i + 1) % n] - corners[i]
        nrm = orient * np.array([e[1], -e[0]])  # (e_z, -e_y) points out of a counter-clockwise (y, z) polygon
        outward.append(nrm / np.linalg.norm(nrm))
    outer = []
    for i in range(n):
        n0, n1 = outward[i - 1], outward[i]
        # corner i is shared by edge i-1 and edge i; the mitre point satisfies x.n0 = c.n0 + b, x.n1 = c.n1 + b
        A = np.stack([n0, n1])
        rhs = A @ corners[i] + BAR_WIDTH
        outer.append(np.linalg.solve(A, rhs))
    outer = np.asarray(outer)
    return np.asarray([[corners[i], corners[(i + 1) % n], outer[(i + 1) % n], outer[i]] for i in range(n)])


@struct.dataclass
class Gate:
    """A gate: pose plus opening and frame geometry in the gate frame. Vmappable pytree.

    center: (3,) opening centre in world; quat: (4,) gate -> world, wxyz;
    corners_yz: (L, 2) opening corners; pieces_yz: (P, V, 2) frame prisms; half_thickness: static.
    """

    center: jax.Array
    quat: jax.Array
    corners_yz: jax.Array
    pieces_yz: jax.Array
    half_thickness: float = struct.field(pytree_node=False, default=HALF_THICKNESS)
    name: str = struct.field(pytree_node=False, default="rectangle")

    @classmethod
    def shape(cls, name: str, center, roll, yaw) -> Gate:
        """Gate of shape ``name`` at ``center`` (3,), yaw ψ about world z then roll φ about gate x [rad]."""
        corners = _opening_yz(name)
        pieces = _frame_pieces_yz(name, corners)
        center = jnp.asarray(center, jnp.float32)
        if center.shape != (3,):
            raise ValueError(f"gate center must have shape (3,), got {center.shape}")
        quat = qm.euler_quat(jnp.asarray(roll, jnp.float32), 0.0, jnp.asarray(yaw, jnp.float32))
        return cls(center, quat, jnp.asarray(corners, jnp.float32), jnp.asarray(pieces, jnp.float32), name=name)

    @classmethod
    def rectangle(cls, center, roll, yaw) -> Gate:
        return cls.shape("rectangle", center, roll, yaw)

    def rot(self):
        """(3, 3) gate -> world rotation."""
        return qm.quat_to_rot(self.quat)

    def corners_local(self):
        """(L, 3) opening corners in the gate frame (x = 0)."""
        c = self.corners_yz
        return jnp.concatenate([jnp.zeros_like(c[..., :1]), c], axis=-1)

    def corners_world(self):
        """(L, 3) opening corners in world, counter-clockwise seen along +x_g."""
        return self.center + self.corners_local() @ self.rot().T

    def to_gate_frame(self, p):
        """World point(s) (..., 3) -> gate frame."""
        return (p - self.center) @ self.rot()

    def piece_vertices_world(self):
        """(P, 2V, 3) vertices of every frame prism, in world."""
        p = self.pieces_yz
        t = self.half_thickness
        front = jnp.concatenate([jnp.full(p.shape[:-1] + (1,), -t), p], -1)
        back = jnp.concatenate([jnp.full(p.shape[:-1] + (1,), t), p], -1)
        v = jnp.concatenate([front, back], axis=-2)
        return self.center + v @ self.rot().T


def obb_corners(pos, quat, half=DRONE_HALF):
    """(8, 3) world corners of the drone box. pos (3,), quat (4,)."""
    signs = jnp.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], jnp.float32)
    return pos + (signs * jnp.asarray(half, jnp.float32)) @ qm.quat_to_rot(quat).T


def point_in_opening(p_gate_yz, gate: Gate):
    """Whether (2,) gate-plane point (y, z) lies inside the convex opening (boundary counts as outside)."""
    a = gate.corners_yz
    b = jnp.roll(a, -1, axis=0)
    e = b - a
    d = p_gate_yz - a
    cross = e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0]
    area2 = jnp.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])
    return jnp.all(cross * jnp.sign(area2) > 0)


def _piece_separation(box_c, box_r, half, verts_w, piece_yz, gate_r):
    """Signed SAT separation between the box and one prism (> 0: separated by at least that)."""
    gx = gate_r[:, 0]
    e2 = jnp.roll(piece_yz, -1, axis=0) - piece_yz  # (V, 2) in-plane edges
    edges_w = e2[:, 0:1] * gate_r[:, 1] + e2[:, 1:2] * gate_r[:, 2]  # (V, 3)
    normals_w = jnp.cross(edges_w, gx)  # in-plane face normals (up to sign)
    prism_dirs = jnp.concatenate([gx[None], edges_w], 0)  # (V+1, 3)
    box_axes = box_r.T  # rows = box axes in world
    crosses = jnp.cross(box_axes[:, None, :], prism_dirs[None, :, :]).reshape(-1, 3)
    axes = jnp.concatenate([box_axes, gx[None], normals_w, crosses], 0)
    n2 = jnp.sum(axes * axes, -1)
    valid = n2 > 1e-10
    axes = axes / jnp.sqrt(jnp.where(valid, n2, 1.0))[:, None]
    c = axes @ box_c
    rb = jnp.abs(axes @ box_r) @ jnp.asarray(half, axes.dtype)
    pv = verts_w @ axes.T  # (2V, A)
    sep = jnp.maximum(c - rb - pv.max(0), pv.min(0) - (c + rb))
    return jnp.max(jnp.where(valid, sep, -jnp.inf))


def _bars_separation(pos, box_r, half, gate: Gate, normalise: bool = True):
    """Signed SAT separation between the box and the nearest bar of a rectangular frame: every bar is a box aligned
    with the gate frame, so all four share the 15 box-box axes (3 + 3 face normals, 9 edge crosses), computed once.
    ``normalise=False`` leaves the axes unnormalised: each axis's separation is then scaled by its (positive) length,
    so the sign of the result, all that a collision flag needs, is the same for less work."""
    gate_r = gate.rot()
    c = (pos - gate.center) @ gate_r  # box centre in the gate frame
    a = gate_r.T @ box_r  # (3, 3) columns: the box axes in the gate frame
    eye = jnp.eye(3, dtype=a.dtype)
    crosses = jnp.cross(eye[:, None, :], a.T[None, :, :]).reshape(9, 3)
    axes = jnp.concatenate([eye, a.T, crosses], 0)  # (15, 3)
    n2 = jnp.sum(axes * axes, -1)
    valid = n2 > 1e-10
    if normalise:
        axes = axes / jnp.sqrt(jnp.where(valid, n2, 1.0))[:, None]
    r_box = jnp.abs(axes @ a) @ jnp.asarray(half, a.dtype)  # (15,)
    yz = gate.pieces_yz  # (4, 4, 2) bar corners
    lo, hi = yz.min(1), yz.max(1)
    centres = jnp.concatenate([jnp.zeros((4, 1), a.dtype), 0.5 * (lo + hi)], -1)  # (4, 3)
    extents = jnp.concatenate([jnp.full((4, 1), gate.half_thickness, a.dtype), 0.5 * (hi - lo)], -1)
    sep = jnp.abs((c - centres) @ axes.T) - r_box - extents @ jnp.abs(axes).T  # (4 bars, 15 axes)
    return jnp.min(jnp.max(jnp.where(valid, sep, -jnp.inf), -1))


def box_gate_separation(pos, quat, gate: Gate, half=DRONE_HALF):
    """Signed SAT separation between the drone OBB and the nearest frame piece [m] (< 0: overlap)."""
    pos = jnp.asarray(pos, jnp.float32)
    quat = jnp.asarray(quat, jnp.float32)
    box_r = qm.quat_to_rot(quat)
    if gate.name == "rectangle":
        return _bars_separation(pos, box_r, half, gate)
    gate_r = gate.rot()
    verts = gate.piece_vertices_world()
    seps = jax.vmap(lambda v, p: _piece_separation(pos, box_r, half, v, p, gate_r))(verts, gate.pieces_yz)
    return jnp.min(seps)


def box_gate_collision(pos, quat, gate: Gate, half=DRONE_HALF):
    """Analytic OBB-vs-frame test by the separating-axis theorem. pos (3,), quat (4,) wxyz -> bool ()."""
    if gate.name == "rectangle":
        pos = jnp.asarray(pos, jnp.float32)
        box_r = qm.quat_to_rot(jnp.asarray(quat, jnp.float32))
        return _bars_separation(pos, box_r, half, gate, normalise=False) < 0.0
    return box_gate_separation(pos, quat, gate, half) < 0.0
