"""The model-based reading of the masks (mjx_gap.estimate) against the truth it estimates and plain-loop references."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap import estimate
from mjx_gap import math as qm
from mjx_gap.env import EnvConfig, GapEnv
from mjx_gap.physics import full_step

CFG = EnvConfig(physics="jax", visual=True)
TC = estimate.TrackerConfig.from_env(CFG)
track_one = jax.jit(lambda x, m, lo: estimate.track(x, m, lo, TC))
track_batch = jax.jit(jax.vmap(lambda x, m, lo: estimate.track(x, m, lo, TC)))  # shared: compiled once
privileged_batch = jax.jit(jax.vmap(lambda x, lo: estimate.privileged(x, lo, TC)))


@pytest.fixture(scope="module")
def worlds():
    env = GapEnv(CFG)
    return env, jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 24))


def relative_yaw(s):
    """The drone's yaw measured from the gate's (what ψ estimates)."""
    d = qm.yaw(s.quad.quat) - qm.yaw(s.gate.quat)
    return (d + np.pi) % (2 * np.pi) - np.pi


def test_outline_points_are_lit_pixels_spread_over_the_outline(worlds):
    _, s = worlds
    mask = np.asarray(s.obs["mask"][0])
    uv, valid = jax.device_get(estimate.outline_points(mask, TC))
    w = TC.rig.width
    for cam in range(TC.rig.n):
        view = mask[:, cam * w : (cam + 1) * w]
        lit = np.argwhere(view)  # (row, col) in reading order, as a plain loop would visit them
        stride = max(1, -(-len(lit) // TC.points))
        expect = lit[::stride][:, ::-1] + 0.5  # (u, v) pixel centres
        got = uv[cam][valid[cam]]
        np.testing.assert_allclose(got, expect)
        assert valid[cam].sum() == len(expect) <= TC.points


def test_point_distances_match_a_loop_over_the_projected_edges(worlds):
    _, s = worlds
    roll, pitch, _, goal_b, _ = estimate.split_lowdim(s.obs["lowdim"][0], TC)
    theta = jnp.array([0.1, 0.4])
    uv = jnp.array(np.random.default_rng(0).uniform([0, 0], [150, 84], (2, 16, 2)), jnp.float32)
    valid = jnp.ones((2, 16), bool).at[1, 3].set(False)
    got = np.asarray(estimate.point_distances(theta, uv, valid, roll, pitch, goal_b, TC))
    a, b, drawn = jax.device_get(estimate._segments(theta, roll, pitch, goal_b, TC))
    for c in range(2):
        for k in range(16):
            if not valid[c, k]:
                assert got[c, k] == 0.0
                continue
            best = np.inf
            for e in np.nonzero(drawn[c])[0]:  # dense samples of every drawn edge
                pts = a[c, e] + np.linspace(0, 1, 20001)[:, None] * (b[c, e] - a[c, e])
                best = min(best, np.min(np.linalg.norm(pts - np.asarray(uv[c, k]), axis=-1)))
            assert got[c, k] == pytest.approx(min(best, 10.0), abs=2e-3)


def test_search_and_fit_recover_the_gate_from_a_rendered_mask(worlds):
    """ψ and φ to a fraction of a degree, the corners that the privileged observation holds to millimetres."""
    _, s = worlds
    state = track_batch(jnp.zeros((24, estimate.STATE_SIZE)), s.obs["mask"], s.obs["lowdim"])
    est = privileged_batch(state, s.obs["lowdim"])
    seen = np.asarray(state[:, 1]) > 0.5
    assert seen.sum() >= 20  # resets face the gate
    d_psi = np.degrees(np.abs(np.asarray(state[:, 2]) - np.asarray(relative_yaw(s))))
    d_phi = np.degrees(np.asarray(state[:, 3]) - np.asarray(qm.roll_pitch(s.gate.quat)[0]))
    d_phi = np.abs((d_phi + 90) % 180 - 90)  # the rectangle repeats after 180°
    corners = np.linalg.norm(np.asarray(est[:, 10:22] - s.obs["privileged"][:, 10:22]).reshape(-1, 4, 3), axis=-1)
    assert np.max(d_psi[seen]) < 0.3 and np.max(d_phi[seen]) < 2.0
    assert np.max(corners[seen]) < 0.01 and np.median(corners[seen]) < 0.003
    # the attitude with its yaw from the gate's; the goal, thrust and last action passed through
    quat = jax.vmap(lambda q, p: qm.euler_quat(*qm.roll_pitch(q), p))(s.quad.quat, jnp.asarray(relative_yaw(s)))
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(est[:, 3:7]) * np.asarray(quat), -1))[seen], 1.0, atol=1e-4)
    np.testing.assert_allclose(est[:, 7:10], s.obs["privileged"][:, 7:10], atol=1e-5)
    np.testing.assert_allclose(est[:, 22:], s.obs["privileged"][:, 22:], atol=1e-5)


def test_gated_search_under_vmap_matches_one_world_at_a_time(worlds):
    """The search runs under vmap only at steps where some world first sees the gate; the batch gives what each world
    alone gives (a branch there), whether none, some or all of the worlds need the search."""
    _, s = worlds
    mask, lowdim = s.obs["mask"], s.obs["lowdim"]
    tracked = track_batch(jnp.zeros((24, estimate.STATE_SIZE)), mask, lowdim)  # every world that sees the gate searched
    seen = np.asarray(tracked[:, 1]) > 0.5
    assert seen.sum() >= 20
    np.testing.assert_allclose(tracked[:, 2][seen], relative_yaw(s)[seen], atol=0.01)  # a fitted ψ, not the prior 0
    for states in (tracked, tracked.at[::2].set(0.0), jnp.zeros_like(tracked)):  # none, half, all need the search
        got = np.asarray(track_batch(states, mask, lowdim))
        loop = np.stack([np.asarray(track_one(states[i], mask[i], lowdim[i])) for i in range(0, 24, 4)])
        np.testing.assert_allclose(got[::4, :7], loop[:, :7], rtol=1e-5, atol=1e-6)  # steps, seen, ψ, φ, position
        np.testing.assert_allclose(got[::4, 7:], loop[:, 7:], rtol=1e-4, atol=1e-4)  # the filter: float order


def test_dead_reckoning_matches_the_pure_jax_step(worlds):
    """One control step predicted from the true state equals the full model's step (pure JAX, same plant)."""
    _, s = worlds
    s0 = jax.tree.map(lambda x: x[0], s)
    q = s0.quad.replace(rate=jnp.array([0.5, -0.3, 0.8]), rate_dot=jnp.array([3.0, 1.0, -2.0]), thrust=jnp.array(14.0))
    action = jnp.array([0.1, 0.2, -0.3, 0.4])
    new = full_step(CFG.params, q, action, s0.gate, "jax", CFG.substeps, CFG.dt, False)[0]
    yaw_g = qm.yaw(s0.gate.quat)
    to_g = qm.quat_to_rot(qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), yaw_g)).T  # world -> G
    roll, pitch = qm.roll_pitch(q.quat)
    state = jnp.zeros(estimate.STATE_SIZE)
    state = state.at[2].set(qm.yaw(q.quat) - yaw_g).at[4:7].set(to_g @ (q.pos - s0.goal)).at[7:10].set(to_g @ q.vel)
    state = state.at[13:16].set(q.rate_dot).at[16:19].set(q.rate).at[19:22].set(jnp.stack([roll, pitch, q.thrust]))
    psi, pos, vel, rate_dot, rate = estimate._dead_reckon(state, action, TC)
    np.testing.assert_allclose(psi, qm.yaw(new.quat) - yaw_g, atol=1e-5)
    np.testing.assert_allclose(pos, to_g @ (new.pos - s0.goal), atol=1e-5)
    np.testing.assert_allclose(vel, to_g @ new.vel, atol=1e-4)
    np.testing.assert_allclose(rate, new.rate, atol=1e-5)
    np.testing.assert_allclose(rate_dot, new.rate_dot, atol=1e-3)


def test_tracker_follows_a_flight(worlds):
    """Along 60 steps of a fixed action sequence the velocity estimate converges and the corners stay close."""
    env, s = worlds
    actions = jnp.broadcast_to(jnp.asarray(CFG.params.hover_action) + jnp.array([0.05, 0.03, 0.06, -0.04]), (24, 4))

    def body(s, _):
        s = jax.vmap(env.step)(s, actions)
        return s, (s.obs["mask"], s.obs["lowdim"], s.obs["privileged"])

    masks, lowdims, after = jax.jit(lambda s: jax.lax.scan(body, s, None, 60)[1])(s)
    # the tracker at step t reads the observation before step t: the reset's, then the step outputs
    masks = jnp.concatenate([s.obs["mask"][None], masks[:-1]])
    lowdims = jnp.concatenate([s.obs["lowdim"][None], lowdims[:-1]])
    true = np.concatenate([np.asarray(s.obs["privileged"])[None], np.asarray(after)[:-1]])
    c, est = jnp.zeros((24, estimate.STATE_SIZE)), []
    for t in range(60):  # the compiled step of the other tests, one control step at a time
        c = track_batch(c, masks[t], lowdims[t])
        est.append(np.asarray(privileged_batch(c, lowdims[t])))
    est = np.stack(est)
    vel = np.linalg.norm(est[:, :, :3] - true[:, :, :3], axis=-1)
    corners = np.linalg.norm((est[:, :, 10:22] - true[:, :, 10:22]).reshape(60, 24, 4, 3), axis=-1).mean(-1)
    assert np.median(vel[30:]) < 0.02 and np.max(vel[30:]) < 0.1
    assert np.median(corners) < 0.005


def test_relative_yaw_reads_the_velocity_within_steps(worlds):
    """Measured with the dead-reckoned ψ, the position's steps carry no noise of ψ's fit: the velocity is read from
    the second step on (pure-JAX physics, the tracker's own plant), while the gate's reading is unchanged."""
    env, s = worlds
    assert TC.relative_yaw  # the default; against the earlier filter, on the same flight
    old = dataclasses.replace(TC, relative_yaw=False, pos_std=2e-3)
    track_old = jax.jit(jax.vmap(lambda x, m, lo: estimate.track(x, m, lo, old)))
    actions = jnp.broadcast_to(jnp.asarray(CFG.params.hover_action) + jnp.array([0.04, -0.03, 0.05, 0.05]), (24, 4))
    step = jax.jit(jax.vmap(env.step))
    c, c_rel, err, err_rel = (jnp.zeros((24, estimate.STATE_SIZE)),) * 2 + ([], [])
    for _ in range(12):
        c, c_rel = track_old(c, s.obs["mask"], s.obs["lowdim"]), track_batch(c_rel, s.obs["mask"], s.obs["lowdim"])
        true = np.asarray(s.obs["privileged"])
        est, est_rel = (
            np.asarray(privileged_batch(c, s.obs["lowdim"])),
            np.asarray(privileged_batch(c_rel, s.obs["lowdim"])),
        )
        err.append(np.linalg.norm(est[:, :3] - true[:, :3], axis=-1))
        err_rel.append(np.linalg.norm(est_rel[:, :3] - true[:, :3], axis=-1))
        np.testing.assert_allclose(est_rel[:, 3:], est[:, 3:], atol=1e-6)  # attitude, corners, goal: the same reading
        s = step(s, actions)
    err, err_rel = np.stack(err), np.stack(err_rel)
    assert np.max(err_rel[2:]) < 0.005, np.max(err_rel[2:], axis=1)
    assert np.median(err_rel[1:6]) < 0.2 * np.median(err[1:6])


def test_pose_of_is_the_relative_yaw_and_the_gate_roll(worlds):
    """estimate.pose_of reads (ψ, φ) from the privileged observation alone: the drone's yaw from the gate's, the
    gate's roll (the state's own values)."""
    env, s = worlds
    pose = np.asarray(jax.jit(jax.vmap(lambda p: estimate.pose_of(p, TC)))(s.obs["privileged"]))
    np.testing.assert_allclose(pose[:, 0], relative_yaw(s), atol=2e-5)
    d_roll = np.asarray(estimate.wrap_roll(pose[:, 1] - qm.roll_pitch(s.gate.quat)[0], TC))
    np.testing.assert_allclose(d_roll, 0.0, atol=2e-5)
    assert np.abs(pose[:, 1]).max() > 0.5 and np.abs(pose[:, 0]).max() > 0.05  # not a trivial pose


def test_track_pose_on_the_true_pose_gives_the_corners_and_the_tracker_velocity(worlds):
    """Given the true pose, track_pose rebuilds the corners exactly and filters the velocity as the tracker does
    (the pose does not enter it); given an offset pose its body velocity is unchanged (to float error); where the mask shows nothing
    (has False) the pose is the prediction, not the one given."""
    env, s = worlds
    step_pose = jax.jit(jax.vmap(lambda x, p, h, lo: estimate.track_pose(x, p, h, lo, TC)))
    true_pose = jax.jit(jax.vmap(lambda p: estimate.pose_of(p, TC)))
    actions = jnp.broadcast_to(jnp.asarray(CFG.params.hover_action) + jnp.array([0.04, 0.03, -0.05, 0.05]), (24, 4))
    step = jax.jit(jax.vmap(env.step))
    yes = jnp.ones(24, bool)
    c_true, c_off, c_trk, err_c, err_v, err_off, err_trk = (jnp.zeros((24, estimate.STATE_SIZE)),) * 3 + (
        [],
        [],
        [],
        [],
    )
    for _ in range(10):
        pose = true_pose(s.obs["privileged"])
        c_true = step_pose(c_true, pose, yes, s.obs["lowdim"])
        c_off = step_pose(c_off, pose + jnp.array([0.05, 0.1]), yes, s.obs["lowdim"])
        c_trk = track_batch(c_trk, s.obs["mask"], s.obs["lowdim"])
        true = np.asarray(s.obs["privileged"])
        est, off, trk = (np.asarray(privileged_batch(c, s.obs["lowdim"])) for c in (c_true, c_off, c_trk))
        err_c.append(np.abs(est[:, 10:22] - true[:, 10:22]).max())
        err_v.append(np.linalg.norm(est[:, :3] - true[:, :3], axis=-1))
        err_off.append(np.abs(off[:, :3] - est[:, :3]).max())
        err_trk.append(np.abs(trk[:, :3] - est[:, :3]).max())
        s = step(s, actions)
    assert max(err_c) < 1e-4 and max(err_off) < 1e-3  # corners exact; the velocity to 0.1 cm/s whatever the pose
    assert np.max(np.stack(err_v)[2:]) < 0.005 and max(err_trk[2:]) < 0.005
    # unseen: the prediction (ψ dead-reckoned, φ kept), whatever pose is given
    ahead = step_pose(c_true, jnp.full((24, 2), 0.3), jnp.zeros(24, bool), s.obs["lowdim"])
    kept = step_pose(c_true, jnp.full((24, 2), -0.3), jnp.zeros(24, bool), s.obs["lowdim"])
    np.testing.assert_array_equal(np.asarray(ahead), np.asarray(kept))
    np.testing.assert_allclose(np.asarray(ahead[:, 3]), np.asarray(c_true[:, 3]), atol=1e-6)
    assert estimate.lit_enough(s.obs["mask"][0], TC) and not estimate.lit_enough(jnp.zeros((84, 300), bool), TC)


def test_track_pose_with_pose_std_averages_a_noisy_reading(worlds):
    """With TrackerConfig.pose_std the given pose is a measurement fused with the dead-reckoned prediction: a pose
    read with white noise of 1° in ψ and 3° in φ a step is held within a fraction of that noise after some steps,
    where taken as given its error is the noise itself."""
    env, s = worlds
    std = (np.radians(1.0), np.radians(3.0))
    fused = dataclasses.replace(TC, pose_std=std)
    steps = {c: jax.jit(jax.vmap(lambda x, p, lo, c=c: estimate.track_pose(x, p, True, lo, c))) for c in (TC, fused)}
    true_pose = jax.jit(jax.vmap(lambda p: estimate.pose_of(p, TC)))
    actions = jnp.broadcast_to(jnp.asarray(CFG.params.hover_action) + jnp.array([0.03, 0.02, -0.03, 0.04]), (24, 4))
    step = jax.jit(jax.vmap(env.step))
    carry = {c: jnp.zeros((24, estimate.STATE_SIZE)) for c in steps}
    err = {c: [] for c in steps}
    rng = np.random.default_rng(0)
    for _ in range(40):
        truth = np.asarray(true_pose(s.obs["privileged"]))
        noisy = jnp.asarray(truth + rng.normal(size=truth.shape) * np.asarray(std), jnp.float32)
        for c in steps:
            carry[c] = steps[c](carry[c], noisy, s.obs["lowdim"])
            d = np.asarray(carry[c][:, 2:4]) - truth
            d[:, 1] = np.asarray(estimate.wrap_roll(d[:, 1], TC))
            err[c].append(np.degrees(np.abs(d)))
        s = step(s, actions)
    given, filtered = np.stack(err[TC])[20:], np.stack(err[fused])[20:]  # (20, 24, 2) [deg]
    assert np.median(given[..., 0]) > 0.5 and np.median(given[..., 1]) > 1.5  # the noise itself
    assert np.median(filtered[..., 0]) < 0.3 and np.median(filtered[..., 1]) < 0.8


def test_track_refine_corrects_a_held_reading_error_on_the_pixels(worlds):
    """track_refine: a pose read with an error held over the flight (ψ + 1.5°, φ + 4°) is pulled to the truth by the
    pixel fit, where track_pose, fusing the same reading, keeps the error; where no pixel is lit it keeps the
    prediction, as track_pose does; it refuses a zero pose_std."""
    env, s = worlds
    fused = dataclasses.replace(TC, pose_std=(np.radians(1.0), np.radians(3.0)))
    refine = jax.jit(jax.vmap(lambda x, p, m, lo: estimate.track_refine(x, p, m, lo, fused)))
    given = jax.jit(jax.vmap(lambda x, p, h, lo: estimate.track_pose(x, p, h, lo, fused)))
    true_pose = jax.jit(jax.vmap(lambda p: estimate.pose_of(p, TC)))
    actions = jnp.broadcast_to(jnp.asarray(CFG.params.hover_action) + jnp.array([0.03, 0.02, -0.03, 0.04]), (24, 4))
    step = jax.jit(jax.vmap(env.step))
    c_ref, c_giv = jnp.zeros((24, estimate.STATE_SIZE)), jnp.zeros((24, estimate.STATE_SIZE))
    err_ref, err_giv = [], []
    for _ in range(12):
        truth = true_pose(s.obs["privileged"])
        read = truth + jnp.radians(jnp.array([1.5, 4.0]))
        lit = jax.vmap(lambda m: estimate.lit_enough(m, TC))(s.obs["mask"])
        c_ref = refine(c_ref, read, s.obs["mask"], s.obs["lowdim"])
        c_giv = given(c_giv, read, lit, s.obs["lowdim"])
        for c, err in ((c_ref, err_ref), (c_giv, err_giv)):
            d = np.array(c[:, 2:4] - truth)
            d[:, 1] = np.asarray(estimate.wrap_roll(d[:, 1], TC))
            err.append(np.degrees(np.abs(d))[np.asarray(lit)])
        s = step(s, actions)
    ref, giv = np.concatenate(err_ref[4:]), np.concatenate(err_giv[4:])
    assert np.median(giv[:, 0]) > 1.2 and np.median(giv[:, 1]) > 3.0  # the held error stays
    assert np.median(ref[:, 0]) < 0.3 and np.median(ref[:, 1]) < 1.0  # the pixels remove it
    dark = jnp.zeros((24, 84, 300), bool)
    a = refine(c_ref, jnp.full((24, 2), 0.3), dark, s.obs["lowdim"])
    b = given(c_ref, jnp.full((24, 2), -0.3), jnp.zeros(24, bool), s.obs["lowdim"])
    np.testing.assert_allclose(np.asarray(a[:, :22]), np.asarray(b[:, :22]), atol=1e-6)
    with pytest.raises(ValueError, match="pose_std"):
        estimate.track_refine(jnp.zeros(estimate.STATE_SIZE), jnp.zeros(2), dark[0], jnp.zeros(12), TC)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="visual=True"):
        estimate.TrackerConfig.from_env(EnvConfig(physics="jax"))
    with pytest.raises(ValueError, match="lowdim_prev_action"):
        estimate.TrackerConfig.from_env(dataclasses.replace(CFG, lowdim_prev_action=False))
    with pytest.raises(ValueError, match="mask must have shape"):
        estimate.outline_points(jnp.zeros((84, 150), bool), TC)
    with pytest.raises(ValueError, match="lowdim must have shape"):
        estimate.track(jnp.zeros(estimate.STATE_SIZE), jnp.zeros((84, 300), bool), jnp.zeros(11), TC)
    with pytest.raises(ValueError, match="tracker state must have shape"):
        estimate.track(jnp.zeros(3), jnp.zeros((84, 300), bool), jnp.zeros(12), TC)
    with pytest.raises(ValueError, match="pose must have shape"):
        estimate.track_pose(jnp.zeros(estimate.STATE_SIZE), jnp.zeros(3), True, jnp.zeros(12), TC)
    with pytest.raises(ValueError, match="privileged must have shape"):
        estimate.pose_of(jnp.zeros(28), TC)
