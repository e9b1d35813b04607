"""How precise must a student's picture of the state be for the teacher's own map to fly? (twenty-first session)

    python docs/results/stage2/s21_cpu/teacher_tolerance.py OUT.json [--episodes 128] [--sigmas 0.05 0.1 0.2 0.5]

``pretrained/expert_track`` flies SPEC's full distribution (pure-JAX physics) with Gaussian errors added to
groups of its normalised privileged inputs (units: the normaliser's std of each value): ``white`` draws a new
error every step, ``bias`` one error per episode held for the whole flight (an estimator's systematic error).
Prints and writes success, collision and median under-roll per group, kind and size.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp

from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy

TEACHER = "pretrained/expert_track"
GROUPS = dict(
    velocity=slice(0, 3),
    attitude=slice(3, 7),
    acceleration=slice(7, 10),
    corners=slice(10, 22),
    goal=slice(22, 25),
    all_but_action=slice(0, 25),
)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--groups", nargs="+", default=list(GROUPS))
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax")
    teacher = make_policy(tcfg, actor, stats)
    std = jnp.maximum(jnp.sqrt(stats.var), 0.1)  # the normaliser's own scale (RunningStats.normalize)

    def make(kind):
        # carry: [step counter, 29 held errors]. white: a fresh error every step, keyed by the step counter and
        # the bits of the world's current forward velocity; bias: one error drawn at step 0, keyed by the bits of
        # the world's first corner values, then held. Worlds (and, for white, steps) so draw different errors.
        def apply(params, obs, carry):
            sigma, seed = params
            priv = obs["privileged"]
            step = carry[0]
            if kind == "white":
                k = jax.random.fold_in(
                    jax.random.fold_in(seed, step.astype(jnp.int32)), jax.lax.bitcast_convert_type(priv[0], jnp.int32)
                )
                err = jax.random.normal(k, (29,))
            else:
                k = jax.random.fold_in(seed, jax.lax.bitcast_convert_type(priv[10] + priv[11], jnp.int32))
                err = jnp.where(step == 0, jax.random.normal(k, (29,)), carry[1:])
            noisy = dict(obs, privileged=priv + sigma * std * err)
            act, _ = teacher.step(noisy, jnp.zeros(0))
            return act, jnp.concatenate([carry[:1] + 1, err])

        return apply

    rows = []
    base = evaluate(env_cfg, teacher, jax.random.PRNGKey(0), a.episodes, batch=min(128, a.episodes))
    rows.append(
        dict(
            group="none",
            kind="-",
            sigma=0.0,
            success=base["success"],
            collision=base["collision"],
            under_roll_deg=base["under_roll_deg"],
        )
    )
    print(f"teacher alone: success {base['success']:.3f}, collision {base['collision']:.3f}", flush=True)
    applies = {k: make(k) for k in ("white", "bias")}
    for g in a.groups:
        mask = jnp.zeros(29).at[GROUPS[g]].set(1.0)
        for kind in ("white", "bias"):
            for s in a.sigmas:
                pol = Policy(applies[kind], (s * mask, jax.random.PRNGKey(11)), 30)
                r = evaluate(env_cfg, pol, jax.random.PRNGKey(0), a.episodes, batch=min(128, a.episodes))
                rows.append(
                    dict(
                        group=g,
                        kind=kind,
                        sigma=s,
                        success=r["success"],
                        collision=r["collision"],
                        under_roll_deg=r["under_roll_deg"],
                    )
                )
                print(
                    f"{g:>15} {kind:>5} sigma {s:.2f}: success {r['success']:.3f}, collision "
                    f"{r['collision']:.3f}, median under-roll {r['under_roll_deg']:+.0f} deg",
                    flush=True,
                )
                with open(a.out, "w") as f:
                    json.dump(dict(args=vars(a), rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
