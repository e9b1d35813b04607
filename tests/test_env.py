import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap import math as qm
from mjx_gap.audit import audit, clear_threshold, verdict
from mjx_gap.env import FIRST_TASK, EnvConfig, GapEnv, VecEnv, make_env, step_batch, step_frozen
from mjx_gap.geometry import Gate
from mjx_gap.groups import replace
from mjx_gap.physics import QuadState

GATE = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
GOAL = jnp.array([1.5, 0.0, 1.4])
LEVEL = jnp.array([1.0, 0.0, 0.0, 0.0])


def quad(pos, vel, quat=LEVEL, params=None):
    from mjx_gap.plant import PlantParams

    return QuadState.at_rest(jnp.asarray(pos, jnp.float32), quat, params or PlantParams()).replace(
        vel=jnp.asarray(vel, jnp.float32)
    )


def test_reward_terms_hand_worked():
    env = GapEnv(EnvConfig(physics="jax"))
    u = jnp.array([0.1, 0.2, 0.0, -0.1])
    up = jnp.array([0.0, 0.0, 0.0, 0.0])
    alpha = 0.3
    q = qm.euler_quat(alpha, 0.0, 0.0)
    t = env.reward_terms(quad([-0.3, 0.0, 1.4], [2.0, 0.0, 0.0], q), GATE, GOAL, jnp.array(False), u, up)
    assert float(t["r_prog"]) == pytest.approx(2.0, rel=1e-6)
    assert float(t["r_align"]) == pytest.approx(-(math.sin(alpha) ** 2) * math.exp(-0.25), rel=1e-5)
    assert float(t["r_hover"]) == 0.0
    assert float(t["r_action"]) == pytest.approx(-(0.01 + 0.04 + 0.01) * 2, rel=1e-6)
    # level drone: every corner's clearance is min(0.24 - 0.18, 0.125 - 0.06) = 0.06
    t = env.reward_terms(quad([-0.3, 0.0, 1.4], [2.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    paper = 4 * math.tanh(0.06 / 0.0625) * (math.exp(-((0.48 / 0.6) ** 2)) + math.exp(-((0.12 / 0.6) ** 2)))
    assert float(t["r_margin"]) == pytest.approx(paper * 2.0 / 5.0, rel=1e-5)  # speed-weighted
    env_p = GapEnv(make_env(physics="jax", margin="paper"))
    tp = env_p.reward_terms(quad([-0.3, 0.0, 1.4], [2.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    assert float(tp["r_margin"]) == pytest.approx(paper, rel=1e-5)
    # after passing: margin and alignment off, hover on, progress towards the goal
    t = env.reward_terms(quad([1.4, 0.0, 1.4], [0.1, 0.0, 0.0]), GATE, GOAL, jnp.array(True), u, up)
    assert float(t["r_margin"]) == 0.0 and float(t["r_align"]) == 0.0
    assert float(t["r_hover"]) == pytest.approx(math.exp(-((0.1 / 0.25) ** 2) - (0.1 / 0.5) ** 2), rel=1e-5)
    assert float(t["r_prog"]) == pytest.approx(0.1, rel=1e-5)
    total = env.total_reward(t, jnp.array(True))
    expect = 1.0 * 0.1 + 10.0 * float(t["r_hover"]) + 0.01 * float(t["r_action"])  # no penalty (SPEC's revision)
    first = GapEnv(make_env(physics="jax", **FIRST_TASK)).total_reward(t, jnp.array(True))
    assert float(first) == pytest.approx(expect - 1000.0, rel=1e-5)
    assert float(total) == pytest.approx(expect, rel=1e-5)


def test_reward_widths_weights_and_reference_speed_hand_worked():
    """The same states as above with every width, the margin's reference speed and the weights off SPEC's values."""
    cfg = make_env(physics="jax", sigma_x=0.3, v_ref=4.0, sigma_p=0.5, sigma_v=0.25, sigma_clear=0.2)
    cfg = replace(cfg, w_align=2.0, w_margin=3.0, w_action=0.5, w_hover=7.0, w_prog=1.5)
    env = GapEnv(cfg)
    u, up = jnp.array([0.1, 0.2, 0.0, -0.1]), jnp.zeros(4)
    alpha = 0.3
    tilted = quad([-0.3, 0.0, 1.4], [2.0, 0.0, 0.0], qm.euler_quat(alpha, 0.0, 0.0))
    t = env.reward_terms(tilted, GATE, GOAL, jnp.array(False), u, up)
    assert float(t["r_align"]) == pytest.approx(-(math.sin(alpha) ** 2) * math.exp(-1.0), rel=1e-5)
    t = env.reward_terms(quad([-0.3, 0.0, 1.4], [2.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    paper = 4 * math.tanh(0.06 / 0.0625) * (math.exp(-((0.48 / 0.3) ** 2)) + math.exp(-((0.12 / 0.3) ** 2)))
    assert float(t["r_margin"]) == pytest.approx(paper * 2.0 / 4.0, rel=1e-5)
    total = env.total_reward(t, jnp.array(False))
    expect = 1.5 * float(t["r_prog"]) + 2.0 * float(t["r_align"]) + 3.0 * float(t["r_margin"])
    expect += 0.5 * float(t["r_action"]) + 10.0 * float(t["r_clear"])
    assert float(total) == pytest.approx(expect, rel=1e-5)
    t = env.reward_terms(quad([1.4, 0.0, 1.4], [0.1, 0.0, 0.0]), GATE, GOAL, jnp.array(True), u, up)
    assert float(t["r_hover"]) == pytest.approx(math.exp(-((0.1 / 0.5) ** 2) - (0.1 / 0.25) ** 2), rel=1e-5)
    # in the gate plane 0.2 m to the side, at rest: the four corners at |y| = 0.38 stick out 0.14 m (saturating at
    # the bar width 0.1), all at x = ±0.18 from the plane
    t = env.reward_terms(quad([0.0, 0.2, 1.4], [0.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    assert float(t["r_clear"]) == pytest.approx(-4 * 0.1 * math.tanh(1.4) * math.exp(-((0.18 / 0.2) ** 2)), rel=1e-5)


def test_optional_reward_terms_hand_worked():
    """The centring term (an EnvConfig option, off by default)."""
    u = up = jnp.zeros(4)
    env = GapEnv(make_env(physics="jax", w_center=2.0, sigma_center=1.0))
    t = env.reward_terms(quad([-0.5, 0.3, 1.6], [0.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    assert float(t["r_center"]) == pytest.approx(-(0.3**2 + 0.2**2) * math.exp(-0.25), rel=1e-5)
    t_after = env.reward_terms(quad([0.5, 0.3, 1.6], [0.0, 0.0, 0.0]), GATE, GOAL, jnp.array(True), u, up)
    assert float(t_after["r_center"]) == 0.0


def test_margin_outside_the_opening_hand_worked():
    """0.5 m to the side every corner is outside the opening (m = 0.24 - |y| < 0): the paper margin at 5 m/s."""
    u = up = jnp.zeros(4)
    env = GapEnv(EnvConfig(physics="jax"))
    t = env.reward_terms(quad([-0.3, 0.5, 1.4], [5.0, 0.0, 0.0]), GATE, GOAL, jnp.array(False), u, up)
    m = np.minimum(0.24 - np.array([0.5 + 0.18, 0.5 - 0.18]), 0.125 - 0.06)  # both negative
    xs = np.array([0.48, 0.12])
    expect = sum(4 * math.tanh(mi / 0.0625) * math.exp(-((x / 0.6) ** 2)) for mi in m for x in xs) / 2
    assert float(t["r_margin"]) == pytest.approx(expect, rel=1e-5)


def test_vecenv_desync_spreads_the_episode_phase():
    venv = VecEnv(GapEnv(EnvConfig(physics="jax")), 256)
    steps = np.asarray(venv.reset(jax.random.PRNGKey(0), desync=True).step)
    assert steps.min() >= 0 and steps.max() < 500 and len(np.unique(steps)) > 100
    assert np.all(np.asarray(venv.reset(jax.random.PRNGKey(0)).step) == 0)


def test_start_past_gate_curriculum_and_full_distribution():
    from mjx_gap.env import full_distribution

    cfg = EnvConfig(physics="jax", start_past_gate=1.0, start_lateral=0.0, gate_roll_max=0.0)
    env = GapEnv(cfg)
    for i in range(5):
        s = env.reset(jax.random.PRNGKey(i))
        x = float(s.gate.to_gate_frame(s.quad.pos)[0])
        assert 0.3 <= x <= 2.0 and bool(s.passed) and bool(s.clean_cross)
    full = full_distribution(cfg)
    assert (
        full.start_past_gate == 0.0 and full.start_lateral == 0.5 and full.gate_roll_max == pytest.approx(math.pi / 2)
    )
    assert full.physics == "jax"
    s = GapEnv(full).reset(jax.random.PRNGKey(0))
    assert not bool(s.passed) and float(s.gate.to_gate_frame(s.quad.pos)[0]) < 0


def test_past_gate_override_replaces_the_config_probability_in_resets():
    """A traced ``past_gate`` decides past-gate starts in place of ``start_past_gate``, in reset and in the resets
    of VecEnv.step."""
    env = GapEnv(EnvConfig(physics="jax", episode_steps=3, goal_hold_steps=1))
    venv = VecEnv(env, 16)
    assert not np.any(np.asarray(venv.reset(jax.random.PRNGKey(0)).passed))
    assert np.all(np.asarray(venv.reset(jax.random.PRNGKey(0), past_gate=jnp.float32(1.0)).passed))
    assert not np.any(
        np.asarray(GapEnv(replace(env.config, start_past_gate=1.0)).reset(jax.random.PRNGKey(1), past_gate=0.0).passed)
    )
    s = venv.reset(jax.random.PRNGKey(2))
    hover = jnp.tile(jnp.asarray(env.config.params.hover_action), (16, 1))
    for _ in range(3):  # the episodes end at step 3; the worlds that replace them start past the gate
        s, stepped = venv.step(s, hover, past_gate=jnp.float32(1.0))
    assert np.all(np.asarray(stepped.done)) and np.all(np.asarray(s.passed)) and np.all(np.asarray(s.step) == 0)


def test_start_near_gate_curriculum_coasts_through_cleanly():
    """Near starts lie on the opening's axis, aligned with the gate and moving through it: with a level gate
    the hover action alone then passes cleanly."""
    env = GapEnv(EnvConfig(physics="jax", start_near_gate=1.0, gate_roll_max=0.0))
    step = jax.jit(env.step)
    hover = jnp.asarray(env.config.params.hover_action)
    for i in range(3):
        s = env.reset(jax.random.PRNGKey(i))
        pg = np.asarray(s.gate.to_gate_frame(s.quad.pos))
        assert -1.0 <= pg[0] <= -0.4 and abs(pg[1]) <= 0.02 and abs(pg[2]) < 1e-5
        np.testing.assert_allclose(np.asarray(s.quad.quat), np.asarray(s.gate.quat), atol=1e-6)
        for _ in range(80):
            s = step(s, hover)
        assert bool(s.metrics["clean"]) and not bool(s.terminated)


def test_near_gate_roll_slack():
    """With a slack, near starts are rolled short of the gate by min(|gate roll|, slack), towards level."""
    slack = math.radians(15.0)
    for deg in (-50.0, -10.0, 30.0):
        cfg = EnvConfig(
            physics="jax",
            start_near_gate=1.0,
            gate_roll_values=(math.radians(deg),),
            gate_yaw_max=0.0,
            near_gate_roll_slack=slack,
        )
        s = GapEnv(cfg).reset(jax.random.PRNGKey(0))
        drone_roll = float(qm.roll_pitch(s.quad.quat)[0])
        expect = math.radians(deg) - math.copysign(min(abs(math.radians(deg)), slack), deg)
        assert drone_roll == pytest.approx(expect, abs=1e-5), deg


def test_ballistic_near_starts_pass_a_steep_gate_with_thrust_cut():
    """A ballistic near start (thrust 0, upward velocity ½ g t_c) at a 60° gate, rolled like it, passes cleanly
    when the policy keeps the thrust at 0 and the rates at 0; the same start with hover thrust does not."""
    cfg = EnvConfig(
        physics="jax",
        start_near_gate=1.0,
        near_gate_ballistic=1.0,
        gate_roll_values=(math.radians(60),),
        near_gate_distance=(0.4, 0.6),
        near_gate_speed=(2.0, 2.5),
    )
    env = GapEnv(cfg)
    step = jax.jit(env.step)
    cut = jnp.array([-1.0, 0.0, 0.0, 0.0])
    hover = jnp.asarray(cfg.params.hover_action)
    for i in range(3):
        s0 = env.reset(jax.random.PRNGKey(i))
        assert float(s0.quad.thrust) == 0.0 and float(s0.quad.vel[2]) > 0.5
        for action, clean in ((cut, True), (hover, False)):
            s = s0
            for _ in range(40):
                s = step(s, action)
                if bool(s.done):
                    break
            assert bool(s.metrics["clean"]) is clean, (i, clean)


def test_reward_audit():
    """SPEC §6: the default (revised) reward passes the audit at 1-8 m/s with the hover weights 10 and 40; the
    paper's margin fails it (parking wins); the first task passes its own, stricter form (every touch below hovering
    at the start, through its one-time penalty), and fails that form without the penalty (ramming beats not trying)."""
    cfg = EnvConfig(physics="jax")
    assert verdict(audit(cfg)) == (True, True)
    assert clear_threshold(cfg) <= cfg.reward.w_clear
    assert verdict(audit(replace(cfg, w_hover=40.0))) == (True, True)
    assert verdict(audit(replace(cfg, margin="paper"), speeds=(2.0,)))[0] is False
    first = replace(cfg, **FIRST_TASK)
    assert verdict(audit(first, speeds=(1.0, 2.0, 4.0)), terminating=True) == (True, True)
    no_penalty = replace(first, w_collision=0.0)
    assert verdict(audit(no_penalty, speeds=(2.0,)), terminating=True)[1] is False


def test_clearance_cost():
    """r_clear: 0 for a centred, aligned pass; for a level drone in a gate rolled 45° it is the corners' protrusion
    past the opening (hand-worked below) times the window and the speed; saturating at the bar width."""
    env = GapEnv(EnvConfig(physics="jax"))
    hover = jnp.asarray(env.config.params.hover_action)
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    upright = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    goal = jnp.array([1.5, 0.0, 1.4])
    s = QuadState.at_rest(jnp.array([0.0, 0.0, 1.4]), q, env.config.params).replace(vel=jnp.array([2.0, 0.0, 0.0]))
    terms = env.reward_terms(s, upright, goal, jnp.array(False), hover, hover)
    assert float(terms["r_clear"]) == 0.0
    rolled = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), math.radians(45.0), 0.0)
    terms = env.reward_terms(s, rolled, goal, jnp.array(False), hover, hover)
    # corners (±0.18, ±0.18, ±0.06) seen in a gate rolled 45°: (y, z) = ((y + z)/√2, (z - y)/√2); the corners with
    # y·z < 0 reach |z_g| = 0.24/√2 = 0.1697 > 0.125; 4 such corners (front and back) at x = ±0.18
    r2 = math.sqrt(2.0)
    depth = 0.24 / r2 - 0.125
    expect = -4 * 0.1 * math.tanh(depth / 0.1) * math.exp(-((0.18 / 0.1) ** 2)) * 2.0
    assert float(terms["r_clear"]) == pytest.approx(expect, rel=1e-4)
    far = s.replace(pos=jnp.array([0.0, 2.0, 1.4]))  # in the gate plane, 2 m beside: saturated, finite
    terms = env.reward_terms(far, upright, goal, jnp.array(False), hover, hover)
    assert float(terms["r_clear"]) == pytest.approx(-8 * 0.1 * math.exp(-((0.18 / 0.1) ** 2)) * 2.0, rel=1e-3)


def test_reset_bounds():
    cfg = EnvConfig(physics="jax")
    s = jax.jit(jax.vmap(GapEnv(cfg).reset))(jax.random.split(jax.random.PRNGKey(0), 512))
    z = np.asarray(s.gate.center[:, 2])
    assert z.min() >= 1.2 and z.max() <= 1.6
    roll = np.asarray(
        jnp.arctan2(
            2 * s.gate.quat[:, 1] * s.gate.quat[:, 0] + 2 * s.gate.quat[:, 2] * s.gate.quat[:, 3],
            1 - 2 * (s.gate.quat[:, 1] ** 2 + s.gate.quat[:, 2] ** 2),
        )
    )
    assert np.abs(roll).max() <= math.pi / 2 + 1e-5 and np.abs(roll).max() > 1.4
    rel = jax.vmap(lambda g, p: g.to_gate_frame(p))(s.gate, s.quad.pos)  # in the gate frame (yaw ⊕ roll)
    d = np.linalg.norm(np.asarray(s.quad.pos - s.gate.center)[:, :2], axis=1)
    assert d.min() >= 1.5 - 1e-5 and d.max() <= math.hypot(2.5, 0.5) + 1e-5
    assert np.all(np.asarray(rel[:, 0]) < -1.4)
    assert np.abs(np.asarray(s.quad.vel)).max() <= 0.2
    np.testing.assert_allclose(np.asarray(s.quad.thrust), cfg.params.hover_thrust, rtol=1e-6)
    goal_rel = np.asarray(s.goal - s.gate.center)
    np.testing.assert_allclose(np.linalg.norm(goal_rel, axis=1), 1.5, rtol=1e-5)
    assert s.obs["privileged"].shape == (512, 29)


def test_reset_ranges_off_their_defaults():
    """Every range of SPEC §5's reset, narrowed: the starts stay inside them and the goal sits goal_offset past the gate."""
    cfg = EnvConfig(
        physics="jax",
        gate_z=(1.3, 1.4),
        gate_yaw_max=math.radians(5.0),
        start_distance=(1.0, 1.2),
        start_lateral=0.1,
        start_vertical=0.05,
        start_speed=0.05,
        start_yaw_dev=math.radians(3.0),
        start_tilt=math.radians(2.0),
        goal_offset=1.0,
    )
    s = jax.jit(jax.vmap(GapEnv(cfg).reset))(jax.random.split(jax.random.PRNGKey(1), 512))
    g, p = np.asarray(s.gate.center), np.asarray(s.quad.pos)
    assert g[:, 2].min() >= 1.3 and g[:, 2].max() <= 1.4
    gate_yaw, yaw = np.asarray(jax.vmap(qm.yaw)(s.gate.quat)), np.asarray(jax.vmap(qm.yaw)(s.quad.quat))
    assert np.abs(gate_yaw).max() <= math.radians(5.0) + 1e-5
    d = np.linalg.norm((p - g)[:, :2], axis=1)
    assert d.min() >= 1.0 - 1e-5 and d.max() <= math.hypot(1.2, 0.1) + 1e-5
    assert np.abs(p[:, 2] - g[:, 2]).max() <= 0.05 + 1e-5 and np.abs(np.asarray(s.quad.vel)).max() <= 0.05
    assert np.abs(yaw - gate_yaw).max() <= math.radians(3.0) + 1e-3
    z_body = np.asarray(jax.vmap(qm.quat_to_rot)(s.quad.quat))[:, :, 2]  # tilt from roll and pitch within ±2° each
    assert np.arccos(np.clip(z_body[:, 2], -1, 1)).max() <= math.hypot(math.radians(2.0), math.radians(2.0)) + 1e-4
    np.testing.assert_allclose(np.linalg.norm(np.asarray(s.goal) - g, axis=1), 1.0, rtol=1e-5)


def scripted(env, pos, vel, steps):
    s = env.reset(jax.random.PRNGKey(0))
    s = s.replace(gate=GATE, goal=GOAL, quad=quad(pos, vel))
    step = jax.jit(env.step)
    hover = jnp.asarray(env.config.params.hover_action)
    for _ in range(steps):
        s = step(s, hover)
        if bool(s.done):
            break
    return s


@pytest.mark.parametrize("physics", ["jax", "mjx"])
def test_clean_traversal_and_collision(physics):
    """A clean pass; a pass whose box clips the top bar: by default (SPEC's revision) the collision latches and the
    flight goes on through the frame, paying r_clear; under the first task it ends the episode with the penalty."""
    env = GapEnv(EnvConfig(physics=physics))
    s = scripted(env, [-0.5, 0.0, 1.4], [3.0, 0.0, 0.0], 30)
    assert bool(s.metrics["traversed"]) and bool(s.metrics["clean"]) and not bool(s.terminated)
    clip = ([-0.5, 0.0, 1.47], [3.0, 0.0, 0.0])  # top of the box clips the top bar
    s = scripted(env, *clip, 30)
    assert not bool(s.terminated) and bool(s.metrics["collision"]) and bool(s.metrics["traversed"])
    assert not bool(s.metrics["clean"]) and float(s.metrics["r_collision"]) == 0.0
    first = GapEnv(make_env(physics=physics, **FIRST_TASK))
    s = scripted(first, *clip, 30)
    assert bool(s.terminated) and bool(s.metrics["collision"]) and not bool(s.metrics["clean"])
    assert float(s.metrics["r_collision"]) == -first.config.reward.w_collision


def test_accelerometer_noise():
    """accel_noise adds zero-mean Gaussian noise of that σ to the accelerometer's three values (privileged 7-9),
    and nothing else (SPEC §4.4)."""
    s = GapEnv(EnvConfig(physics="jax")).reset(jax.random.PRNGKey(0))
    noisy = GapEnv(EnvConfig(physics="jax", accel_noise=0.5))
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    obs = np.asarray(jax.jit(jax.vmap(lambda k: noisy.observe(s, k)["privileged"]))(keys))
    clean = np.asarray(GapEnv(EnvConfig(physics="jax")).observe(s, keys[0])["privileged"])
    diff = obs - clean
    np.testing.assert_allclose(diff[:, :7], 0.0, atol=1e-6)
    np.testing.assert_allclose(diff[:, 10:], 0.0, atol=1e-6)
    assert np.abs(diff[:, 7:10].mean(axis=0)).max() < 0.05 and np.allclose(diff[:, 7:10].std(axis=0), 0.5, rtol=0.06)


def test_termination_thresholds_off_their_defaults():
    """z_min and max_distance end the episode where they are set, not at SPEC's 0.05 m and 4 m."""
    low = scripted(GapEnv(EnvConfig(physics="jax", z_min=1.3)), [-1.5, 0.0, 1.25], [0.0, 0.0, 0.0], 3)
    assert bool(low.terminated) and bool(low.metrics["crashed_floor"]) and not bool(low.metrics["out_of_bounds"])
    near = scripted(GapEnv(EnvConfig(physics="jax", max_distance=1.0)), [-1.5, 0.0, 1.4], [0.0, 0.0, 0.0], 3)
    assert bool(near.terminated) and bool(near.metrics["out_of_bounds"]) and not bool(near.metrics["crashed_floor"])
    ok = scripted(GapEnv(EnvConfig(physics="jax")), [-1.5, 0.0, 1.25], [0.0, 0.0, 0.0], 3)
    assert not bool(ok.terminated)


def test_flying_around_the_frame_is_a_miss():
    """Crossing the gate plane beside the frame: P latches (SPEC §5) but the pass is not clean, and r_clear charges
    the corners' saturated protrusion; with miss_terminates the episode ends there with the collision penalty."""
    beside = ([-0.3, 0.6, 1.4], [3.0, 0.0, 0.0])  # 0.6 m to the side: clear of the 0.68 m wide frame
    env = GapEnv(EnvConfig(physics="jax"))
    s = scripted(env, *beside, 30)
    assert not bool(s.terminated) and bool(s.metrics["traversed"]) and not bool(s.metrics["clean"])
    assert not bool(s.metrics["collision"])
    first = GapEnv(make_env(physics="jax", **FIRST_TASK))
    s = scripted(first, *beside, 30)
    assert bool(s.terminated) and bool(s.metrics["missed"]) and not bool(s.metrics["collision"])
    assert float(s.metrics["r_collision"]) == -first.config.reward.w_collision and not bool(s.metrics["clean"])
    s = scripted(first, [-0.5, 0.0, 1.4], [3.0, 0.0, 0.0], 30)  # through the opening: no miss
    assert not bool(s.metrics["missed"]) and bool(s.metrics["clean"]) and not bool(s.terminated)


def test_roll_error_at_the_gate():
    """Gate roll minus drone roll about the gate normal: φ_g for a level drone, 0 when aligned, any yaw; the env
    latches it at the first crossing (the scripted clean pass of a level gate: 0)."""
    from mjx_gap.env import roll_error

    for roll, yaw in ((0.5, 0.0), (-1.2, 0.3)):
        gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), roll, yaw)
        assert float(roll_error(gate, LEVEL)) == pytest.approx(roll, abs=1e-5)
        assert float(roll_error(gate, gate.quat)) == pytest.approx(0.0, abs=1e-5)
        assert float(roll_error(gate, qm.euler_quat(0.3 * roll, 0.0, yaw))) == pytest.approx(0.7 * roll, abs=1e-5)
    env = GapEnv(EnvConfig(physics="jax"))
    s = scripted(env, [-0.5, 0.0, 1.4], [3.0, 0.0, 0.0], 30)
    assert bool(s.metrics["traversed"]) and abs(float(s.metrics["roll_error_at_gate"])) < 1e-4
    assert np.isnan(float(env.reset(jax.random.PRNGKey(0)).metrics["roll_error_at_gate"]))


def test_nonfinite_state_terminates_and_is_counted():
    env = GapEnv(EnvConfig(physics="jax"))
    s = env.reset(jax.random.PRNGKey(1))
    s = s.replace(quad=s.quad.replace(vel=jnp.array([jnp.nan, 0.0, 0.0])))
    n = jax.jit(env.step)(s, jnp.zeros(4))
    assert bool(n.terminated) and bool(n.metrics["nonfinite"])
    assert np.isfinite(float(n.reward)) and np.all(np.isfinite(np.asarray(n.obs["privileged"])))


@pytest.mark.parametrize("bad", [jnp.nan, jnp.inf])
def test_nonfinite_action_ends_the_episode_as_nonfinite(bad):
    """A non-finite action (a diverged policy) ends that world's episode, counted as non-finite, with a finite state,
    reward and observation; an auto-resetting batch goes on from a fresh episode."""
    env = GapEnv(EnvConfig(physics="jax"))
    s = env.reset(jax.random.PRNGKey(2))
    n = jax.jit(env.step)(s, jnp.array([bad, 0.0, 0.0, 0.0]))
    assert bool(n.terminated) and bool(n.metrics["nonfinite"]) and not bool(n.metrics["success"])
    assert np.isfinite(float(n.reward)) and np.all(np.isfinite(np.asarray(n.obs["privileged"])))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(n.quad))
    venv = VecEnv(env, 2)
    b = venv.reset(jax.random.PRNGKey(3))
    nxt, stepped = jax.jit(venv.step)(b, jnp.array([[bad, 0, 0, 0], [0.0, 0, 0, 0]]))
    assert np.asarray(stepped.metrics["nonfinite"]).tolist() == [True, False]
    assert int(nxt.step[0]) == 0 and int(nxt.step[1]) == 1  # world 0 reset, world 1 flies on
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(nxt.quad))


def test_step_frozen_holds_finished_worlds():
    """Worlds that end stay bit-identical from their last step on; the others step as step_batch steps them."""
    env = GapEnv(EnvConfig(physics="jax", episode_steps=40, goal_hold_steps=20))
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 3))
    s = s.replace(quad=s.quad.replace(vel=s.quad.vel.at[0].set(jnp.nan)))  # world 0 ends at its first step
    s = s.replace(done=s.done.at[1].set(True))  # world 1 counts as finished before it starts
    act = jnp.tile(jnp.asarray(env.config.params.hover_action), (3, 1))
    frozen, free = jax.jit(lambda s: step_frozen(env, s, act)), jax.jit(lambda s: step_batch(env, s, act))
    for t in range(45):
        nxt, ref = frozen(s), free(s)
        for old, new, r in zip(jax.tree.leaves(s), jax.tree.leaves(nxt), jax.tree.leaves(ref)):
            old, new, r = np.asarray(old), np.asarray(new), np.asarray(r)
            for w in range(3):
                np.testing.assert_array_equal(new[w], old[w] if bool(s.done[w]) else r[w])
        if t == 0:
            assert np.asarray(nxt.done).tolist() == [True, True, False]
        s = nxt
    assert np.all(np.asarray(s.done))  # world 2 is truncated at step 40 and then held too


@pytest.mark.parametrize("offset, tolerance, success", [(0.0, 0.3, True), (0.1, 0.3, True), (0.1, 0.05, False)])
def test_success_bookkeeping_and_truncation(offset, tolerance, success):
    """A clean crossing, then a hover ``offset`` beside the goal for the whole hold: a success exactly when the
    offset lies within goal_tolerance."""
    cfg = EnvConfig(physics="jax", episode_steps=120, goal_hold_steps=100, goal_tolerance=tolerance)
    env = GapEnv(cfg)
    s = env.reset(jax.random.PRNGKey(0))
    s = s.replace(
        gate=GATE,
        goal=GOAL,
        quad=quad([1.5, offset, 1.4], [0.0, 0.0, 0.0]),
        passed=jnp.array(True),
        clean_cross=jnp.array(True),
    )
    step = jax.jit(env.step)
    hover = jnp.asarray(cfg.params.hover_action)
    for _ in range(120):
        s = step(s, hover)
    assert bool(s.truncated) and not bool(s.terminated) and bool(s.metrics["success"]) is success


def test_lowdim_holds_the_previous_action_unless_ablated():
    cfg = EnvConfig(physics="jax", visual=True)
    a = jnp.array([0.1, -0.3, 0.2, 0.05])
    low = {}
    for keep in (True, False):
        env = GapEnv(dataclasses.replace(cfg, lowdim_prev_action=keep))
        low[keep] = np.asarray(env.step(env.reset(jax.random.PRNGKey(3)), a).obs["lowdim"])
        assert low[keep].shape == (12,)
        np.testing.assert_allclose(low[keep][8:12], np.asarray(a) * 10.0 if keep else 0.0, atol=1e-6)
    np.testing.assert_allclose(low[False][:8], low[True][:8], atol=1e-6)  # the rest (roll, pitch, acc, goal) kept
    assert np.abs(low[False][:8]).max() > 0


def test_vecenv_autoreset_and_shapes():
    env = GapEnv(EnvConfig(physics="jax", episode_steps=100, goal_hold_steps=10, visual=True))
    venv = VecEnv(env, 4)
    s = venv.reset(jax.random.PRNGKey(0))
    assert s.obs["mask"].shape == (4, 84, 300) and s.obs["lowdim"].shape == (4, 12)
    step = jax.jit(venv.step)
    a = jnp.tile(jnp.asarray(env.config.params.hover_action), (4, 1))
    for _ in range(100):
        s, stepped = step(s, a)
    assert bool(jnp.all(stepped.truncated)) and bool(jnp.all(s.step == 0))
    with pytest.raises(ValueError, match="shape"):
        venv.step(s, jnp.zeros((3, 4)))


def test_bad_config():
    with pytest.raises(ValueError, match="physics"):
        EnvConfig(physics="bullet")
    with pytest.raises(ValueError, match="gate_shape"):
        EnvConfig(gate_shape="hexagon")
    with pytest.raises(ValueError, match="shape"):
        GapEnv(EnvConfig(physics="jax")).step(
            GapEnv(EnvConfig(physics="jax")).reset(jax.random.PRNGKey(0)), jnp.zeros(3)
        )


@pytest.mark.parametrize("substeps", [5, 10])
def test_substeps_set_the_physics_interval(substeps):
    """One control step of full thrust from hover, pure-JAX model: the thrust lags by exp(-h/τ) per substep of
    h = dt / substeps and each substep applies its end thrust, so the climb speed after the step depends on N."""
    env = GapEnv(make_env(physics="jax", substeps=substeps))
    p = env.config.params
    s = env.reset(jax.random.PRNGKey(0)).replace(gate=GATE, goal=GOAL, quad=quad([-1.0, 0.0, 1.4], [0.0, 0.0, 0.0]))
    s = jax.jit(env.step)(s, jnp.array([1.0, 0.0, 0.0, 0.0]))
    v, rise, thrust = _full_thrust_step(p, env.config.dt, substeps)
    assert float(s.quad.vel[2]) == pytest.approx(v, rel=1e-4)
    assert float(s.quad.pos[2]) == pytest.approx(1.4 + rise, abs=1e-6)
    assert float(s.quad.thrust) == pytest.approx(thrust, rel=1e-5)
    other = 15 - substeps  # the climb speed of the other substep count differs by more than the tolerance
    assert abs(v - _full_thrust_step(p, env.config.dt, other)[0]) > 1e-3


def _full_thrust_step(p, dt, n):
    """(climb speed, height gained, thrust) after one control step of n substeps at full thrust from hover."""
    h, thrust, v, z = dt / n, p.hover_thrust, 0.0, 0.0
    for _ in range(n):
        thrust = p.thrust_max + (thrust - p.thrust_max) * math.exp(-h / p.tau_thrust)
        a = thrust / p.mass - 9.81
        z, v = z + v * h + 0.5 * a * h * h, v + a * h
    return v, z, thrust
