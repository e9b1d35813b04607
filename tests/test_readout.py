"""The state-reading visual policy (mjx_gap.algos.readout): the privileged observation rebuilt from a reading, the
packed masks, the run directory (resume, refusals) and train.evaluate on it."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap import estimate
from mjx_gap import math as qm
from mjx_gap.algos.readout.train import (
    ReadoutConfig,
    ReadoutNet,
    _unpack,
    fit_readout,
    gate_relative_attitude,
    init_params,
    load_readout,
    load_readout_policy,
    pose_to_reading,
    reading_to_pose,
    reading_to_privileged,
    targets,
    visual_env,
)
from mjx_gap.env import GapEnv
from mjx_gap.policy import load_policy

TEACHER = "pretrained/expert_track"


@pytest.fixture(scope="module")
def states():
    tcfg = load_policy(TEACHER)[0]
    env = GapEnv(dataclasses.replace(visual_env(tcfg), physics="jax"))
    return env, jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 6))


def test_true_reading_rebuilds_the_privileged_observation(states):
    """Reading the true values gives back SPEC §7's observation, the attitude's yaw measured from the gate's; with
    read="corners" exactly the observation. euler(roll, pitch from the low-dim values, read yaw) is that attitude."""
    env, s = states
    priv = s.obs["privileged"]
    for read in ("corners", "state"):
        rebuilt = jax.vmap(lambda t, o, read=read: reading_to_privileged(t, o, read))(targets(s, read), s.obs)
        want = priv if read == "corners" else priv.at[:, 3:7].set(gate_relative_attitude(s.quad.quat, s.gate.quat))
        q = rebuilt[:, 3:7] * jnp.sign(rebuilt[:, 3:4])
        np.testing.assert_allclose(np.asarray(rebuilt.at[:, 3:7].set(q)), np.asarray(want), atol=2e-5)
    # the gate's yaw is removed: turning the world about z leaves the relative attitude unchanged
    turn = qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), 0.7)
    q_turned = jax.vmap(qm.quat_mul, in_axes=(None, 0))(turn, s.quad.quat)
    g_turned = jax.vmap(qm.quat_mul, in_axes=(None, 0))(turn, s.gate.quat)
    np.testing.assert_allclose(
        np.asarray(gate_relative_attitude(q_turned, g_turned)),
        np.asarray(gate_relative_attitude(s.quad.quat, s.gate.quat)),
        atol=1e-5,
    )
    assert float(jnp.abs(jax.vmap(qm.yaw)(s.gate.quat)).max()) > 0.05  # the check above is not at yaw 0


def test_packed_masks_unpack_to_the_rendered_ones_and_read_the_same(states):
    env, s = states
    mask = s.obs["mask"]  # (6, 84, 300) bool
    packed = jnp.packbits(mask, axis=-1)
    assert packed.shape == (6, 84, 38) and packed.dtype == jnp.uint8
    np.testing.assert_array_equal(np.asarray(_unpack(packed, 300)), np.asarray(mask, np.uint8))
    net = ReadoutNet(19)
    p = init_params(net, 300, jax.random.PRNGKey(1))
    a, _ = net.apply(p, mask[None], s.obs["lowdim"][None])
    b, _ = net.apply(p, _unpack(packed, 300)[None], s.obs["lowdim"][None])
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    assert a.shape == (1, 6, 19)


def test_policy_carries_the_gru_as_the_fit_unrolls_it(states):
    """Step by step with its carry, the policy acts as the expert does on the reading that the sequence model gives
    for the same observations unrolled from the zero state (what the fit fits is what flies)."""
    from mjx_gap.algos.readout.train import readout_policy
    from mjx_gap.env import step_batch
    from mjx_gap.policy import make_policy

    env, s = states
    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    teacher = make_policy(tcfg, actor, stats)
    net = ReadoutNet(19)
    params = init_params(net, 300, jax.random.PRNGKey(2))
    mean, spread = jnp.linspace(-1.0, 1.0, 19), jnp.linspace(0.5, 1.5, 19)
    policy = readout_policy(teacher, net, params, mean, spread, "state")
    obs, carry, acts = [], jnp.zeros(256), []
    for _ in range(4):  # world 0, actions of the policy itself
        o = jax.tree.map(lambda x: x[0], s.obs)
        a, carry = jax.jit(policy.step)(o, carry)
        obs.append(o)
        acts.append(a)
        s = step_batch(env, s, jnp.broadcast_to(a, (s.obs["lowdim"].shape[0], 4)))
    seq = jax.tree.map(lambda *x: jnp.stack(x), *obs)
    est = net.apply(params, seq["mask"][None], seq["lowdim"][None])[0][0] * spread + mean  # (4, 19)
    for t in range(4):
        priv = reading_to_privileged(est[t], jax.tree.map(lambda x, t=t: x[t], seq), "state")
        want, _ = teacher.step(dict(privileged=priv), jnp.zeros(0))
        np.testing.assert_allclose(np.asarray(acts[t]), np.asarray(want), atol=2e-5)
    assert float(jnp.abs(acts[3] - acts[0]).max()) > 1e-4  # the steps differ, so the carry is tested


def test_config_refuses_bad_values():
    for bad, match in (
        (dict(read="velocity"), "read"),
        (dict(beta=1.5), "beta"),
        (dict(episodes=0), "episodes"),
        (dict(episodes=1), "nothing to fit"),
        (dict(lr=0.0), "lr"),
        (dict(physics="gpu"), "physics"),
        (dict(episodes=96, chunk=64), "multiple"),
        (dict(pose_std_deg=(1.0, 0.0)), "pose_std_deg"),
        (dict(refine_pixels=True), "refine_pixels"),
        (dict(read="pose", refine_pixels=True), "refine_pixels"),
        (dict(val_fraction=1.0), "val_fraction"),
    ):
        with pytest.raises(ValueError, match=match):
            ReadoutConfig(**bad)


def test_run_resumes_exactly_after_a_round_and_evaluates(tmp_path, capsys):
    """Two rounds (the second flown half by the readout policy) in one call and in two (stop after round 0): the same
    weights; the fit lowers the held-out corner error; another config in the directory is refused; train.evaluate
    flies the run."""
    from mjx_gap.train.evaluate import main as evaluate_main

    cfg = ReadoutConfig(episodes=6, steps=12, updates=4, batch=2, rounds=2, val_fraction=0.34, lr=3e-3)
    logs = []
    h_full = fit_readout(cfg, str(tmp_path / "full"), log=logs.append)
    fit_readout(cfg, str(tmp_path / "split"), log=logs.append, stop_after=1)
    assert len(load_readout(str(tmp_path / "split"))[4]["rounds"]) == 1
    h_split = fit_readout(dataclasses.replace(cfg, eval_episodes=2), str(tmp_path / "split"), log=logs.append)
    assert 0.0 <= h_split["rounds"][1]["eval_success"] <= 1.0 and "eval_success" not in h_split["rounds"][0]
    assert any("round 1: alone on 2 train-suite episodes" in line for line in logs)
    assert any("resuming" in line for line in logs)
    assert [r["fraction_flown_by_readout"] for r in h_full["rounds"]] == [0.0, 0.5]
    assert "held_out_this_round" in h_full["rounds"][1] and "held_out_this_round" not in h_full["rounds"][0]
    assert h_full["rounds"][0]["episodes_by_readout"] == 0 and 0 <= h_full["rounds"][1]["episodes_by_readout"] <= 6
    again = fit_readout(cfg, str(tmp_path / "full"), log=logs.append)
    assert json.dumps(again) == json.dumps(h_full) and "nothing to do" in logs[-1]
    for a, b in zip(
        jax.tree.leaves(load_readout(str(tmp_path / "full"))[1]),
        jax.tree.leaves(load_readout(str(tmp_path / "split"))[1]),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    same = lambda h: json.dumps(  # noqa: E731 (NaN-safe)
        {k: v for k, v in h["rounds"][1].items() if k != "seconds" and not k.startswith("eval_")}
    )
    assert same(h_full) == same(h_split)
    r0 = h_full["rounds"][0]
    assert r0["held_out"]["corners_cm_before"] < r0["held_out_before"]["corners_cm_before"]
    assert np.isfinite(r0["held_out"]["velocity_cm_s"]) and np.isfinite(r0["held_out"]["yaw_deg"])
    with open(tmp_path / "full" / "config.json") as f:
        meta = json.load(f)
    assert meta["algo"] == "readout" and meta["config"]["env"]["visual"] and meta["readout"]["episodes"] == 6
    with pytest.raises(ValueError, match="other settings"):
        fit_readout(dataclasses.replace(cfg, steps=16), str(tmp_path / "full"))
    os.makedirs(tmp_path / "other")
    with open(tmp_path / "other" / "config.json", "w") as f:
        json.dump(dict(config={}), f)
    with pytest.raises(ValueError, match="another kind"):
        fit_readout(cfg, str(tmp_path / "other"))
    out = str(tmp_path / "ev.json")
    assert (
        evaluate_main(["--checkpoint", str(tmp_path / "full"), "--episodes", "2", "--physics", "jax", "--json", out])
        == 0
    )
    with open(out) as f:
        res = json.load(f)["results"]["train"]
    assert res["episodes"] == 2 and 0.0 <= res["success"] <= 1.0
    from mjx_gap.viz.rollout import rollout  # viz.rollout films it: the masks the policy saw

    run_cfg, policy = load_readout_policy(str(tmp_path / "full"))
    traj = rollout(dataclasses.replace(run_cfg.env, physics="jax"), policy, jax.random.PRNGKey(0), steps=3)
    assert traj["mask"].shape[1:] == (84, 300) and traj["mask"].any()


def test_pose_reading_flies_the_expert_on_the_tracker_filter(tmp_path, states):
    """read="pose": the reading (ψ, cos 2φ, sin 2φ) round-trips the pose across φ's wrap; the policy steps the
    tracker's filter with the read pose, so with the network's reading replaced by the truth it acts as the expert on
    estimate.track_pose of the true pose; a small run writes the pose errors and its policy loads with that carry."""
    from mjx_gap.algos.readout.train import HIDDEN, readout_policy
    from mjx_gap.policy import make_policy

    env, s = states
    tc = estimate.TrackerConfig.from_env(env.config)
    pose = jnp.array([[0.1, 1.55], [-0.2, -1.55], [0.0, 0.3]])  # φ near ±90°: the same gate
    back = reading_to_pose(pose_to_reading(pose, tc.roll_period) * jnp.array([1.0, 3.0, 3.0]), tc.roll_period)
    np.testing.assert_allclose(np.asarray(back), np.asarray(pose), atol=1e-5)
    want = jax.vmap(lambda p: estimate.pose_of(p, tc))(s.obs["privileged"])
    np.testing.assert_allclose(
        np.asarray(reading_to_pose(targets(s, "pose", tc), tc.roll_period)), np.asarray(want), atol=1e-5
    )
    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    teacher = make_policy(tcfg, actor, stats)
    net = ReadoutNet(3)
    params = init_params(net, 300, jax.random.PRNGKey(2))
    with pytest.raises(ValueError, match="tracker"):
        readout_policy(teacher, net, params, jnp.zeros(3), jnp.ones(3), "pose")
    # a zero last layer and the truth as the mean: the policy reads the true pose of world 0
    dense = jax.tree.map(jnp.zeros_like, params["params"]["Dense_0"])
    params = {"params": {**params["params"], "Dense_0": dense}}
    o = jax.tree.map(lambda x: x[0], s.obs)
    policy = readout_policy(teacher, net, params, targets(s, "pose", tc)[0], jnp.ones(3), "pose", tc)
    assert policy.carry_dim == HIDDEN + estimate.STATE_SIZE
    act, carry = jax.jit(policy.step)(o, jnp.zeros(policy.carry_dim))
    ts = estimate.track_pose(jnp.zeros(estimate.STATE_SIZE), want[0], True, o["lowdim"], tc)
    np.testing.assert_allclose(np.asarray(carry[HIDDEN:]), np.asarray(ts), atol=1e-5)
    expected, _ = teacher.step(dict(privileged=estimate.privileged(ts, o["lowdim"], tc)), jnp.zeros(0))
    np.testing.assert_allclose(np.asarray(act), np.asarray(expected), atol=1e-5)
    cfg = ReadoutConfig(read="pose", episodes=4, steps=8, updates=2, batch=2, val_fraction=0.25, pose_std_deg=(0.5, 2))
    hist = fit_readout(cfg, str(tmp_path / "pose"), log=lambda _: None)
    held = hist["rounds"][0]["held_out"]
    assert set(held) == {"corners_cm_before", "corners_cm_after", "yaw_deg", "gate_roll_deg", "yaw_held_deg"}
    assert np.isfinite(held["yaw_deg"]) and np.isfinite(held["gate_roll_deg"])
    _, loaded = load_readout_policy(str(tmp_path / "pose"))  # its filter fuses the read pose (pose_std_deg)
    assert loaded.carry_dim == HIDDEN + estimate.STATE_SIZE and load_readout(str(tmp_path / "pose"))[0] == cfg
    act, carry = jax.jit(loaded.step)(o, jnp.zeros(loaded.carry_dim))
    assert np.all(np.isfinite(np.asarray(act))) and float(carry[HIDDEN + 24]) > 0  # the pose's covariance kept
    _, refined = load_readout_policy(str(tmp_path / "pose"), refine_pixels=True)  # the pixels refine the reading
    act, carry = jax.jit(refined.step)(o, jnp.zeros(refined.carry_dim))
    assert np.all(np.isfinite(np.asarray(act))) and float(carry[HIDDEN + 1]) == 1.0  # the gate seen
    with pytest.raises(ValueError, match="only pose_std_deg and refine_pixels"):
        load_readout_policy(str(tmp_path / "pose"), episodes=8)


def test_pose_errors_are_the_hand_worked_ones(states):
    """_step_errors with read="pose": episode 0 read 1° off in ψ at every step, episode 1 alternately +1° and -1°, the
    gate roll 2° off in both, the last step unseen (not counted): median |yaw error| 1°, gate roll 2°, yaw held over an
    episode median(1°, mean(+1°, -1°, +1°) = 1/3°) = 2/3°."""
    from mjx_gap.algos.readout.train import _step_errors

    env, s = states
    tc = estimate.TrackerConfig.from_env(env.config)
    true = np.asarray(targets(s, "pose", tc))[:2]  # (2, 3): two episodes' poses, held for 4 steps
    pose = np.asarray(reading_to_pose(jnp.asarray(true), tc.roll_period))
    sign = np.array([[1, 1, 1, 1], [1, -1, 1, -1]], np.float32)
    read = np.repeat(pose[:, None], 4, 1) + np.radians(np.stack([sign, 2 * np.ones_like(sign)], -1))
    rec = dict(
        target=np.repeat(true[:, None], 4, 1),
        lowdim=np.repeat(np.asarray(s.obs["lowdim"])[:2, None], 4, 1),
        alive=np.ones((2, 4), bool),
        ahead=np.ones((2, 4), bool),
        seen=np.ones((2, 4), bool),
    )
    rec["seen"][:, 3] = False
    err = _step_errors(np.asarray(pose_to_reading(jnp.asarray(read), tc.roll_period)), rec, "pose", tc)
    np.testing.assert_allclose([err["yaw_deg"], err["gate_roll_deg"]], [1.0, 2.0], atol=1e-3)
    np.testing.assert_allclose(err["yaw_held_deg"], (1.0 + 1.0 / 3) / 2, atol=1e-3)
    assert err["corners_cm_before"] > 0 and np.isnan(err["corners_cm_after"])


def test_fit_draws_the_same_batches_from_host_or_device_memory(tmp_path, monkeypatch):
    """Data too large for the device's free memory stay on the host (a round of 4,096 flights x 300 steps is 3.9 GB
    of packed masks): the fit gives the same weights either way; the choice follows the device's reported memory."""
    import mjx_gap.algos.readout.train as rt

    class Device:
        def __init__(self, stats):
            self.stats = stats

        def memory_stats(self):
            return self.stats

    data = dict(mask=np.zeros((4, 2**20), np.uint8))  # 4 MiB
    assert rt._fits_device(data, device=Device(dict(bytes_limit=10 * 2**20, bytes_in_use=1 * 2**20)))
    assert not rt._fits_device(data, device=Device(dict(bytes_limit=10 * 2**20, bytes_in_use=3 * 2**20)))
    assert not rt._fits_device(data, device=Device(None))  # the CPU reports nothing: host memory
    cfg = ReadoutConfig(episodes=4, steps=8, updates=3, batch=2, val_fraction=0.25, lr=3e-3)
    weights, logs = [], []
    for where in (True, False):
        monkeypatch.setattr(rt, "_fits_device", lambda arrays, where=where: where)
        fit_readout(cfg, str(tmp_path / str(where)), log=logs.append)
        weights.append(jax.tree.leaves(load_readout(str(tmp_path / str(where)))[1]))
    for a, b in zip(*weights, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert sum("stay in host memory" in line for line in logs) == 1


def test_fitted_steps_and_rate_follow_their_options():
    """fit_after_crossing=False drops the steps past the crossing; read="pose" also the unseen ones; lr_decay=False
    keeps the rate constant, otherwise it falls linearly to 0 over a round's updates."""
    from mjx_gap.algos.readout.train import fit_rate, fitted_steps

    alive = np.array([[1, 1, 1, 0]], bool)
    ahead = np.array([[1, 1, 0, 0]], bool)
    seen = np.array([[0, 1, 1, 1]], bool)
    cfg = ReadoutConfig(read="corners")
    np.testing.assert_array_equal(fitted_steps(cfg, alive, ahead), [[1, 1, 1, 0]])
    cut = dataclasses.replace(cfg, fit_after_crossing=False)
    np.testing.assert_array_equal(fitted_steps(cut, alive, ahead), [[1, 1, 0, 0]])
    pose = dataclasses.replace(cut, read="pose")
    np.testing.assert_array_equal(fitted_steps(pose, alive, ahead, seen), [[0, 1, 0, 0]])
    decay = fit_rate(ReadoutConfig(lr=2e-3, updates=100))
    assert float(decay(0)) == pytest.approx(2e-3) and float(decay(50)) == pytest.approx(1e-3)
    assert fit_rate(ReadoutConfig(lr=2e-3, updates=100, lr_decay=False)) == 2e-3
