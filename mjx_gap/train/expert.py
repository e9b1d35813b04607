"""Stage 1: train the privileged expert and critic with QPG (SPEC §10) or a baseline.

    python -m train.expert --preset cpu --out runs/expert_cpu
    python -m train.expert --preset default --out runs/expert --max-minutes 9      # resumable
    python -m train.expert --preset bptt | no_value_grad ...                        # baselines
    python -m train.expert --preset gpu --seeds 0 1 2 --out runs/gpu3               # 3 seeds in one program
    python -m train.expert --preset gpu_continue --init-from RUN_DIR ...            # fine-tune (phase 2)
    python -m train.expert --preset qpg --phases 0:4890 100:1323 300:3532 300:1200  # pretrained/expert's recipe
    python -m train.expert --preset qpg_roll --out runs/qpg_roll  # one phase from scratch, the roll curriculum

Common fields have flags (``--num-envs 256 --horizon 32 --physics jax``); any QPGConfig or EnvConfig field
can be set with ``--set``, e.g. ``--set critic_epochs=4 --set env.w_center=4 --set env.gate_z=1.3,1.5``.
Re-running the same command in the same --out resumes from its checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from mjx_gap import groups
from mjx_gap.algos.qpg.train import PRESETS, train
from mjx_gap.config import QPGConfig, replace
from mjx_gap.env import EnvConfig
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import make_policy


def build_config(a) -> QPGConfig:
    cfg = PRESETS[a.preset]
    over = {
        k: getattr(a, k)
        for k in (
            "num_envs",
            "horizon",
            "iterations",
            "seed",
            "eval_every",
            "max_minutes",
            "log_std_init",
            "reward_scale",
            "eval_envs",
            "init_from",
            "roll_start_deg",
        )
        if getattr(a, k) is not None
    }
    if a.preset == "gpu_continue" and not a.init_from:
        raise SystemExit("--preset gpu_continue fine-tunes a trained run: pass --init-from RUN_DIR")
    if a.init_from and not os.path.exists(os.path.join(a.init_from, "policy.msgpack")):
        raise SystemExit(f"--init-from {a.init_from}: no policy.msgpack there (not a run directory)")
    if a.no_critic:
        over["critic"] = False
    if a.no_value_grad:
        over["value_grad"] = False
    env_over = {}
    if a.physics:
        env_over["physics"] = a.physics
    for k in ("w_crash", "w_collision", "margin"):
        if getattr(a, k) is not None:
            env_over[k] = getattr(a, k)
    if a.gate_roll_max_deg is not None:
        import math

        env_over["gate_roll_max"] = math.radians(a.gate_roll_max_deg)
    apply_sets(a.set, over, env_over)
    if env_over:
        over["env"] = replace(over.get("env", cfg.env), **env_over)
    return replace(cfg, **over)


def apply_sets(items, over: dict, env_over: dict):
    """Parse ``--set KEY=VALUE`` items into the QPGConfig overrides ``over`` (a sub-config's field by its own name,
    ``seed``, or as ``run.seed``) and, for ``env.FIELD``, the EnvConfig overrides ``env_over`` (both updated in
    place)."""
    for item in items or ():
        key, _, value = item.partition("=")
        if key.startswith("env."):
            name, parsed = parse_grouped(EnvConfig, key, key[4:], value)
            env_over[name] = parsed
        else:
            name, parsed = parse_grouped(QPGConfig, key, key, value)
            over[name] = parsed


def parse_grouped(cls, key: str, path: str, value: str):
    """(field name, parsed value) of ``path`` in ``cls``: a field of its own or of one of its sub-configs, by the
    field's own name or as GROUP.FIELD (``key`` is the item as given, for the message)."""
    prefix, _, name = path.rpartition(".")
    group = prefix or groups.group_of(cls, name)
    if group and group not in groups.groups(cls):
        raise SystemExit(
            f"--set {key}: {cls.__name__} has no group {group!r} (groups: {', '.join(groups.groups(cls))})"
        )
    return name, parse_field(groups.groups(cls)[group] if group else cls, name, value)


def parse_field(cls, name: str, value: str):
    """Parse ``value`` for the dataclass field ``cls.name`` by the type of its default."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields or dataclasses.is_dataclass(fields[name].default):  # a sub-config, not a value
        raise SystemExit(f"--set: {cls.__name__} has no settable field {name!r} (fields: {', '.join(fields)})")
    default = fields[name].default
    try:
        if isinstance(default, bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(value)
            return value.lower() in ("true", "1")
        if isinstance(default, tuple):
            return tuple(type(default[0])(v) if default else float(v) for v in value.split(",") if v)
        return type(default)(value)
    except ValueError:
        raise SystemExit(f"--set {name}={value}: expected a {type(default).__name__}") from None


def parse_phases(ap, a) -> list[tuple[float, int]]:
    """``--phases W:N ...`` as (w_clear, iterations) pairs; a usage error (exit 2) for a malformed item or a flag that
    the phases decide themselves."""
    if not a.phases:
        return []
    out = []
    for item in a.phases:
        w, _, n = item.partition(":")
        try:
            out.append((float(w), int(n)))
        except ValueError:
            ap.error(f"--phases {item}: expected W:N (a clearance weight and a number of iterations)")
        if out[-1][0] < 0 or out[-1][1] < 1:
            ap.error(f"--phases {item}: the weight must be >= 0 and the iterations >= 1")
    for flag, given in (
        ("--seeds", a.seeds),
        ("--stop-at", a.stop_at),
        ("--algo ppo", a.algo == "ppo"),
        ("--final-eval", a.final_eval),
    ):
        if given:
            ap.error(f"--phases trains its own phases: {flag} does not combine with it")
    return out


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--algo", default="qpg", choices=("qpg", "ppo"), help="ppo: the PPO baseline (same env)")
    ap.add_argument("--out", default=None, help="run directory (default runs/expert_<preset>)")
    ap.add_argument("--num-envs", type=int)
    ap.add_argument("--horizon", type=int)
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--eval-every", type=int)
    ap.add_argument("--eval-envs", type=int)
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument(
        "--stop-at",
        type=int,
        metavar="N",
        help="end this call after iteration N with a checkpoint (the learning rates still decay over "
        "--iterations); the same command resumes",
    )
    ap.add_argument("--log-std-init", type=float)
    ap.add_argument("--reward-scale", type=float)
    ap.add_argument("--physics", choices=("mjx", "jax"))
    ap.add_argument("--gate-roll-max-deg", type=float, help="training curriculum: gate roll range ±deg")
    ap.add_argument("--roll-start-deg", type=float, help="roll curriculum: the first range ±deg")
    ap.add_argument(
        "--init-from",
        metavar="RUN_DIR",
        help="fine-tune: start actor, critic, target critic and normaliser from this run (fresh optimisers)",
    )
    ap.add_argument("--w-crash", type=float, help="penalty of floor / out-of-bounds / non-finite terminations")
    ap.add_argument("--w-collision", type=float, help="one-time collision penalty")
    ap.add_argument("--margin", choices=("speed", "paper"), help="clearance-margin form (SPEC §6)")
    ap.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="set any QPGConfig field (or env.FIELD of EnvConfig); repeatable",
    )
    ap.add_argument(
        "--phases",
        nargs="+",
        metavar="W:N",
        help="train in phases of clearance weight W (env.w_clear) for N iterations each, every phase "
        "fine-tuning the previous one (OUT/phase<k>); the result, the last phase's best periodic "
        "evaluation, is copied to OUT",
    )
    ap.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="SEED",
        help="train one run per seed in one program (vmapped), each in OUT/seed_<SEED>",
    )
    ap.add_argument("--no-critic", action="store_true", help="BPTT baseline (no bootstrap)")
    ap.add_argument("--no-value-grad", action="store_true", help="QPG without the value gradient")
    ap.add_argument("--no-resume", action="store_true")
    ap.add_argument("--final-eval", type=int, default=0, help="episodes of a final evaluation (0: none)")
    ap.add_argument("--json", default=None, help="write the final evaluation as JSON here")
    return ap


def main(argv=None):
    ap = make_parser()
    a = ap.parse_args(argv)
    try:
        cfg = build_config(a)
    except ValueError as e:  # the config's own checks (a wrong size, a rate out of range): a usage error
        ap.error(str(e))
    out = a.out or f"runs/expert_{a.preset}"
    if os.path.exists(out) and not os.path.isdir(out):
        ap.error(f"--out {out} is a file; a run directory is needed")
    if a.stop_at is not None and a.stop_at < 1:
        ap.error(f"--stop-at {a.stop_at}: an iteration must be >= 1")
    phases = parse_phases(ap, a)
    if a.seeds and a.algo == "ppo":
        raise SystemExit("--seeds is for QPG and its baselines; run PPO once per --seed")
    if a.algo == "ppo":
        from mjx_gap.algos.ppo.train import PPOConfig, train_ppo

        pcfg = PPOConfig(
            env=cfg.env,
            num_envs=cfg.num_envs,
            horizon=cfg.horizon,
            iterations=cfg.iterations,
            seed=cfg.run.seed,
            hidden=cfg.net.hidden,
        )
        print(f"stage 1 (PPO) physics={cfg.env.physics} envs={pcfg.num_envs} h={pcfg.horizon} -> {out}")
        train_ppo(
            pcfg,
            out,
            eval_every=cfg.run.eval_every,
            eval_envs=cfg.run.eval_envs,
            max_minutes=cfg.run.max_minutes,
            checkpoint_every=cfg.run.checkpoint_every,
            resume=not a.no_resume,
        )
        print(f"metrics: {out}/metrics.csv  eval: {out}/eval.csv")
        return 0
    print(
        f"stage 1 ({'QPG' if cfg.critic else 'BPTT'}{'' if cfg.value_grad else ', no value grad'}) "
        f"physics={cfg.env.physics} envs={cfg.num_envs} h={cfg.horizon} -> {out}"
    )
    if phases:
        from mjx_gap.algos.qpg.train import train_phases

        result = train_phases(cfg, out, phases, resume=not a.no_resume)
        print(
            f"result: {result}; evaluate it with python -m train.evaluate --checkpoint {out}"
            if result
            else "stopped by --max-minutes: run the same command again to go on"
        )
        return 0
    if a.seeds:
        from mjx_gap.algos.qpg.train import train_seeds

        if a.final_eval:
            raise SystemExit("--final-eval takes one run: evaluate each OUT/seed_<SEED> with train.evaluate")
        train_seeds(cfg, out, a.seeds, resume=not a.no_resume, stop_at=a.stop_at)
        print(f"runs: {', '.join(f'{out}/seed_{s}' for s in a.seeds)}")
        return 0
    ts = train(cfg, out, resume=not a.no_resume, stop_at=a.stop_at)
    if a.final_eval:
        import jax

        ev = evaluate(cfg.env, make_policy(cfg, ts.actor_params, ts.obs_stats), jax.random.PRNGKey(123), a.final_eval)
        print(json.dumps(ev, indent=2))
        if a.json:
            with open(a.json, "w") as f:
                json.dump(ev, f, indent=2)
    print(f"checkpoint: {out}/policy.msgpack  metrics: {out}/metrics.csv  eval: {out}/eval.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
