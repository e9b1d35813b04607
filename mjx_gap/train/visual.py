"""Stage 2: the visual policy (CNN+GRU on binary gate masks) with the privileged critic warm-started.

    python -m train.visual --critic-from runs/expert --out runs/visual             # warm-started (the method)
    python -m train.visual --critic-from runs/expert --cold-start ...               # ablation: critic from scratch
    python -m train.visual --critic-from runs/expert --set init_from=RUN [--cold-start | --frozen-critic]
                               # fine-tune a visual actor (cold start: its actor alone, the critic from scratch)
    python -m train.visual --critic-from CKPT --frozen-critic ...                  # ablation: frozen critic
    python -m train.visual --critic-from CKPT --single-camera ...                  # ablation: one forward view
    python -m train.visual --bptt ...              # ablation: full-episode BPTT, no critic

Re-running the same command with the same --out resumes from its checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

from mjx_gap.algos.qpg.train import train
from mjx_gap.config import QPGConfig, group_of, make_config, replace
from mjx_gap.rundir import load_config
from mjx_gap.train.expert import apply_sets

# Training fields a stage-2 run inherits from the stage-1 run it starts from (the recipe the critic was trained
# with); everything else is QPGConfig's default or set on the command line.
INHERITED = (
    "hidden",
    "layer_norm",
    "reward_scale",
    "gamma",
    "lam",
    "critic_epochs",
    "critic_minibatches",
    "target_alpha",
    "log_std_init",
    "horizon",
    "num_envs",
    "value_grad_warmup",
    "value_grad_ramp",
)


def build_config(a) -> QPGConfig:
    if a.critic_from:
        stage1 = load_config(a.critic_from)
        over = {k: getattr(getattr(stage1, group_of(k)) if group_of(k) else stage1, k) for k in INHERITED}
        env = stage1.env
    else:
        over, env = {}, QPGConfig().env
    env = dataclasses.replace(env, visual=True, cameras="forward" if a.single_camera else "two")
    env_over = {}
    if a.physics:
        env_over["physics"] = a.physics
    if a.gate_roll_max_deg is not None:
        env_over["gate_roll_max"] = math.radians(a.gate_roll_max_deg)
    warm = bool(a.critic_from) and not a.cold_start
    over.update(actor="visual", critic_from=a.critic_from if warm else "", train_critic=not a.frozen_critic)
    if warm:  # a fitted critic needs no value-gradient warm-up (the point of the warm start)
        over.update(value_grad_warmup=0, value_grad_ramp=0)
    if a.bptt:
        over.update(critic=False, horizon=500, critic_from="")
    for k in ("num_envs", "horizon", "iterations", "seed", "eval_every", "eval_envs", "max_minutes", "log_std_init"):
        if getattr(a, k) is not None:
            over[k] = getattr(a, k)
    apply_sets(a.set, over, env_over)
    if not warm and not a.bptt and over.get("init_from"):  # a cold start that fine-tunes a run takes its actor alone
        over["init_critic"] = False
    return make_config(env=replace(env, **env_over), **over)


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--critic-from", default=None, help="stage-1 run directory to warm-start the critic from")
    ap.add_argument(
        "--cold-start",
        action="store_true",
        help="critic from scratch (ablation); with --critic-from, only the stage-1 environment and recipe are taken",
    )
    ap.add_argument("--frozen-critic", action="store_true", help="keep the warm-started critic fixed (ablation)")
    ap.add_argument("--single-camera", action="store_true", help="one 84x150 forward view (ablation)")
    ap.add_argument("--bptt", action="store_true", help="full-episode BPTT without a critic (ablation)")
    ap.add_argument("--out", default="runs/visual")
    ap.add_argument("--physics", choices=("mjx", "jax"))
    for k in ("num-envs", "horizon", "iterations", "seed", "eval-every", "eval-envs"):
        ap.add_argument(f"--{k}", type=int)
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument("--log-std-init", type=float)
    ap.add_argument("--gate-roll-max-deg", type=float, help="training gate roll range ±deg (a recorded curriculum)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="any QPGConfig or env.FIELD; repeatable")
    ap.add_argument("--no-resume", action="store_true")
    return ap


def main(argv=None):
    ap = make_parser()
    a = ap.parse_args(argv)
    if not a.critic_from and not (a.cold_start or a.bptt):
        ap.error("give --critic-from STAGE1_RUN (the method), or --cold-start / --bptt for the ablations")
    if a.frozen_critic and (not a.critic_from or a.cold_start):
        ap.error("--frozen-critic needs a warm-started critic (--critic-from without --cold-start)")
    if a.critic_from and not os.path.exists(os.path.join(a.critic_from, "config.json")):
        ap.error(f"--critic-from {a.critic_from}: no config.json there (not a stage-1 run directory)")
    try:
        cfg = build_config(a)
    except ValueError as e:  # the config's own checks (a wrong size, a rate out of range): a usage error
        ap.error(str(e))
    if cfg.init_from and not os.path.exists(os.path.join(cfg.init_from, "policy.msgpack")):
        ap.error(f"init_from={cfg.init_from}: no policy.msgpack there (not a run directory)")
    print(
        f"stage 2 (visual, {'warm' if cfg.critic_from else 'cold'} critic{', frozen' if not cfg.train_critic else ''}, "
        f"cameras={cfg.env.cameras}) physics={cfg.env.physics} envs={cfg.num_envs} h={cfg.horizon} -> {a.out}"
    )
    train(cfg, a.out, resume=not a.no_resume)
    print(f"checkpoint: {a.out}/policy.msgpack  metrics: {a.out}/metrics.csv  eval: {a.out}/eval.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
