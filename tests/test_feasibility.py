"""The open-loop feasibility tool: plan parameterisation, rollout, cost gradient, and a solved level gate."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.env import EnvConfig, full_distribution
from mjx_gap.geometry import box_gate_separation
from mjx_gap.physics import full_step_poses
from mjx_gap.tools import feasibility as fe

CFG = full_distribution(EnvConfig(physics="jax"))


def test_knots_round_trip_and_interpolation():
    rng = np.random.default_rng(0)
    z = jnp.asarray(rng.normal(0, 0.5, (7, 4)), jnp.float32)
    a = fe.knots_to_actions(z, 30, 5)
    assert a.shape == (30, 4)
    np.testing.assert_allclose(a[::5], np.tanh(z[:6]), atol=1e-6)  # at the knots: the knots themselves
    np.testing.assert_allclose(a[2], np.tanh(0.6 * z[0] + 0.4 * z[1]), atol=1e-6)  # linear in between
    np.testing.assert_allclose(fe.actions_to_knots(a, 5)[:6], z[:6], atol=1e-4)


def test_rollout_scan_equals_plain_loop():
    gate, start, _ = fe.nominal_problem(math.radians(30), CFG)
    acts = fe.knots_to_actions(fe.hover_knots(CFG.params, 10, 5), 10, 5)
    pos, quat, vel = fe.rollout_poses(CFG.params, start, acts, gate)
    s = start
    for k in range(10):
        s, p, q = full_step_poses(CFG.params, s, acts[k], gate, backend="jax")
        np.testing.assert_allclose(pos[k], p, atol=1e-6)
        np.testing.assert_allclose(quat[k], q, atol=1e-6)
        np.testing.assert_allclose(vel[k], s.vel, atol=1e-6)


def test_cost_terms_and_gradient_match_finite_differences():
    gate, start, goal = fe.nominal_problem(math.radians(45), CFG)
    steps, knot = 60, 5
    z = fe.hover_knots(CFG.params, steps, knot)
    c, aux = fe.cost(z, CFG.params, start, gate, goal, steps, knot, steps - 50)
    # hovering 2 m in front of the gate: no frame or floor cost, and the plan's closest approach is the start pose
    assert float(aux["frame"]) == 0.0 and float(aux["floor"]) == 0.0
    sep0 = float(box_gate_separation(start.pos, start.quat, gate))
    assert 1.5 < float(aux["min_sep"]) <= sep0 + 1e-4
    # far from every kink (relu terms inactive): the gradient is the derivative of a smooth function
    f = lambda zz: fe.cost(zz, CFG.params, start, gate, goal, steps, knot, steps - 50)[0]  # noqa: E731
    g = jax.grad(f)(z)
    d = jnp.asarray(np.random.default_rng(1).normal(size=z.shape), jnp.float32)
    d = d / jnp.linalg.norm(d)
    eps = 1e-3
    fd = (float(f(z + eps * d)) - float(f(z - eps * d))) / (2 * eps)
    assert np.isfinite(np.asarray(g)).all()
    assert abs(fd - float(jnp.sum(g * d))) <= 0.05 * abs(fd) + 1e-3


def test_level_gate_is_solved_and_replays_cleanly():
    res = fe.solve([0.0], CFG, steps=150, knot=5, iters=300, inits=("hover",), log=lambda *_: None)
    (r,) = res
    after = r["tries"][0]["after"]
    assert r["feasible"], after
    assert after["clean"] and not after["collision"] and after["d_goal_end"] < 0.3
    assert np.asarray(r["actions"]).shape == (150, 4)


def test_cli_rejects_bad_input(tmp_path):
    with pytest.raises(SystemExit):
        fe.main(["--steps", "152", "--knot", "5"])
    with pytest.raises(SystemExit):
        fe.main(["--init", "expert", "--expert", str(tmp_path / "missing")])
    with pytest.raises(SystemExit):
        fe.main(["--out", str(tmp_path / "no" / "such" / "dir" / "x.json")])
    with pytest.raises(SystemExit):
        fe.main(["--starts", "4"])  # needs --plans
    with pytest.raises(SystemExit):
        fe.main(["--starts", "4", "--plans", str(tmp_path / "missing.json")])


def test_speed_limit_adds_cost_and_gates_feasibility():
    gate, start, goal = fe.nominal_problem(0.0, CFG)
    z = fe.hover_knots(CFG.params, 60, 5)  # the forward pitch makes the plan move (under 1 m/s)
    free, _ = fe.cost(z, CFG.params, start, gate, goal, 60, 5, 10)
    capped, _ = fe.cost(z, CFG.params, start, gate, goal, 60, 5, 10, max_speed=0.01)
    loose, _ = fe.cost(z, CFG.params, start, gate, goal, 60, 5, 10, max_speed=50.0)
    assert float(capped) > float(free) and float(loose) == pytest.approx(float(free))
    out = dict(clean=True, collision=False, floor=False, out_of_bounds=False, d_goal_end=0.1, max_speed=6.0)
    assert fe.passed_cleanly(out) and fe.passed_cleanly(out, 6.0) and not fe.passed_cleanly(out, 5.0)
    assert not fe.passed_cleanly(dict(out, d_goal_end=0.4))


def test_trace_agrees_with_replay_and_the_expert_flies_a_level_gate():
    acts = fe.knots_to_actions(fe.hover_knots(CFG.params, 40, 5), 40, 5)
    t = fe.trace(0.0, CFG, actions=acts, with_state=True)
    out = fe.replay(acts, 0.0, CFG)
    assert t["p_gate"].shape == (40, 3) and t["action"].shape == (40, 4)
    np.testing.assert_allclose(t["pos"][-1], np.asarray(t["final"].quad.pos), atol=1e-6)
    assert out["steps"] == int(t["final"].step) and out["max_speed"] == pytest.approx(float(t["speed"].max()), abs=1e-6)
    with pytest.raises(ValueError, match="exactly one"):
        fe.trace(0.0, CFG)
    # the committed expert crosses a level gate cleanly from the nominal start (measured with MJX in the docs)
    flown = fe.fly("pretrained/expert_first", 0.0, CFG, steps=150)
    assert flown["clean"] and not flown["collision"] and flown["d_goal_end"] < 0.3


def test_cli_fly_expert_writes_json_for_the_revised_plant(tmp_path):
    out = tmp_path / "flights.json"
    assert (
        fe.main(
            [
                "--fly-expert",
                "--plant",
                "revised",
                "--physics",
                "jax",
                "--roll-deg",
                "0",
                "--steps",
                "60",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    import json

    d = json.loads(out.read_text())
    assert d["plant"] == "revised" and d["steps"] == 60 and len(d["flights"]) == 1
    assert d["flights"][0]["roll_deg"] == 0 and d["flights"][0]["steps"] == 60
    assert not (tmp_path / "flights.json.tmp").exists()


def test_mirrored_plan_flies_the_mirrored_gate():
    """Gate roll φ -> −φ is the reflection y -> −y of the nominal task: MIRROR maps one plan onto the other."""
    rng = np.random.default_rng(3)
    acts = np.asarray(fe.knots_to_actions(fe.hover_knots(CFG.params, 40, 5), 40, 5))
    acts = acts + np.concatenate([np.zeros((40, 1)), 0.2 * rng.uniform(-1, 1, (40, 3))], 1).astype(np.float32)
    a = fe.trace(math.radians(30), CFG, actions=acts)
    b = fe.trace(math.radians(-30), CFG, actions=acts * fe.MIRROR)
    np.testing.assert_allclose(a["p_gate"][:, [0, 2]], b["p_gate"][:, [0, 2]], atol=1e-4)
    np.testing.assert_allclose(a["p_gate"][:, 1], -b["p_gate"][:, 1], atol=1e-4)
    np.testing.assert_allclose(a["roll_error_deg"], -b["roll_error_deg"], atol=1e-2)


def test_sampled_problems_follow_the_reset_distribution():
    probs = fe.sample_problems(CFG, jax.random.PRNGKey(0), 16)
    assert len(probs) == 16
    for gate, start, goal in probs:
        d = -float(gate.to_gate_frame(start.pos)[0])
        assert 1.5 - 1e-4 <= d <= 2.5 + 1e-4  # SPEC: d along the yawed axis, which the gate's roll leaves unchanged
        assert abs(float(np.degrees(jax.numpy.arctan2(gate.rot()[1, 0], gate.rot()[0, 0])))) <= 20.0 + 1e-3
        np.testing.assert_allclose(float(jnp.linalg.norm(goal - gate.center)), CFG.goal_offset, atol=1e-5)
    rolls = [float(np.degrees(fe.qm.roll_pitch(g.quat)[0])) for g, _, _ in probs]
    assert max(rolls) > 0 > min(rolls) and max(abs(r) for r in rolls) <= 90.0 + 1e-3


def test_solve_starts_retries_the_next_nominal_plans():
    # 0.6 s plans cannot reach a goal 3 m or more away, so every attempt is infeasible and all `tries` are used
    nominal = [
        dict(roll_deg=r, actions=np.tile(np.asarray(CFG.params.hover_action), (60, 1)).tolist()) for r in (0, 45)
    ]
    rows = fe.solve_starts(CFG, jax.random.PRNGKey(1), 1, nominal, steps=60, iters=2, log=lambda *_: None, tries=2)
    (row,) = rows
    assert row["attempts"] == 2 and not row["feasible"]
    assert row["init_roll_deg"] in (0.0, 45.0) and set(row["after"]) >= {"clean", "collision", "d_goal_end"}
    with pytest.raises(ValueError, match="no nominal plans"):
        fe.solve_starts(CFG, jax.random.PRNGKey(1), 1, [], steps=60)
