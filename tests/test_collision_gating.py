"""Collision work only near the gate: the batched broad phase must give exactly the ungated flags."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap import math as qm
from mjx_gap.config import make_config, replace
from mjx_gap.env import EnvConfig, GapEnv, VecEnv
from mjx_gap.geometry import DRONE_HALF, HALF_THICKNESS, Gate
from mjx_gap.physics import (
    QuadState,
    batch_collisions,
    collision_at_poses,
    full_step,
    full_step_poses,
    gate_bound_radius,
)
from mjx_gap.plant import PlantParams


def _near_gate_states(key, n, gate):
    """n drones within ±0.4 m of the opening, random attitude and velocity (about half collide in a step)."""
    kp, kq, kv = jax.random.split(key, 3)
    local = jax.random.uniform(kp, (n, 3), minval=jnp.array([-0.3, -0.4, -0.3]), maxval=jnp.array([0.3, 0.4, 0.3]))
    pos = gate.center + local @ gate.rot().T
    ang = jax.random.uniform(kq, (n, 3), minval=-1.2, maxval=1.2)
    quat = jax.vmap(qm.euler_quat)(ang[:, 0], ang[:, 1], ang[:, 2])
    vel = jax.random.uniform(kv, (n, 3), minval=-3.0, maxval=3.0)
    return jax.vmap(lambda p, q, v: QuadState.at_rest(p, q, PlantParams()).replace(vel=v))(pos, quat, vel)


@pytest.mark.parametrize("backend", ["jax", "mjx"])
def test_poses_reproduce_full_step(backend):
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.4, 0.1)
    states = _near_gate_states(jax.random.PRNGKey(0), 24, gate)
    action = jnp.array([0.2, 0.5, -0.3, 0.1])
    params = PlantParams()

    def both(s):
        ref, hit = full_step(params, s, action, gate, backend)
        new, pos, quat = full_step_poses(params, s, action, gate, backend)
        return ref, hit, new, collision_at_poses(pos, quat, gate, backend), pos

    ref, hit, new, hit2, pos = jax.jit(jax.vmap(both))(states)
    assert pos.shape == (24, 11, 3)
    np.testing.assert_array_equal(np.asarray(hit), np.asarray(hit2))
    assert 0 < int(hit.sum()) < 24  # the poses must exercise both answers
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(new)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)


def test_bound_radius_rectangle():
    # outer frame 0.68 x 0.45, slab 0.05 thick
    assert gate_bound_radius("rectangle") == pytest.approx(math.sqrt(0.34**2 + 0.225**2 + 0.025**2))
    for shape in ("ellipse", "trapezoid", "triangle"):
        assert gate_bound_radius(shape) > 0.3


def _poses(n_near, e=16, key=jax.random.PRNGKey(1)):
    """Poses of one step of e worlds, the first n_near near their gates; with the ungated flags."""
    gates = jax.vmap(lambda r: Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), r, 0.0))(jnp.linspace(-1.5, 1.5, e))
    near = jax.vmap(lambda k, g: _near_gate_states(k, 1, g))(jax.random.split(key, e), gates)
    near = jax.tree.map(lambda x: x[:, 0], near)
    # worlds beyond n_near start 2 m in front of their gate (far from any contact)
    far = jnp.arange(e) >= n_near
    pos = jnp.where(far[:, None], gates.center + jnp.array([-2.0, 0.0, 0.0]), near.pos)
    states = near.replace(pos=pos)
    action = jnp.array([0.0, 0.3, 0.3, 0.0])
    _, p, q = jax.vmap(lambda s, g: full_step_poses(PlantParams(), s, action, g, "jax"))(states, gates)
    ref = jax.vmap(lambda a, b, g: collision_at_poses(a, b, g, "jax"))(p, q, gates)
    return p, q, gates, ref, far


@pytest.mark.parametrize("n_near", [3, 12])  # under and over the capacity of 6 (the fallback branch)
def test_batch_collisions_equal_ungated(n_near):
    p, q, gates, ref, far = _poses(n_near)
    got = jax.jit(lambda p, q, g: batch_collisions(p, q, g, 6, "jax"))(p, q, gates)
    np.testing.assert_array_equal(np.asarray(ref), np.asarray(got))
    assert int(ref.sum()) > 0
    assert not np.any(np.asarray(ref)[np.asarray(far)])


def test_batch_collisions_under_vmap_fold_the_mapped_axis_and_keep_the_broad_phase():
    # two seeds' batches of worlds: 3 and 12 near their gates, capacity 6 each
    (p3, q3, g3, r3, _), (p12, q12, g12, r12, _) = _poses(3), _poses(12, key=jax.random.PRNGKey(2))
    stack = lambda a, b: jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)  # noqa: E731
    f = jax.vmap(lambda p, q, g: batch_collisions(p, q, g, 6, "jax"))
    got = jax.jit(f)(stack(p3, p12), stack(q3, q12), stack(g3, g12))
    np.testing.assert_array_equal(np.asarray(got), np.stack([np.asarray(r3), np.asarray(r12)]))
    # the same gates for both seeds (an unbatched argument) are broadcast
    same = jax.vmap(lambda p, q: batch_collisions(p, q, g3, 6, "jax"))(stack(p3, p3), stack(q3, q3))
    np.testing.assert_array_equal(np.asarray(same), np.stack([np.asarray(r3)] * 2))
    # a plain vmap of the lax.cond would compute both branches (a select); folded, the cond stays
    assert "cond[" in str(jax.make_jaxpr(f)(stack(p3, p12), stack(q3, q12), stack(g3, g12)))


@pytest.mark.parametrize("physics", ["jax", "mjx"])
def test_vecenv_gated_steps_identical(physics):
    """A batch of worlds, some started at the gate: every stepped field equal with and without gating."""
    cfg = EnvConfig(physics=physics, start_near_gate=0.5, near_gate_distance=(0.0, 0.3), near_gate_lateral=0.3)
    e = 16
    plain = VecEnv(GapEnv(cfg), e)
    gated = VecEnv(GapEnv(replace(cfg, collision_capacity=0.25)), e)
    state = plain.reset(jax.random.PRNGKey(2))
    actions = jax.random.uniform(jax.random.PRNGKey(3), (5, e, 4), minval=-1.0, maxval=1.0)

    def roll(venv, s):
        def body(s, a):
            nxt, stepped = venv.step(s, a)
            return nxt, (stepped.metrics["collision"], stepped.quad.pos, stepped.reward)

        return jax.lax.scan(body, s, actions)[1]

    a = jax.jit(lambda s: roll(plain, s))(state)
    b = jax.jit(lambda s: roll(gated, s))(state)
    assert int(a[0].sum()) > 0  # some worlds collide
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-6)


def test_capacity_validated():
    with pytest.raises(ValueError, match="collision_capacity"):
        EnvConfig(collision_capacity=1.5)


def test_qpg_iteration_same_with_gating():
    """The differentiated rollout through the gated batch step gives the ungated loss and gradient."""
    from mjx_gap.algos.qpg.train import make_trainer

    env = EnvConfig(physics="jax", start_near_gate=0.5, near_gate_distance=(0.0, 0.3))
    cfg = make_config(env=env, num_envs=8, horizon=4, hidden=(16, 16), critic_epochs=1, critic_minibatches=1)
    out = []
    for capacity in (0.0, 0.25):
        c = replace(cfg, env=replace(env, collision_capacity=capacity))
        init, it = make_trainer(c)
        _, m = it(init(jax.random.PRNGKey(0)))
        out.append(m)
    for k in ("actor_loss", "grad_norm", "reward"):
        assert float(out[0][k]) == pytest.approx(float(out[1][k]), rel=1e-5, abs=1e-7), k


def test_chord_broad_phase_keeps_every_world_a_pose_test_keeps():
    """The broad phase reads a step's first and last pose only: it must never call far a world that some pose of the
    step brings within reach of the frame (the per-pose test), whatever the actions: full thrust, zero thrust and
    the largest body rates, from any attitude and at up to 12 m/s, starting on either side of the slab's edge."""
    from mjx_gap.physics import _maybe_near

    params, e = PlantParams(), 4096
    gates = jax.vmap(lambda r, y: Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), r, y))(
        jnp.linspace(-1.5, 1.5, e), jnp.linspace(-0.3, 0.3, e)[::-1]
    )
    k = jax.random.split(jax.random.PRNGKey(5), 5)
    # starts in a shell about the slab's edge (0.15-0.45 m from the gate plane) and about the frame's bounding sphere
    local = jax.random.uniform(k[0], (e, 3), minval=jnp.array([-0.45, -0.8, -0.8]), maxval=jnp.array([0.45, 0.8, 0.8]))
    pos = gates.center + jnp.einsum("nij,nj->ni", jax.vmap(lambda g: g.rot())(gates), local)
    ang = jax.random.uniform(k[1], (e, 3), minval=-3.0, maxval=3.0)
    quat = jax.vmap(qm.euler_quat)(ang[:, 0], ang[:, 1], ang[:, 2])
    vel = jax.random.normal(k[2], (e, 3)) * 6.0
    vel = vel * jnp.minimum(1.0, 12.0 / jnp.linalg.norm(vel, axis=-1, keepdims=True))
    states = jax.vmap(lambda p, q, v: QuadState.at_rest(p, q, params).replace(vel=v))(pos, quat, vel)
    actions = jnp.sign(jax.random.normal(k[3], (e, 4)))  # the corners of the action box
    _, p, q = jax.jit(jax.vmap(lambda s, a, g: full_step_poses(params, s, a, g, "jax")))(states, actions, gates)

    half_diag = float(np.linalg.norm(DRONE_HALF))
    reach = half_diag + gate_bound_radius("rectangle") + 0.01
    rel = p - gates.center[:, None]
    normal = jax.vmap(lambda g: g.rot()[:, 0])(gates)
    x_g = jnp.sum(rel * normal[:, None], -1)
    slab = half_diag + HALF_THICKNESS + 0.01
    per_pose = jnp.any((jnp.linalg.norm(rel, axis=-1) < reach) & (jnp.abs(x_g) < slab), -1)
    chord = _maybe_near(p, gates, params, 0.01)
    per_pose, chord = np.asarray(per_pose), np.asarray(chord)
    assert 0.2 < per_pose.mean() < 0.8  # the sample straddles the boundary
    assert not np.any(per_pose & ~chord)  # conservative: nothing the per-pose test keeps is dropped
    assert (chord & ~per_pose).mean() < 0.15  # and not much looser
    # a non-finite pose is never called far
    bad = p.at[0, -1].set(jnp.nan)
    assert bool(_maybe_near(bad, gates, params, 0.01)[0])


def test_unnormalised_rectangle_test_flags_as_the_separation_does():
    """``box_gate_collision`` on a rectangle skips the axes' normalisation; its flag must be the separation's sign,
    near the boundary too."""
    from mjx_gap.geometry import box_gate_collision, box_gate_separation

    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.4, 0.1)
    states = _near_gate_states(jax.random.PRNGKey(7), 3000, gate)
    sep = jax.jit(jax.vmap(lambda p, q: box_gate_separation(p, q, gate)))(states.pos, states.quat)
    hit = jax.jit(jax.vmap(lambda p, q: box_gate_collision(p, q, gate)))(states.pos, states.quat)
    sep, hit = np.asarray(sep), np.asarray(hit)
    assert 0.2 < hit.mean() < 0.8
    clear = np.abs(sep) > 1e-6  # rounding may differ exactly on the boundary
    np.testing.assert_array_equal(hit[clear], (sep < 0)[clear])
    assert np.abs(sep).min() < 5e-3  # poses close to contact were tested
