"""Stage 2 by distillation (mjx_gap.algos.distill, train.distill): flights, windows, loss, run directory."""

import dataclasses
import json
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.distill import train as dt
from mjx_gap.algos.qpg.train import ActorSpec, evaluate, load_policy, make_policy
from mjx_gap.env import GapEnv, full_distribution

TEACHER = "pretrained/expert_track"


def _student(steps=24, window=8):
    from train.visual import build_config, make_parser

    cfg = build_config(make_parser().parse_args(["--critic-from", TEACHER, "--single-camera", "--physics", "jax"]))
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, episode_steps=steps, goal_hold_steps=5))


def test_recorded_windows_replay_the_flight_and_the_loss_is_the_hand_worked_mean():
    scfg, window, n = _student(), 8, 2
    tcfg, t_actor, t_stats, _, _ = load_policy(TEACHER)
    spec = ActorSpec(scfg)
    params = spec.init(jax.random.PRNGKey(3))
    env_cfg = dt.flight_env(dt.DistillConfig(), scfg)
    # the rounds fly from SPEC's starts, not the training curriculum's
    assert scfg.env.start_near_gate > 0 and env_cfg == full_distribution(scfg.env)
    assert dt.flight_env(dt.DistillConfig(spec_starts=False), scfg) == scfg.env
    # and each round's student is scored on SPEC's train suite, whatever the flights' starts
    assert dt.eval_env(scfg) == full_distribution(scfg.env) != scfg.env
    fly = dt._collector(scfg, tcfg, env_cfg, n, window, 0.0, privileged=True)
    key = jax.random.PRNGKey(5)
    rec, gates, _ = fly((t_actor, t_stats), params, key, 1.0)  # the teacher alone, no noise
    assert rec["pos"].shape == (n, 24, 3) and rec["carry"].shape == (n, 3, 256) and rec["valid"].dtype == bool
    assert rec["privileged"].shape == (n, 24, 29)
    # plain loop: the same resets, one world at a time, the teacher acting, the student's GRU run alongside
    env, teacher = GapEnv(env_cfg), make_policy(tcfg, t_actor, t_stats)
    step, student = jax.jit(env.step), jax.jit(lambda o, h: spec.apply(params, o, None, h))
    mus, valid = np.zeros((n, 24, 4)), np.zeros((n, 24), bool)
    for i, k in enumerate(jax.random.split(jax.random.split(key)[0], n)):
        s, h = env.reset(k), jnp.zeros(256)
        for t in range(24):
            if t % window == 0:
                # batched vs one-world float32 GRU updates, up to 16 steps in: 1.3e-5 apart has been seen on CPU
                np.testing.assert_allclose(rec["carry"][i, t // window], h, atol=5e-5)
            np.testing.assert_allclose(rec["pos"][i, t], s.quad.pos, atol=1e-5)
            np.testing.assert_allclose(rec["privileged"][i, t], s.obs["privileged"], atol=1e-4)
            a, _ = teacher.step(s.obs, jnp.zeros(0))
            np.testing.assert_allclose(rec["label"][i, t], a, atol=1e-5)  # batched vs one-world float32 sums
            mu, _, h = student(s.obs, h)
            mus[i, t], valid[i, t] = np.asarray(mu), True
            s = step(s, a)
            if bool(s.done):
                break
    np.testing.assert_array_equal(np.asarray(rec["valid"]), valid)
    # windows rebuilt from the records (masks rendered again) give the student's own outputs: the loss against
    # labels of tanh(mu) of the loop is zero, against zero labels the mean of |tanh mu|^2 over valid steps
    ep, st = jnp.array([0, 1, 1]), jnp.array([1, 0, 2])
    batch = dt.take_windows(rec, gates, ep, st, window)
    loop_mu = np.stack([mus[e, s * window : (s + 1) * window] for e, s in zip([0, 1, 1], [1, 0, 2])])
    v = np.asarray(batch["valid"])
    assert v.any()
    zero = dict(batch, label=jnp.zeros_like(batch["label"]))
    want = float(np.sum(np.sum(np.tanh(loop_mu) ** 2, -1) * v) / v.sum())
    np.testing.assert_allclose(float(dt.window_loss(spec, scfg.env.rig, params, zero)), want, rtol=1e-4)
    same = dict(batch, label=jnp.asarray(np.tanh(loop_mu), jnp.float32))
    assert float(dt.window_loss(spec, scfg.env.rig, params, same)) < 1e-9
    grads = jax.grad(lambda p: dt.window_loss(spec, scfg.env.rig, p, batch))(params)
    assert all(bool(jnp.isfinite(g).all()) for g in jax.tree.leaves(grads))
    # the auxiliary loss: a readout w = 0, b = c predicts c everywhere, so it is the mean over valid steps and the 29
    # values of (c - normalised privileged)^2, added with its weight to the imitation loss (window_loss's)
    readout = dt.aux_readout_init(29, 256)
    assert readout["w"].shape == (256, 29) and not np.any(np.asarray(readout["w"]))
    c = jnp.linspace(-1.0, 1.0, 29)
    z = np.asarray(t_stats.normalize(batch["privileged"]))
    want_aux = float(np.sum(np.mean((np.asarray(c) - z) ** 2, -1) * v) / v.sum())
    total, (imitation, aux) = dt.fit_loss(spec, scfg.env.rig, dict(actor=params, aux=dict(readout, b=c)), zero,
                                          t_stats, 0.5)  # fmt: skip
    np.testing.assert_allclose(float(imitation), want, rtol=1e-4)
    np.testing.assert_allclose(float(aux), want_aux, rtol=1e-4)
    np.testing.assert_allclose(float(total), want + 0.5 * want_aux, rtol=1e-4)
    # with a non-zero readout its gradient reaches the student through the recurrent state (imitation matched)
    w = 0.01 * jax.random.normal(jax.random.PRNGKey(6), (256, 29))
    g = jax.grad(lambda p: dt.fit_loss(spec, scfg.env.rig, p, same, t_stats, 1.0)[1][1])(
        dict(actor=params, aux=dict(w=w, b=c))
    )
    assert all(bool(jnp.isfinite(x).all()) for x in jax.tree.leaves(g))
    assert float(jnp.abs(g["actor"]["params"]["encoder"]["Dense_0"]["kernel"]).max()) > 0
    # the held-out loss over all windows, 4 at a time (the last batch padded): the loop's mean over every valid step
    zeros = dict(rec, label=jnp.zeros_like(rec["label"]))
    n_windows = int(np.asarray(rec["valid"][:, ::window]).sum())
    assert n_windows % 4 != 0  # a padded batch is exercised
    held = dt.mean_window_loss(lambda b: dt.window_loss(spec, scfg.env.rig, params, b), zeros, gates, window, 4)
    np.testing.assert_allclose(held, float(np.sum(np.tanh(mus) ** 2, -1)[valid].mean()), rtol=1e-4)
    # the windows' starting states recomputed over the recorded episodes: the flight's own with the params that flew
    # them, other states with other params (what the fit's refresh replaces them by)
    again = dt.window_carries(spec, scfg.env.rig, params, rec, gates, window)
    assert again.shape == rec["carry"].shape
    np.testing.assert_allclose(np.asarray(again), np.asarray(rec["carry"]), atol=1e-5)
    other = dt.window_carries(spec, scfg.env.rig, spec.init(jax.random.PRNGKey(4)), rec, gates, window)
    assert float(jnp.abs(other[:, 1:] - rec["carry"][:, 1:]).max()) > 1e-2
    np.testing.assert_array_equal(np.asarray(other[:, 0]), 0.0)  # every episode starts from the zero state


def test_distill_cli_writes_a_visual_run_with_the_teachers_critic_and_resumes(tmp_path, capsys):
    from train import distill

    out = str(tmp_path / "d")
    argv = ["--out", out, "--physics", "jax", "--single-camera", "--set", "env.episode_steps=24",
            "--set", "env.goal_hold_steps=5", "--rounds", "2", "--episodes", "2", "--updates", "2", "--batch", "2",
            "--window", "8", "--eval-episodes", "2", "--val-episodes", "2", "--chunk", "2"]  # fmt: skip
    assert distill.main(argv) == 0
    log = capsys.readouterr().out
    assert "held-out loss" in log
    steps_in_all = re.findall(r"(\d+) labelled steps in all", log)  # after each round
    hist = json.load(open(f"{out}/distill.json"))["history"]
    assert [h["round"] for h in hist] == [0, 1] and hist[1]["beta"] == 0.5
    assert all(np.isfinite(h["loss"]) and np.isfinite(h["val_loss"]) for h in hist)
    cfg, actor, stats, critic, target = load_policy(out)
    assert cfg.actor == "visual" and cfg.env.cameras == "forward"
    _, _, t_stats, t_critic, t_target = load_policy(TEACHER)
    for a, b in zip(jax.tree.leaves((critic, target, stats)), jax.tree.leaves((t_critic, t_target, t_stats))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the teacher's critic, for the QPG fine-tune
    res = evaluate(cfg.env, make_policy(cfg, actor, stats), jax.random.PRNGKey(0), 2)
    assert 0.0 <= res["success"] <= 1.0
    capsys.readouterr()
    assert distill.main(argv) == 0  # same command again: resumes after round 1, nothing left to do
    assert "no round left to fly" in capsys.readouterr().out
    assert len(json.load(open(f"{out}/distill.json"))["history"]) == 2
    # interrupted after round 0 and resumed: the student of the uninterrupted run, bit for bit
    part = str(tmp_path / "e")
    assert distill.main([*argv, "--out", part, "--stop-after", "1"]) == 0
    assert len(json.load(open(f"{part}/distill.json"))["history"]) == 1
    capsys.readouterr()
    assert distill.main([*argv, "--out", part]) == 0
    assert "with its flights and optimiser state" in capsys.readouterr().out
    for a, b in zip(jax.tree.leaves(load_policy(part)[1]), jax.tree.leaves(actor), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a finished one-round run extended to two rounds, brought back without its flight files: flies round 0 again
    # (the teacher's alone: the same steps), says so, and fits round 1 on as many labelled steps as the
    # uninterrupted run (its round-1 student being the same); the config written now asks for two rounds
    lost = str(tmp_path / "f")
    rounds_at = argv.index("--rounds") + 1
    assert distill.main([*argv[:rounds_at], "1", *argv[rounds_at + 1 :], "--out", lost]) == 0
    shutil.rmtree(f"{lost}/flights")
    capsys.readouterr()
    assert distill.main([*argv, "--out", lost]) == 0
    log = capsys.readouterr().out
    assert "without its flight files: rounds 0-0 flown again" in log
    assert re.findall(r"(\d+) labelled steps in all", log) == steps_in_all[1:]
    saved = json.load(open(f"{lost}/distill.json"))
    assert len(saved["history"]) == 2 and saved["config"]["rounds"] == 2
    # with the auxiliary loss: logged beside the imitation loss, its readout kept in the flight files, so that an
    # interrupted run resumes to the uninterrupted one's student bit for bit
    aux = [*argv, "--aux-weight", "0.5"]
    assert distill.main([*aux, "--out", str(tmp_path / "a")]) == 0
    assert "auxiliary" in capsys.readouterr().out
    hist = json.load(open(tmp_path / "a" / "distill.json"))["history"]
    assert all(np.isfinite(h["aux_loss"]) for h in hist)
    assert distill.main([*aux, "--out", str(tmp_path / "b"), "--stop-after", "1"]) == 0
    capsys.readouterr()
    assert distill.main([*aux, "--out", str(tmp_path / "b")]) == 0
    assert "with its flights and optimiser state" in capsys.readouterr().out
    for a, b in zip(jax.tree.leaves(load_policy(str(tmp_path / "b"))[1]),
                    jax.tree.leaves(load_policy(str(tmp_path / "a"))[1]), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a student started from the finished run's: one step of a tiny learning rate leaves it where it was
    capsys.readouterr()
    assert distill.main([*argv[:rounds_at], "1", *argv[rounds_at + 1 :], "--lr", "1e-9", "--init-from", out,
                         "--out", str(tmp_path / "i")]) == 0  # fmt: skip
    assert f"student initialised from {out}" in capsys.readouterr().out
    started = jax.tree.leaves(load_policy(str(tmp_path / "i"))[1])
    for a, b in zip(started, jax.tree.leaves(actor), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    fresh = jax.tree.leaves(ActorSpec(cfg).init(jax.random.fold_in(jax.random.PRNGKey(0), 0)))  # the seed's own
    assert max(float(np.abs(a - b).max()) for a, b in zip(started, fresh)) > 1e-4
    with pytest.raises(ValueError, match="other settings"):
        distill.main([*argv[:-2], "--chunk", "1"])
    for bad in (["--teacher", str(tmp_path / "none")], ["--window", "0"], ["--out", str(tmp_path / "no" / "d")],
                ["--stop-after", "0"], ["--val-episodes", "-1"], ["--aux-weight", "-1"],
                ["--init-from", str(tmp_path / "none")]):  # fmt: skip
        with pytest.raises(SystemExit):
            distill.main([*argv, *bad])
        assert "error" in capsys.readouterr().err


def test_a_run_written_before_a_setting_existed_resumes_under_its_default():
    now = dataclasses.asdict(dt.DistillConfig())
    older = {k: v for k, v in now.items() if k != "aux_weight"}  # a distill.json from before aux_weight
    assert dt._resumable(older, now) and dt._resumable(dict(older, rounds=2), dict(now, rounds=6))
    assert not dt._resumable(older, dict(now, aux_weight=0.5))
    assert not dt._resumable(dict(older, noise=0.1), now)
