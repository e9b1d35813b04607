"""Evaluate a checkpoint per SPEC §11 (MJX physics by default, deterministic actions).

python -m train.evaluate --checkpoint DIR --suite {train,real,shapes} --episodes N --seed S [--json PATH] [--tracker]
                         [--plant {nominal,revised}]

``--tracker`` flies a privileged expert on ``mjx_gap.estimate``'s reading of the masks and the low-dimensional values
(the student's inputs alone): a visual policy made of a fixed estimator and the frozen expert (docs/DEVIATIONS.md 25).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys

import jax

from mjx_gap.evaluation import SUITES, suite_configs


def _is_ppo_run(run_dir: str) -> bool:
    from mjx_gap.rundir import run_algo

    return run_algo(run_dir) == "ppo"


def add_readout_flying_args(ap: argparse.ArgumentParser):
    """The options that change how a readout run (train.readout, read pose) flies, not its weights."""
    ap.add_argument(
        "--pose-std-deg",
        type=float,
        nargs=2,
        default=None,
        metavar=("PSI", "PHI"),
        help="a readout run (read pose) flown with these pose noises for its filter instead of its own",
    )
    ap.add_argument(
        "--refine-pixels",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="a readout run (read pose) whose tracker refines (or, with --no-refine-pixels, does not "
        "refine) the read pose on the mask's pixels, whatever its config says",
    )


def readout_overrides(ap: argparse.ArgumentParser, a) -> dict:
    """``load_readout_policy``'s overrides from the options of ``add_readout_flying_args`` (a usage error where they
    are given for a checkpoint that is not a readout run)."""
    from mjx_gap.algos.readout.train import is_readout_run

    over = {} if a.refine_pixels is None else dict(refine_pixels=a.refine_pixels)
    if a.pose_std_deg is not None:
        over["pose_std_deg"] = tuple(a.pose_std_deg)
    if over and not (a.checkpoint and is_readout_run(a.checkpoint)):
        ap.error("--pose-std-deg and --refine-pixels apply to readout runs (train.readout) only")
    return over


def main(argv=None):
    from mjx_gap.env import limit_gate_roll
    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import load_policy, make_policy

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--checkpoint",
        required=True,
        help="run directory: config.json and policy.msgpack (QPG, BPTT, PPO, behaviour cloning) or readout.msgpack (readout)",
    )
    ap.add_argument("--suite", default="train", choices=SUITES)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--physics", default="mjx", choices=("mjx", "jax"), help="reported numbers use mjx")
    ap.add_argument(
        "--plant",
        default=None,
        choices=("nominal", "revised"),
        help="SPEC §4.1 parameter set to fly (default: the one the checkpoint trained on)",
    )
    ap.add_argument("--batch", type=int, default=1000, help="episodes per jitted batch")
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--gate-roll-max-deg",
        type=float,
        default=None,
        help="diagnosis only: gate roll range ±deg instead of SPEC's (the output says so)",
    )
    ap.add_argument(
        "--gate-roll-deg",
        type=float,
        nargs="+",
        default=None,
        help="diagnosis only: the gate roll is exactly ±each of these [deg], as in the real suite",
    )
    ap.add_argument(
        "--tracker",
        action="store_true",
        help="fly the (privileged) expert on mjx_gap.estimate's reading of the masks and low-dim values",
    )
    add_readout_flying_args(ap)
    a = ap.parse_args(argv)
    if a.gate_roll_max_deg is not None and a.gate_roll_deg:
        ap.error("--gate-roll-max-deg and --gate-roll-deg exclude each other")
    if a.episodes < 1:
        ap.error("--episodes must be positive")
    if not os.path.isdir(a.checkpoint):
        ap.error(f"checkpoint directory not found: {a.checkpoint}")
    from mjx_gap.algos.readout.train import is_readout_run, load_readout_policy

    over = readout_overrides(ap, a)
    if _is_ppo_run(a.checkpoint):
        from mjx_gap.algos.ppo.train import load_ppo_policy

        cfg, policy = load_ppo_policy(a.checkpoint)
    elif is_readout_run(a.checkpoint):
        try:
            cfg, policy = load_readout_policy(a.checkpoint, **over)
        except (FileNotFoundError, ValueError) as e:
            ap.error(str(e))
        if over:
            print(f"note: the readout flown with {over} in place of its run's settings", file=sys.stderr)
    else:
        try:
            cfg, actor_params, stats, _, _ = load_policy(a.checkpoint)
        except (FileNotFoundError, ValueError) as e:
            ap.error(f"--checkpoint {a.checkpoint}: {e}")
        policy = make_policy(cfg, actor_params, stats)
    results = {}
    env_base = dataclasses.replace(cfg.env, physics=a.physics)
    if a.plant is not None:
        from mjx_gap.plant import PlantParams

        env_base = dataclasses.replace(env_base, params=getattr(PlantParams, a.plant)())
    if a.tracker:
        if policy.carry_dim != 0:
            ap.error("--tracker needs a privileged expert checkpoint (this policy is recurrent: a visual one?)")
        env_base = dataclasses.replace(env_base, visual=True)
    suites = suite_configs(env_base, a.suite)
    if a.gate_roll_max_deg is not None:
        roll = math.radians(a.gate_roll_max_deg)
        suites = [(f"{n}-roll{a.gate_roll_max_deg:g}", limit_gate_roll(e, roll)) for n, e in suites]
        print(f"note: gate roll limited to ±{a.gate_roll_max_deg:g}° (diagnosis; not a SPEC suite)", file=sys.stderr)
    if a.gate_roll_deg:
        values = tuple(math.radians(s * r) for r in a.gate_roll_deg for s in (1.0, -1.0))
        tag = "/".join(f"{r:g}" for r in a.gate_roll_deg)
        suites = [(f"{n}-roll±{tag}", dataclasses.replace(e, gate_roll_values=values)) for n, e in suites]
        print(f"note: gate roll exactly ±{tag}° (diagnosis; not a SPEC suite)", file=sys.stderr)
    for name, env_cfg in suites:
        prog = lambda i, n, name=name: print(f"  {name}: {i}/{n} episodes", file=sys.stderr)  # noqa: E731
        flown = policy
        if a.tracker:
            from mjx_gap import estimate

            flown = estimate.tracking_policy(policy, estimate.TrackerConfig.from_env(env_cfg))
        res = evaluate(
            env_cfg, flown, jax.random.PRNGKey(a.seed), a.episodes, batch=min(a.batch, a.episodes), progress=prog
        )
        results[name] = res
        print(
            f"{name:<10} success {res['success']:.3f}  clean {res['clean']:.3f}  collision {res['collision']:.3f}  "
            f"traversed {res['traversed']:.3f}  speed mean {res['mean_speed']:.2f} max {res['max_speed']:.2f} m/s  "
            f"time to pass {res['time_to_pass_s']:.2f} s  ({res['episodes']} episodes, physics={a.physics})"
        )
        print(
            f"           stalled in front {res['stalled']:.3f}  flew around {res['missed']:.3f}  floor {res['floor']:.3f}  out of bounds "
            f"{res['out_of_bounds']:.3f}  median end distance to goal {res['median_d_goal_end']:.2f} m  mean return "
            f"{res['mean_return']:.0f}"
        )
        print(
            "           success by |gate roll| [deg]: "
            + "  ".join(f"{k}: {v:.2f}" for k, v in res["success_by_roll_deg"].items())
        )
        if "success_by_gate_roll_deg" in res:
            print(
                "           success at each |gate roll| [deg]: "
                + "  ".join(
                    f"{k}: {v:.3f} ({res['episodes_by_gate_roll_deg'][k]})"
                    for k, v in res["success_by_gate_roll_deg"].items()
                )
            )
        print(
            "           under-roll at the gate [deg] (gate roll − drone roll at the crossing or the end, median): "
            + "  ".join(f"{k}: {v:+.0f}" for k, v in res["under_roll_by_roll_deg"].items())
        )
    out = dict(
        checkpoint=a.checkpoint,
        suite=a.suite,
        seed=a.seed,
        physics=a.physics,
        tracker=a.tracker,
        plant=a.plant or "checkpoint's",
        params=dataclasses.asdict(env_base.params),
        results=results,
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
