"""Command lines: argument handling and clear errors for bad input."""

import math

import numpy as np
import pytest

from mjx_gap.config import replace


def test_expert_overrides_build_a_config():
    from mjx_gap.train.expert import build_config, make_parser

    argv = [
        "--preset",
        "cpu",
        "--num-envs",
        "16",
        "--horizon",
        "8",
        "--iterations",
        "3",
        "--seed",
        "2",
        "--no-critic",
        "--physics",
        "mjx",
        "--gate-roll-max-deg",
        "30",
        "--w-crash",
        "0",
        "--margin",
        "paper",
        "--set",
        "critic_epochs=2",
        "--set",
        "env.w_center=4",
        "--set",
        "env.gate_z=1.3,1.5",
        "--set",
        "eval_full=false",
    ]
    ns = make_parser().parse_args(argv)
    cfg = build_config(ns)
    assert (cfg.num_envs, cfg.horizon, cfg.iterations, cfg.run.seed, cfg.critic) == (16, 8, 3, 2, False)
    assert cfg.env.physics == "mjx" and cfg.env.reward.w_crash == 0.0 and cfg.env.reward.margin == "paper"
    assert cfg.env.gate_roll_max == pytest.approx(math.radians(30.0))
    assert cfg.critic_epochs == 2 and cfg.env.reward.w_center == 4.0 and cfg.env.gate_z == (1.3, 1.5)
    assert cfg.run.eval_full is False and cfg.env.reward.margin == "paper"
    for bad in (["nope=1"], ["env.w_center=abc"], ["eval_full=maybe"]):
        with pytest.raises(SystemExit, match="--set"):
            build_config(make_parser().parse_args(["--preset", "cpu", "--set", *bad]))


def test_qpg_roll_preset_is_qpg_with_clearance_and_curriculum():

    from mjx_gap.train.expert import build_config, make_parser

    cfg = build_config(make_parser().parse_args(["--preset", "qpg_roll"]))
    base = build_config(make_parser().parse_args(["--preset", "qpg"]))
    assert cfg.roll_curriculum and cfg.env.reward.w_clear == 300.0 and not base.roll_curriculum
    same = replace(cfg, env=replace(cfg.env, w_clear=base.env.reward.w_clear), roll_curriculum=False)
    assert same == base


def test_expert_stop_at_ends_the_call_with_a_checkpoint_and_resumes(tmp_path, capsys):
    import json

    from mjx_gap.train.expert import main

    argv = [
        "--preset",
        "qpg",
        "--num-envs",
        "8",
        "--horizon",
        "4",
        "--iterations",
        "5",
        "--eval-every",
        "0",
        "--set",
        "hidden=16,16",
        "--set",
        "critic_epochs=1",
        "--set",
        "tensorboard=false",
        "--set",
        "env.episode_steps=20",
        "--set",
        "env.goal_hold_steps=5",
        "--out",
        str(tmp_path / "r"),
    ]
    main([*argv, "--stop-at", "2"])
    rows = (tmp_path / "r" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and json.loads((tmp_path / "r" / "config.json").read_text())["config"]["iterations"] == 5
    main([*argv, "--stop-at", "4"])  # resumes at 2, stops after 4
    assert len((tmp_path / "r" / "metrics.csv").read_text().splitlines()) == 5
    main([*argv, "--stop-at", "4"])  # already there: nothing more
    assert len((tmp_path / "r" / "metrics.csv").read_text().splitlines()) == 5
    with pytest.raises(SystemExit) as e:
        main([*argv, "--stop-at", "0"])
    assert e.value.code == 2 and "--stop-at 0" in capsys.readouterr().err
    (tmp_path / "f").write_text("keep")
    with pytest.raises(SystemExit) as e:
        main([*argv[:-1], str(tmp_path / "f")])
    assert e.value.code == 2 and "is a file" in capsys.readouterr().err and (tmp_path / "f").read_text() == "keep"


def test_gpu_continue_preset_is_the_committed_experts_phase_two(tmp_path):
    """`--preset gpu_continue --init-from RUN` resolves to the config stored with pretrained/expert_first (phase 2 of
    its training, DEVIATIONS 22) apart from the per-call time limit; it refuses to run without a run to start from."""

    from mjx_gap.rundir import load_config
    from mjx_gap.train.expert import build_config, make_parser

    cfg = build_config(
        make_parser().parse_args(["--preset", "gpu_continue", "--init-from", "pretrained/expert_first", "--seed", "10"])
    )
    stored = load_config("pretrained/expert_first")  # its init_from names the folder's path when it was trained
    assert cfg == replace(stored, max_minutes=0.0, init_from="pretrained/expert_first")
    with pytest.raises(SystemExit, match="--init-from"):
        build_config(make_parser().parse_args(["--preset", "gpu_continue"]))
    with pytest.raises(SystemExit, match="no policy.msgpack"):
        build_config(make_parser().parse_args(["--preset", "gpu", "--init-from", str(tmp_path)]))


def test_evaluate_rejects_missing_checkpoint(tmp_path, capsys):
    from mjx_gap.train.evaluate import main

    with pytest.raises(SystemExit):
        main(["--checkpoint", str(tmp_path / "nope"), "--episodes", "1"])
    assert "checkpoint directory not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the readout's flying options on an expert's run
        main(["--checkpoint", "pretrained/expert_track", "--episodes", "1", "--refine-pixels"])
    assert "readout runs (train.readout) only" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # refine_pixels without a pose noise to weigh the reading by
        main(
            ["--checkpoint", "pretrained/visual_pose", "--episodes", "1", "--refine-pixels", "--pose-std-deg", "0", "0"]
        )
    assert "refine_pixels" in capsys.readouterr().err
    from mjx_gap.viz.rollout import main as rollout_main

    with pytest.raises(SystemExit):  # viz.rollout takes the same options, with the same refusal
        rollout_main(["--checkpoint", "pretrained/expert_track", "--out", str(tmp_path / "v.mp4"), "--refine-pixels"])
    assert "readout runs (train.readout) only" in capsys.readouterr().err
    import argparse

    from mjx_gap.train.evaluate import add_readout_flying_args, readout_overrides

    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint")
    add_readout_flying_args(ap)
    for flags, want in (
        ([], {}),
        (["--refine-pixels"], {"refine_pixels": True}),
        (["--no-refine-pixels"], {"refine_pixels": False}),
    ):
        assert readout_overrides(ap, ap.parse_args(["--checkpoint", "pretrained/visual_pose", *flags])) == want
    with pytest.raises(SystemExit):
        main(["--checkpoint", "pretrained/expert_track", "--episodes", "1", "--no-refine-pixels"])
    assert "readout runs (train.readout) only" in capsys.readouterr().err


def test_load_policy_names_the_missing_file(tmp_path):
    from mjx_gap.policy import load_policy

    with pytest.raises(FileNotFoundError, match="config.json"):
        load_policy(str(tmp_path))


def test_suites():
    from mjx_gap.env import EnvConfig
    from mjx_gap.evaluation import REAL_ROLLS_DEG, suite_configs

    ((name, real),) = suite_configs(EnvConfig(gate_roll_max=0.1), "real")
    assert name == "real" and len(real.gate_roll_values) == len(REAL_ROLLS_DEG)
    shapes = suite_configs(EnvConfig(), "shapes")
    assert [s for s, _ in shapes] == ["ellipse", "trapezoid", "triangle"]
    ((_, train),) = suite_configs(EnvConfig(gate_roll_max=0.1), "train")
    assert train.gate_roll_max == pytest.approx(math.pi / 2)  # curriculum removed
    with pytest.raises(ValueError, match="suite"):
        suite_configs(EnvConfig(), "moon")


def test_evaluate_at_fixed_gate_rolls(tmp_path, capsys):
    import json

    from mjx_gap.train.evaluate import main

    with pytest.raises(SystemExit):
        main(["--checkpoint", "pretrained/expert", "--gate-roll-deg", "45", "--gate-roll-max-deg", "10"])
    assert "exclude each other" in capsys.readouterr().err
    out = tmp_path / "e.json"
    main(
        [
            "--checkpoint",
            "pretrained/expert",
            "--gate-roll-deg",
            "50",
            "--episodes",
            "4",
            "--physics",
            "jax",
            "--json",
            str(out),
        ]
    )
    ((name, res),) = json.loads(out.read_text())["results"].items()
    assert name == "train-roll±50" and res["episodes"] == 4
    bins = res["success_by_roll_deg"]
    assert not math.isnan(bins["45-60"]) and all(math.isnan(v) for k, v in bins.items() if k != "45-60")
    assert res["episodes_by_gate_roll_deg"] == {"50": 4}
    assert res["success_by_gate_roll_deg"]["50"] == res["success"]
    assert "gate roll exactly ±50°" in capsys.readouterr().err


def test_evaluate_on_the_revised_plant(tmp_path):
    """--plant revised flies the checkpoint with SPEC §4.1's revised parameters (recorded in the JSON); the same
    episodes then end otherwise than on the nominal plant."""
    import dataclasses
    import json

    from mjx_gap.plant import PlantParams
    from mjx_gap.train.evaluate import main

    runs = {}
    for plant in ("nominal", "revised"):
        out = tmp_path / f"{plant}.json"
        assert (
            main(
                [
                    "--checkpoint",
                    "pretrained/expert",
                    "--episodes",
                    "3",
                    "--physics",
                    "jax",
                    "--plant",
                    plant,
                    "--json",
                    str(out),
                ]
            )
            == 0
        )
        runs[plant] = json.loads(out.read_text())
    assert runs["revised"]["params"] == dataclasses.asdict(PlantParams.revised())
    assert runs["nominal"]["params"] == dataclasses.asdict(PlantParams.nominal())
    assert runs["revised"]["results"]["train"]["mean_return"] != runs["nominal"]["results"]["train"]["mean_return"]


def test_evaluate_flies_the_expert_on_the_tracker(tmp_path):
    """--tracker: the expert reads estimate's reading of the masks; the episodes come out as for any policy."""
    import json

    from mjx_gap.train.evaluate import main

    out = tmp_path / "t.json"
    main(
        [
            "--checkpoint",
            "pretrained/expert_track",
            "--tracker",
            "--episodes",
            "2",
            "--physics",
            "jax",
            "--json",
            str(out),
        ]
    )
    blob = json.loads(out.read_text())
    assert blob["tracker"] is True and blob["results"]["train"]["episodes"] == 2


def test_roll_tables_keep_an_exact_roll_in_one_bin_and_count_each_roll():
    from mjx_gap.evaluation import roll_tables

    # gates set to exactly ±45, 60, 70, 80° read back with float error on either side of the bins' edges
    roll = np.array([44.999997, -45.000003, 59.999996, 60.000004, -70.0, 70.000001, 79.999999, -90.000002])
    success = np.array([1, 0, 1, 1, 0, 0, 1, 1], bool)
    t = roll_tables(roll, success, np.zeros(8))
    bins = t["success_by_roll_deg"]
    assert bins["45-60"] == 0.5 and math.isnan(bins["30-45"])  # both 45° gates in one bin
    assert bins["60-75"] == 0.5 and bins["75-90"] == 1.0  # the two 60° gates with the 70° ones; 90° closes the last
    assert t["episodes_by_gate_roll_deg"] == {"45": 2, "60": 2, "70": 2, "80": 1, "90": 1}
    assert t["success_by_gate_roll_deg"] == {"45": 0.5, "60": 1.0, "70": 0.0, "80": 1.0, "90": 1.0}
    spread = roll_tables(np.linspace(0, 90, 50), np.ones(50, bool), np.zeros(50))
    assert "success_by_gate_roll_deg" not in spread  # a distribution of rolls: bins only


def test_evaluate_names_a_bad_checkpoint_and_exits_2(tmp_path, capsys):
    """A config.json from another version, one trained with a removed option, one that is not JSON, and a truncated
    policy.msgpack each get a one-line error naming the file and the problem (exit status 2), and no result file; a
    removed option at the value that left it off loads (pretrained/expert's config names several)."""
    import json
    import shutil

    from mjx_gap.train.evaluate import main

    cases = {}
    saved = json.loads(open("pretrained/expert/config.json").read())["config"]
    assert saved["teacher_weight"] == 0.0 and saved["env"]["margin_neg_width"] == 1.0
    for name in ("foreign", "retired", "retired_env", "garbled", "truncated"):
        d = tmp_path / name
        shutil.copytree("pretrained/expert", d)
        cases[name] = d
    cfg = json.loads((cases["foreign"] / "config.json").read_text())
    cfg["config"]["env"]["gate_colour"] = "red"
    (cases["foreign"] / "config.json").write_text(json.dumps(cfg))
    cfg = json.loads((cases["retired"] / "config.json").read_text())
    cfg["config"]["teacher_weight"] = 0.5
    (cases["retired"] / "config.json").write_text(json.dumps(cfg))
    cfg = json.loads((cases["retired_env"] / "config.json").read_text())
    cfg["config"]["env"]["margin_neg_width"] = 4.0
    (cases["retired_env"] / "config.json").write_text(json.dumps(cfg))
    (cases["garbled"] / "config.json").write_text("{not json")
    data = (cases["truncated"] / "policy.msgpack").read_bytes()
    (cases["truncated"] / "policy.msgpack").write_bytes(data[: len(data) // 3])
    why = {
        "foreign": "does not know (env.gate_colour)",
        "garbled": "is not a training config",
        "retired": "teacher_weight=0.5, an option this version no longer has",
        "retired_env": "env.margin_neg_width=4.0, an option this version no longer has",
        "truncated": "is corrupt",
    }
    for name, d in cases.items():
        out = tmp_path / f"{name}.json"
        with pytest.raises(SystemExit) as e:
            main(["--checkpoint", str(d), "--episodes", "2", "--physics", "jax", "--json", str(out)])
        err = capsys.readouterr().err
        assert e.value.code == 2 and why[name] in err and str(d) in err, err
        assert not out.exists()


@pytest.mark.parametrize(
    "argv, why",
    [
        (["--episodes", "0"], "--episodes must be positive"),
        (["--episodes", "-5"], "--episodes must be positive"),
        (["--suite", "moon"], "invalid choice: 'moon'"),
        (["--plant", "heavy"], "invalid choice: 'heavy'"),
    ],
)
def test_evaluate_refuses_bad_counts_and_names(tmp_path, capsys, argv, why):
    from mjx_gap.train.evaluate import main

    out = tmp_path / "e.json"
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", "pretrained/expert", "--json", str(out), *argv])
    assert e.value.code == 2 and why in capsys.readouterr().err and not out.exists()


def test_expert_phases_chain_the_runs_and_copy_the_result(tmp_path, capsys):
    """--phases W:N ...: phase k trains N iterations with env.w_clear = W in OUT/phase<k>, each after the first
    starting from the previous one (init_from); the last phase's best periodic evaluation (here, without evaluations,
    its last policy) is copied to OUT; a time limit ends the call inside a phase and the same command goes on from there; once done, it
    trains nothing more. Malformed phases and flags the phases decide are usage
    errors (exit 2) that write nothing."""
    import json

    from mjx_gap.train.expert import main

    out = tmp_path / "ph"
    argv = (
        "--preset cpu --physics jax --num-envs 2 --horizon 2 --iterations 8 --eval-every 0 --set hidden=8,8 "
        "--set critic_epochs=1 --set critic_minibatches=1 --set tensorboard=false --set env.episode_steps=12 "
        "--set env.goal_hold_steps=2"
    ).split() + ["--out", str(out), "--phases", "0:2", "10:3"]
    rows = lambda k: (out / f"phase{k}" / "metrics.csv").read_text().splitlines()[1:]  # noqa: E731
    assert main([*argv, "--max-minutes", "1e-9"]) == 0  # out of time after phase 1's first iteration
    assert len(rows(1)) == 1 and not (out / "phase2").exists() and not (out / "policy.msgpack").exists()
    assert main(argv) == 0  # the same command goes on
    cfgs = [json.loads((out / f"phase{k}" / "config.json").read_text())["config"] for k in (1, 2)]
    assert [c["env"]["reward"]["w_clear"] for c in cfgs] == [0.0, 10.0]
    assert cfgs[0]["init_from"] == "" and cfgs[1]["init_from"] == str(out / "phase1")
    assert [len(rows(1)), len(rows(2))] == [2, 3]
    assert not (out / "phase2" / "best").exists()  # no periodic evaluation: the result is the last policy
    assert (out / "policy.msgpack").read_bytes() == (out / "phase2" / "policy.msgpack").read_bytes()
    assert json.loads((out / "config.json").read_text())["config"]["env"]["reward"]["w_clear"] == 10.0
    assert main(argv) == 0 and [len(rows(1)), len(rows(2))] == [2, 3]  # resumed: already there
    for bad, why in (
        (["--phases", "10"], "expected W:N"),
        (["--phases=-1:3"], "must be >= 0"),
        (["--phases", "0:2", "--seeds", "0", "1"], "--seeds does not combine"),
        (["--phases", "0:2", "--stop-at", "1"], "--stop-at does not combine"),
    ):
        with pytest.raises(SystemExit) as e:
            main(["--preset", "cpu", "--out", str(tmp_path / "never"), *bad])
        assert e.value.code == 2 and why in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
