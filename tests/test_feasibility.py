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
    flown = fe.fly("pretrained/expert", 0.0, CFG, steps=150)
    assert flown["clean"] and not flown["collision"] and flown["d_goal_end"] < 0.3


def test_cli_fly_expert_writes_json_for_the_revised_plant(tmp_path):
    out = tmp_path / "flights.json"
    assert fe.main(["--fly-expert", "--plant", "revised", "--physics", "jax", "--roll-deg", "0", "--steps", "60",
                    "--out", str(out)]) == 0  # fmt: skip
    import json

    d = json.loads(out.read_text())
    assert d["plant"] == "revised" and d["steps"] == 60 and len(d["flights"]) == 1
    assert d["flights"][0]["roll_deg"] == 0 and d["flights"][0]["steps"] == 60
    assert not (tmp_path / "flights.json.tmp").exists()
