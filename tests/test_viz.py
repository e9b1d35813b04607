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
    from viz.rollout import hover_policy, render_frames, rollout, write_video

    cfg = dataclasses.replace(EnvConfig(physics="jax"), episode_steps=40, goal_hold_steps=10)
    traj = rollout(cfg, hover_policy(cfg.params), jax.random.PRNGKey(0))
    assert len(traj["pos"]) == 41 and traj["mask"].shape == (41, 84, 300)
    frames = render_frames(traj, every=2, width=320, height=180)
    assert len(frames) == 21
    path = str(tmp_path / "v.mp4")
    write_video(frames, path, fps=25)
    video = iio.imread(path, plugin="pyav") if _has_pyav() else None
    assert os.path.getsize(path) > 1000
    if video is not None:
        assert video.shape[0] == 21
    f = np.asarray(frames[5], np.float32)
    assert f.std() > 10.0  # a scene, not a blank frame
    assert np.ptp(f[:180].mean(axis=(0, 1))) > 1.0  # coloured (floor, gate, drone)


def _has_pyav():
    try:
        import av  # noqa: F401

        return True
    except ImportError:
        return False


def test_curves_png(tmp_path):
    from viz.curves import plot

    for seed in (0, 1):
        d = tmp_path / f"qpg_s{seed}"
        d.mkdir()
        (d / "eval.csv").write_text("iteration,minutes,success\n10,0.5,0.1\n20,1.0,0.4\n30,1.5,0.7\n")
    out = plot([str(tmp_path / "qpg_s0"), str(tmp_path / "qpg_s1")], str(tmp_path / "c.png"))
    assert os.path.getsize(out) > 5000
    with pytest.raises(FileNotFoundError):
        plot([str(tmp_path / "missing")], str(tmp_path / "x.png"))
