"""A training process killed (SIGKILL) while it writes checkpoints resumes to the run an uninterrupted process makes."""

import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

ARGS = [
    "--preset",
    "qpg",
    "--num-envs",
    "8",
    "--horizon",
    "4",
    "--iterations",
    "12",
    "--eval-every",
    "0",
    "--set",
    "hidden=16,16",
    "--set",
    "critic_epochs=1",
    "--set",
    "tensorboard=false",
    "--set",
    "checkpoint_every=1",
    "--set",
    "env.episode_steps=20",
    "--set",
    "env.goal_hold_steps=5",
]


def _train(out, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "mjx_gap.train.expert", *ARGS, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        **kw,
    )


def _rows(out) -> int:
    try:
        with open(os.path.join(out, "metrics.csv")) as f:
            return max(0, sum(1 for _ in f) - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.slow
def test_sigkill_during_checkpoint_writes_then_resume_equals_an_uninterrupted_run(tmp_path):
    from mjx_gap.policy import load_policy

    assert _train(tmp_path / "ref").wait(timeout=600) == 0
    proc = _train(tmp_path / "cut")
    deadline = time.time() + 600
    while _rows(tmp_path / "cut") < 4 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)  # a checkpoint is written after every iteration: the kill lands among the writes
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 4 <= _rows(tmp_path / "cut") < 12
    assert _train(tmp_path / "cut").wait(timeout=600) == 0  # the same command resumes from the last checkpoint
    with open(tmp_path / "cut" / "metrics.csv") as f:  # each iteration once: rows past the checkpoint were redone
        assert [int(r.split(",")[0]) for r in f.read().splitlines()[1:]] == list(range(1, 13))
    ref, cut = load_policy(str(tmp_path / "ref")), load_policy(str(tmp_path / "cut"))
    assert ref[0] == cut[0]
    for a, b in zip(jax.tree.leaves(ref[1:]), jax.tree.leaves(cut[1:])):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
