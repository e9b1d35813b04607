"""Several seeds in one program (``train_seeds``): each run is the run ``train`` makes with its seed."""

import csv
import dataclasses
import math

import jax
import numpy as np
import pytest

from mjx_gap.algos.qpg.train import PRESETS, load_config, train, train_seeds


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_seeds_in_one_program_match_single_runs_with_their_own_curricula_and_resume(tmp_path):
    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, gate_roll_max=math.radians(30))
    # threshold 0: every evaluation widens the range, so each seed's curriculum moves (its own slot of the state)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, iterations=3, eval_every=2, eval_envs=4,
                              checkpoint_every=1, hidden=(16, 16), critic_epochs=1, roll_curriculum=True,
                              roll_start_deg=0.0, roll_threshold=0.0, tensorboard=False)  # fmt: skip
    quiet = lambda *_: None  # noqa: E731
    runs = train_seeds(cfg, str(tmp_path / "m"), [3, 5], log=quiet, stop_at=2)
    single = train(dataclasses.replace(cfg, seed=5), str(tmp_path / "s"), log=quiet, stop_at=2)
    assert [int(r.iteration) for r in runs] == [2, 2]
    assert load_config(str(tmp_path / "m" / "seed_5")) == dataclasses.replace(cfg, seed=5)
    for a, b in zip(jax.tree.leaves(runs[1].actor_params), jax.tree.leaves(single.actor_params)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert any(not np.allclose(a, b) for a, b in zip(jax.tree.leaves(runs[0].actor_params),
                                                      jax.tree.leaves(runs[1].actor_params)))  # fmt: skip
    want = _rows(tmp_path / "s" / "metrics.csv")
    got = _rows(tmp_path / "m" / "seed_5" / "metrics.csv")
    assert [float(r["reward"]) for r in got] == pytest.approx([float(r["reward"]) for r in want], rel=1e-4)
    for seed in (3, 5):  # each seed evaluated, and its range widened from 0° to 10°
        assert float(_rows(tmp_path / "m" / f"seed_{seed}" / "curriculum.csv")[0]["next_roll_deg"]) == pytest.approx(10)
        assert len(_rows(tmp_path / "m" / f"seed_{seed}" / "eval.csv")) == 1
    assert [math.degrees(float(r.gate_roll_max)) for r in runs] == pytest.approx([10.0, 10.0])
    res = train_seeds(cfg, str(tmp_path / "m"), [3, 5], log=quiet)  # resumes both from iteration 2
    assert [int(r.iteration) for r in res] == [3, 3]
    assert len(_rows(tmp_path / "m" / "seed_3" / "metrics.csv")) == 3
    with pytest.raises(ValueError, match="distinct"):
        train_seeds(cfg, str(tmp_path / "x"), [1, 1], log=quiet)
    with pytest.raises(ValueError, match="different iterations"):  # seed_3 and seed_5 at 3, a new seed_7 at 0
        train_seeds(cfg, str(tmp_path / "m"), [3, 7], log=quiet)


def test_cli_seeds_errors():
    from train.expert import main

    with pytest.raises(SystemExit, match="run PPO once per --seed"):
        main(["--preset", "cpu", "--algo", "ppo", "--seeds", "0", "1"])
    with pytest.raises(SystemExit, match="--final-eval takes one run"):
        main(["--preset", "cpu", "--seeds", "0", "1", "--final-eval", "10"])
