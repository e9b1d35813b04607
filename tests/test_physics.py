import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_gap import math as qm
from mjx_gap.geometry import Gate
from mjx_gap.physics import QuadState, align, build_model, full_step, surrogate_step

GATE = Gate.rectangle(jnp.array([5.0, 0.0, 1.4]), 0.0, 0.0)  # far away: no collisions here


def rollout(params, backend, actions, s0):
    step = jax.jit(lambda s, a: full_step(params, s, a, GATE, backend=backend))
    s, traj = s0, []
    for a in actions:
        s, _ = step(s, a)
        traj.append(s)
    return traj


@pytest.mark.slow
def test_mjx_matches_pure_jax_over_1s(params):
    """1 s open loop. The two integrators differ only in the position update: the paper's
    p += v dt + ½ a dt² against MJX's semi-implicit p += (v + a dt) dt, i.e. by ½ a dt_p² per substep,
    so |Δp| ≤ ½ max|a| dt_p t (5.4 mm for |a| ≤ 10.8 m/s² over 1 s); velocities and attitudes agree to
    float32 round-off. The bound below adds 0.5 mm for the exponential-map vs first-order quaternion
    update and float32 accumulation."""
    rng = np.random.default_rng(0)
    s0 = QuadState.at_rest(jnp.array([0.0, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), params)
    hover = params.hover_action
    actions = [
        jnp.asarray(hover + np.r_[0.1 * rng.uniform(-1, 1), 0.3 * rng.uniform(-1, 1, 3)], jnp.float32)
        for _ in range(100)
    ]
    tm = rollout(params, "mjx", actions, s0)
    tj = rollout(params, "jax", actions, s0)
    a_max = max(float(a[0] + 1) * 0.5 * params.thrust_max for a in actions) / params.mass + 9.81
    for k, (m, j) in enumerate(zip(tm, tj)):
        t = 0.01 * (k + 1)
        dp = float(jnp.linalg.norm(m.pos - j.pos))
        assert dp <= 0.5 * a_max * 1e-3 * t + 5e-4, (k, dp)
        assert float(jnp.linalg.norm(m.vel - j.vel)) < 2e-3 * max(1.0, t * 10)
        assert float(jnp.abs(qm.quat_mul(m.quat, qm.quat_conj(j.quat))[1:]).max()) < 1e-4
        np.testing.assert_allclose(m.rate, j.rate, atol=1e-5)
        np.testing.assert_allclose(m.thrust, j.thrust, rtol=1e-6)
    assert float(jnp.linalg.norm(tm[-1].pos - s0.pos)) > 0.1  # it actually moved


def test_free_joint_angular_velocity_is_body_frame():
    """Set qvel[3:6] = ω on a drone yawed by 90° and step C MuJoCo: the attitude follows q ⊗ exp(ω dt)
    (body frame), not exp(ω dt) ⊗ q (world frame)."""
    m = build_model()
    d = mujoco.MjData(m)
    q0 = np.asarray(qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), np.pi / 2))
    d.qpos[3:7] = q0
    w = np.array([1.0, 0.0, 0.0])
    d.qvel[3:6] = w
    for _ in range(100):
        d.qvel[3:6] = w
        mujoco.mj_step(m, d)
    dq = np.asarray(qm.axis_angle_quat(jnp.asarray(w), 0.1))
    body = np.asarray(qm.quat_mul(jnp.asarray(q0), jnp.asarray(dq)))
    world = np.asarray(qm.quat_mul(jnp.asarray(dq), jnp.asarray(q0)))
    np.testing.assert_allclose(d.qpos[3:7], body, atol=1e-6)
    assert np.abs(d.qpos[3:7] - world).max() > 0.05


def test_surrogate_step_hand_values(params):
    s = QuadState.at_rest(jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0, 0.0]), params)
    a = jnp.array([0.0, 0.1, -0.2, 0.3])  # T_ref = 25 N, ω_ref = (1, -2, 3)
    n = surrogate_step(params, s, a)
    az = 25.0 / params.mass - 9.81
    np.testing.assert_allclose(n.vel, [0.0, 0.0, az * 0.01], rtol=1e-5)
    np.testing.assert_allclose(n.pos, [0.0, 0.0, 1.0 + az * 1e-4], rtol=1e-6)  # semi-implicit
    q = np.array([1.0, 0.005, -0.01, 0.015])
    np.testing.assert_allclose(n.quat, q / np.linalg.norm(q), rtol=1e-6)
    np.testing.assert_allclose(n.rate, [1.0, -2.0, 3.0], rtol=1e-6)
    assert float(n.thrust) == pytest.approx(25.0) and np.all(np.asarray(n.rate_dot) == 0)


def test_alignment_value_and_gradient(params):
    s = QuadState.at_rest(jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0, 0.0]), params)
    a0 = jnp.asarray(params.hover_action) + jnp.array([0.1, 0.2, -0.1, 0.05])

    def aligned(a):
        x_full, _ = full_step(params, s, jax.lax.stop_gradient(a), GATE, backend="jax")
        return align(surrogate_step(params, s, a), jax.lax.stop_gradient(x_full))

    x_full, _ = full_step(params, s, a0, GATE, backend="jax")
    x = aligned(a0)
    for f in ("pos", "vel", "quat", "rate_dot", "rate", "thrust"):
        np.testing.assert_array_equal(getattr(x, f), getattr(x_full, f))
    loss = lambda x: jnp.sum(x.pos**2) + jnp.sum(x.vel * jnp.arange(3)) + x.quat[1] + x.thrust  # noqa: E731
    g_al = jax.grad(lambda a: loss(aligned(a)))(a0)
    g_sim = jax.grad(lambda a: loss(surrogate_step(params, s, a)))(a0)
    np.testing.assert_allclose(g_al, g_sim, rtol=1e-5, atol=1e-7)


def test_bad_inputs(params):
    s = QuadState.at_rest(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]), params)
    with pytest.raises(ValueError, match="unit norm"):
        QuadState.at_rest(jnp.zeros(3), jnp.array([1.0, 1.0, 0.0, 0.0]), params)
    with pytest.raises(ValueError, match="shape"):
        full_step(params, s, jnp.zeros(3), GATE)
    with pytest.raises(ValueError, match="finite"):
        full_step(params, s, jnp.array([0.0, jnp.nan, 0.0, 0.0]), GATE)
    with pytest.raises(ValueError, match="backend"):
        full_step(params, s, jnp.zeros(4), GATE, backend="bullet")
    with pytest.raises(ValueError, match="pos"):
        full_step(params, s.replace(pos=jnp.zeros(2)), jnp.zeros(4), GATE)
