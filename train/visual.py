"""Stage 2: the visual policy (CNN+GRU on binary gate masks) with the privileged critic warm-started.

    python -m train.visual --critic-from runs/expert --out runs/visual             # warm-started (the method)
    python -m train.visual --cold-start ...        # ablation: critic from scratch
    python -m train.visual --critic-from CKPT --frozen-critic ...                  # ablation: frozen critic
    python -m train.visual --critic-from CKPT --single-camera ...                  # ablation: one forward view
    python -m train.visual --bptt ...              # ablation: full-episode BPTT, no critic

Re-running the same command with the same --out resumes from its checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from mjx_gap.algos.qpg.train import QPGConfig, load_config, train


def build_config(a) -> QPGConfig:
    if a.critic_from:
        stage1 = load_config(a.critic_from)
        env, hidden, layer_norm = stage1.env, stage1.hidden, stage1.layer_norm
    else:
        base = QPGConfig()
        env, hidden, layer_norm = base.env, base.hidden, base.layer_norm
    env = dataclasses.replace(env, visual=True, cameras="forward" if a.single_camera else "two")
    if a.physics:
        env = dataclasses.replace(env, physics=a.physics)
    over = dict(actor="visual", env=env, hidden=hidden, layer_norm=layer_norm,
                critic_from=a.critic_from or "", train_critic=not a.frozen_critic)  # fmt: skip
    if a.bptt:
        over.update(critic=False, horizon=500, critic_from="")
    for k in ("num_envs", "horizon", "iterations", "seed", "eval_every", "eval_envs", "max_minutes"):
        if getattr(a, k) is not None:
            over[k] = getattr(a, k)
    return QPGConfig(**over)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--critic-from", default=None, help="stage-1 run directory to warm-start the critic from")
    ap.add_argument("--cold-start", action="store_true", help="train the critic from scratch (ablation)")
    ap.add_argument("--frozen-critic", action="store_true", help="keep the warm-started critic fixed (ablation)")
    ap.add_argument("--single-camera", action="store_true", help="one 84x150 forward view (ablation)")
    ap.add_argument("--bptt", action="store_true", help="full-episode BPTT without a critic (ablation)")
    ap.add_argument("--out", default="runs/visual")
    ap.add_argument("--physics", choices=("mjx", "jax"))
    for k in ("num-envs", "horizon", "iterations", "seed", "eval-every", "eval-envs"):
        ap.add_argument(f"--{k}", type=int)
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument("--no-resume", action="store_true")
    a = ap.parse_args(argv)
    if not a.critic_from and not (a.cold_start or a.bptt):
        ap.error("give --critic-from STAGE1_RUN (the method), or --cold-start / --bptt for the ablations")
    if a.critic_from and a.cold_start:
        ap.error("--cold-start and --critic-from exclude each other")
    if a.frozen_critic and not a.critic_from:
        ap.error("--frozen-critic needs --critic-from")
    cfg = build_config(a)
    print(f"stage 2 (visual, {'warm' if cfg.critic_from else 'cold'} critic{', frozen' if not cfg.train_critic else ''}, "
          f"cameras={cfg.env.cameras}) physics={cfg.env.physics} envs={cfg.num_envs} h={cfg.horizon} -> {a.out}")  # fmt: skip
    train(cfg, a.out, resume=not a.no_resume)
    print(f"checkpoint: {a.out}/policy.msgpack  metrics: {a.out}/metrics.csv  eval: {a.out}/eval.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
