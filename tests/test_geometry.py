import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.geometry import SHAPES, Gate, box_gate_collision, box_gate_separation, obb_corners, point_in_opening
from mjx_gap.tools.crosscheck import crosscheck

I = jnp.array([1.0, 0.0, 0.0, 0.0])


def test_rectangle_corners_ccw_seen_along_x():
    g = Gate.rectangle(jnp.zeros(3), 0.0, 0.0)
    c = np.asarray(g.corners_world())
    np.testing.assert_allclose(np.abs(c[:, 1:]), [[0.24, 0.125]] * 4)
    # seen along +x the picture's right is -y: CCW in (-y, z) means positive signed area there
    a = -c[:, 1]
    b = c[:, 2]
    assert 0.5 * np.sum(a * np.roll(b, -1) - np.roll(a, -1) * b) > 0


def test_rotated_gate_corners():
    g = Gate.rectangle(jnp.array([1.0, 2.0, 3.0]), np.pi / 2, 0.0)  # rolled 90°: width along world z
    c = np.asarray(g.corners_world())
    np.testing.assert_allclose(np.abs(c[:, 2] - 3.0), [0.24] * 4, atol=1e-6)
    np.testing.assert_allclose(np.abs(c[:, 1] - 2.0), [0.125] * 4, atol=1e-6)


def test_known_clearances():
    g = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    sep = lambda p: float(box_gate_separation(jnp.array(p), I, g))  # noqa: E731
    assert sep([0.0, 0.0, 1.4]) == pytest.approx(0.06, abs=1e-6)  # aligned lateral clearance (SPEC §3)
    assert sep([0.0, 0.2, 1.4]) == pytest.approx(-0.14, abs=1e-6)
    assert sep([-1.0, 0.0, 1.4]) == pytest.approx(1.0 - 0.18 - 0.025, abs=1e-6)
    assert not box_gate_collision(jnp.array([0.0, 0.06, 1.4]) - 1e-4, I, g)
    assert box_gate_collision(jnp.array([0.0, 0.061, 1.4]), I, g)


def test_roll_tolerance():
    """SPEC §3: rolled by α relative to the gate, the box fits while 0.36 sin α + 0.12 cos α ≤ 0.25."""
    g = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    from mjx_gap.math import euler_quat

    fits = lambda deg: (
        not bool(box_gate_collision(jnp.array([0.0, 0.0, 1.4]), euler_quat(np.deg2rad(deg), 0.0, 0.0), g))
    )  # noqa: E731
    assert fits(22.0) and not fits(23.5)


def test_point_in_opening_all_shapes():
    for name in SHAPES:
        g = Gate.shape(name, jnp.zeros(3), 0.0, 0.0)
        assert bool(point_in_opening(jnp.zeros(2), g)), name
        assert not bool(point_in_opening(jnp.array([0.0, 0.5]), g)), name


def test_obb_corners():
    c = np.asarray(obb_corners(jnp.array([1.0, 0.0, 0.0]), I))
    assert c.shape == (8, 3)
    np.testing.assert_allclose(c.max(0), [1.18, 0.18, 0.06], atol=1e-6)


def test_unknown_shape():
    with pytest.raises(ValueError, match="unknown gate shape"):
        Gate.shape("hexagon", jnp.zeros(3), 0.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        Gate.rectangle(jnp.zeros(2), 0.0, 0.0)


def test_vmappable_gates():
    gates = jax.vmap(Gate.rectangle)(jnp.zeros((5, 3)), jnp.linspace(-1, 1, 5), jnp.zeros(5))
    assert jax.vmap(Gate.corners_world)(gates).shape == (5, 4, 3)


@pytest.mark.slow
def test_analytic_matches_mjx_contacts():
    """SPEC §9: on 2,000 poses (half within 5 mm of touching) no disagreement outside a 1 mm band."""
    res = crosscheck(2000, "rectangle", seed=1, band=1e-3)
    assert res.disagree_outside_band == 0, res.table()
    assert 200 < res.analytic_collisions < 1800  # both outcomes well represented


@pytest.mark.parametrize("shape", ["rectangle", "ellipse", "trapezoid", "triangle"])
def test_frame_lies_outside_the_opening(shape):
    """Every shape's frame surrounds its opening: a level drone at the opening centre is clear, a small box at
    the middle of every bar (half a bar width outside each edge) touches the frame."""
    import numpy as np

    from mjx_gap.geometry import BAR_WIDTH, _opening_yz

    gate = Gate.shape(shape, jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    level = jnp.array([1.0, 0.0, 0.0, 0.0])
    assert not bool(box_gate_collision(gate.center, level, gate))
    c = _opening_yz(shape)
    centroid = c.mean(0)
    for i in range(len(c)):
        mid = 0.5 * (c[i] + c[(i + 1) % len(c)])
        edge = c[(i + 1) % len(c)] - c[i]
        normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
        normal = normal if np.dot(normal, mid - centroid) > 0 else -normal
        p = mid + 0.5 * BAR_WIDTH * normal
        pos = gate.center + jnp.array([0.0, p[0], p[1]], jnp.float32)
        assert bool(box_gate_collision(pos, level, gate, half=(0.01, 0.01, 0.01))), (shape, i)


def test_rectangle_bars_separation_matches_the_general_test():
    """The rectangle's shared-axes box-box test equals the general prism test on 5,000 random poses about a rolled,
    yawed gate (any attitude), to float precision."""
    from mjx_gap import math as qm
    from mjx_gap.geometry import DRONE_HALF, _piece_separation, box_gate_separation

    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.5, 0.2)
    kp, kq = jax.random.split(jax.random.PRNGKey(0))
    pos = gate.center + jax.random.uniform(kp, (5000, 3), minval=-0.5, maxval=0.5) @ gate.rot().T
    ang = jax.random.uniform(kq, (5000, 3), minval=-3.0, maxval=3.0)
    quat = jax.vmap(qm.euler_quat)(ang[:, 0], ang[:, 1], ang[:, 2])

    def general(p, q):
        r = qm.quat_to_rot(q)
        seps = jax.vmap(lambda v, y: _piece_separation(p, r, DRONE_HALF, v, y, gate.rot()))(
            gate.piece_vertices_world(), gate.pieces_yz
        )
        return jnp.min(seps)

    a = np.asarray(jax.jit(jax.vmap(general))(pos, quat))
    b = np.asarray(jax.jit(jax.vmap(lambda p, q: box_gate_separation(p, q, gate)))(pos, quat))
    assert np.abs(a - b).max() < 1e-5 and 0.1 < (a < 0).mean() < 0.9
