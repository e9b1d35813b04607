"""Several seeds in one program (``train_seeds``): each run is the run ``train`` makes with its seed, with its own
curriculum. One config for both, so that the single-run iteration compiles once."""

import csv
import math

import jax
import numpy as np
import pytest

from mjx_gap.algos.qpg.train import PRESETS, train, train_seeds
from mjx_gap.config import replace
from mjx_gap.rundir import load_config


@pytest.fixture(autouse=True, scope="module")
def _no_persistent_cache():
    """This module's programs stay out of the persistent compilation cache: serialising and deserialising the
    vmapped-seeds iteration's executable crashed its worker (segmentation faults in put_executable_and_time and
    get_executable_and_time). Its compilation alone has also aborted once, so the cache is not the whole cause."""
    from jax.experimental.compilation_cache import compilation_cache

    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()  # JAX decides once per process whether the cache is used
    yield
    jax.config.update("jax_enable_compilation_cache", before)
    compilation_cache.reset_cache()


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def cfg():
    env = replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, gate_roll_max=math.pi / 2)
    # no periodic evaluation (it would add a compilation); the evaluations and curriculum are train's, per run. The
    # roll curriculum is on (at 0°, the preset's level gates, until an evaluation widens it) so that the curriculum
    # test compiles no other trainer.
    return replace(
        PRESETS["cpu"],
        env=env,
        num_envs=2,
        horizon=2,
        iterations=3,
        eval_every=0,
        checkpoint_every=1,
        hidden=(8, 8),
        critic_epochs=1,
        critic_minibatches=1,
        tensorboard=False,
        seed=5,
        roll_curriculum=True,
        roll_start_deg=0,
        roll_step_deg=30,
    )


def test_seeds_in_one_program_match_single_runs_and_resume(tmp_path, cfg):
    quiet = lambda *_: None  # noqa: E731
    runs = train_seeds(cfg, str(tmp_path / "m"), [3, 5], log=quiet, stop_at=2)
    single = train(cfg, str(tmp_path / "s"), log=quiet, stop_at=2)
    assert [int(r.iteration) for r in runs] == [2, 2]
    assert load_config(str(tmp_path / "m" / "seed_5")) == replace(cfg, seed=5)
    for a, b in zip(jax.tree.leaves(runs[1].actor_params), jax.tree.leaves(single.actor_params)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert any(
        not np.allclose(a, b)
        for a, b in zip(jax.tree.leaves(runs[0].actor_params), jax.tree.leaves(runs[1].actor_params))
    )
    want = _rows(tmp_path / "s" / "metrics.csv")
    got = _rows(tmp_path / "m" / "seed_5" / "metrics.csv")
    assert [float(r["reward"]) for r in got] == pytest.approx([float(r["reward"]) for r in want], rel=1e-4)
    res = train_seeds(cfg, str(tmp_path / "m"), [3, 5], log=quiet)  # resumes both from iteration 2
    assert [int(r.iteration) for r in res] == [3, 3]
    assert len(_rows(tmp_path / "m" / "seed_3" / "metrics.csv")) == 3
    with pytest.raises(ValueError, match="distinct"):
        train_seeds(cfg, str(tmp_path / "x"), [1, 1], log=quiet)
    with pytest.raises(ValueError, match="different iterations"):  # seed_3 and seed_5 at 3, a new seed_7 at 0
        train_seeds(cfg, str(tmp_path / "m"), [3, 7], log=quiet)


def test_cli_seeds_errors(capsys):
    from mjx_gap.train.expert import main

    # the config's own checks reach the user as usage errors, before anything is written
    for bad, said in (
        (["--num-envs", "0"], "must be positive"),
        (["--set", "actor_lr=-1"], "actor_lr"),
        (["--set", "env.gate_shape=hexagon"], "gate_shape"),
    ):
        with pytest.raises(SystemExit) as e:
            main(["--preset", "cpu", "--out", "/nonexistent/never_written", *bad])
        assert e.value.code == 2 and said in capsys.readouterr().err
    with pytest.raises(SystemExit, match="run PPO once per --seed"):
        main(["--preset", "cpu", "--algo", "ppo", "--seeds", "0", "1"])
    with pytest.raises(SystemExit, match="--final-eval takes one run"):
        main(["--preset", "cpu", "--seeds", "0", "1", "--final-eval", "10"])


def test_each_seed_keeps_its_own_curriculum(tmp_path, cfg, monkeypatch):
    """The curriculum's range is per run: an evaluation that widens seed 3's range leaves seed 5's where it was, in
    the stacked state, in each run's curriculum.csv and in its checkpoint."""
    import mjx_gap.algos.qpg.train as qt

    widen = qt.widen_roll
    monkeypatch.setattr(qt, "widen_roll", lambda c, roll, success: widen(c, roll, 1.0) if c.run.seed == 3 else roll)
    cur = replace(cfg, eval_every=1, eval_envs=2)  # the fixture's trainer: evaluation is the host's
    runs = train_seeds(cur, str(tmp_path / "m"), [3, 5], log=lambda *_: None, stop_at=2)
    assert [math.degrees(float(r.gate_roll_max)) for r in runs] == pytest.approx([60.0, 0.0], abs=1e-4)
    steps = {
        s: [float(r["next_roll_deg"]) for r in _rows(tmp_path / "m" / f"seed_{s}" / "curriculum.csv")] for s in (3, 5)
    }
    assert steps[3] == pytest.approx([30.0, 60.0]) and steps[5] == pytest.approx([0.0, 0.0])
    rows = _rows(tmp_path / "m" / "seed_3" / "metrics.csv")
    assert [float(r["gate_roll_max_deg"]) for r in rows] == pytest.approx([0.0, 30.0], abs=1e-4)  # trained on it
