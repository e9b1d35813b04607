"""Offscreen rendering, video writing and curves (needs Mesa EGL or OSMesa; .ci/run installs them)."""

import dataclasses
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.mark.render
def test_short_video_frames_not_blank(tmp_path):
    import imageio.v3 as iio
    import jax

    from mjx_gap.env import EnvConfig
    from mjx_gap.viz.rollout import hover_policy, render_frames, rollout, write_video

    cfg = dataclasses.replace(EnvConfig(physics="jax"), episode_steps=40, goal_hold_steps=10)
    traj = rollout(cfg, hover_policy(cfg.params), jax.random.PRNGKey(0))
    assert len(traj["pos"]) == 41 and traj["mask"].shape == (41, 84, 300)
    frames = render_frames(traj, every=2, width=320, height=180)
    assert len(frames) == 21
    # 180 px of scene, 320 * 84 / 300 = 89 px of masks, padded to the codec's 16-pixel blocks: never resized
    assert frames[0].shape == (272, 320, 3)
    path = str(tmp_path / "v.mp4")
    write_video(frames, path, fps=25)
    video = iio.imread(path, plugin="pyav") if _has_pyav() else None
    assert os.path.getsize(path) > 1000
    if video is not None:
        assert video.shape[:3] == (21, 272, 320)
    f = np.asarray(frames[5], np.float32)
    assert f.std() > 10.0  # a scene, not a blank frame
    assert np.ptp(f[:180].mean(axis=(0, 1))) > 1.0  # coloured (floor, gate, drone)


def _has_pyav():
    try:
        import av  # noqa: F401

        return True
    except ImportError:
        return False


def test_rollout_cli_rejects_a_missing_checkpoint(tmp_path, capsys):
    from mjx_gap.viz.rollout import main

    with pytest.raises(SystemExit):
        main(["--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "v.mp4")])
    assert "no config.json" in capsys.readouterr().err and not (tmp_path / "v.mp4").exists()


def test_curves_png(tmp_path):
    from mjx_gap.viz.curves import plot

    for seed in (0, 1):
        d = tmp_path / f"qpg_s{seed}"
        d.mkdir()
        (d / "eval.csv").write_text("iteration,minutes,success\n10,0.5,0.1\n20,1.0,0.4\n30,1.5,0.7\n")
    out = plot([str(tmp_path / "qpg_s0"), str(tmp_path / "qpg_s1")], str(tmp_path / "c.png"))
    assert os.path.getsize(out) > 5000
    with pytest.raises(FileNotFoundError):
        plot([str(tmp_path / "missing")], str(tmp_path / "x.png"))


@pytest.mark.render
def test_analytic_mask_lies_on_mujoco_frame_edge():
    """MuJoCo's segmentation render from the drone's own cameras: every analytic mask pixel must have a
    gate-frame pixel within 2 px (the mask traces the opening's inner edge), and the mask is not empty."""
    import jax.numpy as jnp
    import mujoco

    from mjx_gap import math as qm
    from mjx_gap.geometry import Gate
    from mjx_gap.physics import build_model
    from mjx_gap.render import render_masks

    m = build_model()
    frame_ids = {m.geom(n).id for n in ("bar_top", "bar_bottom", "bar_left", "bar_right")}
    d = mujoco.MjData(m)
    r = mujoco.Renderer(m, 84, 150)
    r.enable_segmentation_rendering()
    rng = np.random.default_rng(0)
    try:
        for _ in range(3):
            gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), rng.uniform(-1.2, 1.2), rng.uniform(-0.3, 0.3))
            pos = np.asarray(gate.center) + np.asarray(gate.rot()) @ np.array([-1.3, rng.uniform(-0.2, 0.2), 0.0])
            quat = qm.quat_mul(gate.quat, qm.euler_quat(*rng.uniform(-0.15, 0.15, 3)))
            d.qpos[:3], d.qpos[3:7] = pos, np.asarray(quat)
            d.mocap_pos[0], d.mocap_quat[0] = np.asarray(gate.center), np.asarray(gate.quat)
            d.mocap_pos[1] = np.asarray(gate.center) + 100.0
            mujoco.mj_forward(m, d)
            seg = []
            for cam in ("cam_left", "cam_right"):
                r.update_scene(d, camera=cam)
                seg.append(r.render()[..., 0])
            frame = np.isin(np.concatenate(seg, axis=1), list(frame_ids))
            mask = np.asarray(render_masks(jnp.asarray(pos, jnp.float32), quat, gate))
            assert mask.sum() > 50
            near = np.zeros_like(frame)
            for dy in range(-2, 3):
                for dx in range(-2, 3):
                    near |= np.roll(np.roll(frame, dy, 0), dx, 1)
            assert (near[mask]).mean() > 0.97
    finally:
        r.close()


def test_bench_plot_writes_a_png_and_rejects_bad_input(tmp_path):
    import json

    from mjx_gap.viz.bench_plot import main, plot

    rows = [
        dict(what="surrogate", envs=n, value=1e6 * n, unit="ctrl steps/s", compile_s=0.1, peak_mb=1.0)
        for n in (64, 256)
    ]
    info = dict(device="cpu", backend="cpu", jax="x", python="3", date="2026-12-13", mujoco="3.17.0")
    path = tmp_path / "b.json"
    path.write_text(json.dumps(dict(info=info, rows=rows)))
    out = plot(str(path), str(tmp_path / "b.png"))
    assert (tmp_path / "b.png").stat().st_size > 1000 and out.endswith("b.png")
    assert main([str(tmp_path / "missing.json")]) == 2


def test_contact_response_makes_a_crash_look_like_one():
    """After a collision the viewing-only continuation pushes the drone out of the frame and lets it fall."""
    from mjx_gap.viz.rollout import with_contact_response

    c = np.array([0.0, 0.0, 1.4])
    level = np.array([1.0, 0.0, 0.0, 0.0])
    # the box's top edge clips the top bar (opening half height 0.125) while moving through at 2 m/s
    pos = np.array([c + [-0.4, 0.0, 0.1], c + [-0.02, 0.0, 0.1]])
    traj = dict(
        pos=pos,
        quat=np.stack([level, level]),
        vel=np.array([[2.0, 0.0, 0.0]]),
        mask=np.zeros((2, 84, 300), np.uint8),
        speed=np.array([0.0, 2.0]),
        traversed=np.array([0, 0]),
        collided=np.array([0, 1]),
        success=np.array([0, 0]),
        gate_center=c,
        gate_quat=level,
        goal=c + [1.5, 0, 0],
    )
    out = with_contact_response(traj, seconds=1.0)
    assert len(out["pos"]) == 2 + 100 and len(out["mask"]) == len(out["pos"]) == len(out["collided"])
    end = out["pos"][-1]
    assert 0.0 < end[2] < 0.1 and out["speed"][-1] < 0.1  # fell and came to rest on the floor (half height 0.06)
    assert out["pos"][10, 2] < traj["pos"][1, 2]  # the top bar pushed it down
    assert np.all(np.isfinite(out["pos"]))
    assert with_contact_response(dict(traj, collided=np.array([0, 0]))) is not None
