"""Tracker settings compared on the same flights: the expert flies on the truth, several trackers read alongside.
(twenty-eighth session)

    python docs/results/stage2/s28_cpu/tracker_configs.py OUT.json [--episodes 128] [--suite real] [--physics jax]
        [--seed 0] [--variant NAME FIELD=VALUE ...] ...

``pretrained/expert_track`` flies ``--episodes`` episodes of ``train.evaluate``'s suite on the true privileged
observation; each ``--variant`` (``TrackerConfig`` fields changed from the defaults; the variant ``default`` is always
included) runs ``estimate.track`` on the same masks and low-dim values, open loop, so that every variant reads the
same flights. Reported per variant: the body-frame velocity error by step range (median and 90th percentile), the
error of the gate's corners and of ψ while the gate is ahead, and of the corners while the gate's nearest corner is
within 1 m ahead (99th percentile, largest, and the episodes where it exceeds 1 cm).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import estimate
from mjx_gap import math as qm
from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.policy import load_policy, make_policy
from mjx_gap.train.evaluate import suite_configs

TEACHER = "pretrained/expert_track"
STEP_RANGES = ((0, 1), (1, 5), (5, 10), (10, 20), (20, 50), (50, 500))


def parse_value(v: str):
    return float(v) if any(c in v for c in ".e") else int(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--suite", default="real")
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", nargs="+", action="append", default=[], metavar="NAME [FIELD=VALUE ...]")
    a = ap.parse_args()
    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    base = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics, visual=True)
    name, env_cfg = suite_configs(base, a.suite)[0]
    env, teacher = GapEnv(env_cfg), make_policy(tcfg, actor, stats)
    variants = {"default": {}} | {
        v[0]: dict((s.split("=", 1)[0], parse_value(s.split("=", 1)[1])) for s in v[1:]) for v in a.variant
    }
    tcs = {k: estimate.TrackerConfig.from_env(env_cfg, **kw) for k, kw in variants.items()}
    n = a.episodes

    @jax.jit
    def run(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(carry, _):
            s, cs = carry
            act, _ = jax.vmap(teacher.step)(s.obs, jnp.zeros((n, 0)))
            true = s.obs["privileged"]
            psi_true = jax.vmap(qm.yaw)(s.quad.quat) - jax.vmap(qm.yaw)(s.gate.quat)
            x_min = true[:, 10:22].reshape(n, 4, 3)[:, :, 0].min(-1)
            rec, new = dict(live=~s.done, ahead=x_min > 0.05, near=(x_min > 0.05) & (x_min < 1.0)), {}
            for k, tc in tcs.items():
                c = jax.vmap(lambda x, m, low, tc=tc: estimate.track(x, m, low, tc))(
                    cs[k], s.obs["mask"], s.obs["lowdim"]
                )
                est = jax.vmap(lambda x, low, tc=tc: estimate.privileged(x, low, tc))(c, s.obs["lowdim"])
                rec[k] = dict(
                    vel=jnp.linalg.norm(est[:, :3] - true[:, :3], axis=-1),
                    corner=jnp.linalg.norm((est[:, 10:22] - true[:, 10:22]).reshape(n, 4, 3), axis=-1).mean(-1),
                    psi=jnp.abs(jnp.mod(c[:, 2] - psi_true + jnp.pi, 2 * jnp.pi) - jnp.pi),
                )
                new[k] = c
            return (step_frozen(env, s, act), new), rec

        init = {k: jnp.zeros((n, estimate.STATE_SIZE)) for k in tcs}
        _, rec = jax.lax.scan(body, (s0, init), None, env_cfg.episode_steps)
        return rec

    rec = jax.device_get(run(jax.random.PRNGKey(a.seed)))
    live, ahead = rec["live"], rec["live"] & rec["ahead"]
    steps = np.arange(live.shape[0])[:, None] * np.ones((1, n), int)
    out = dict(args=vars(a), suite=name, episodes=n, variants=variants, results={})
    for k in tcs:
        r = rec[k]
        row = {}
        for lo, hi in STEP_RANGES:
            m = live & (steps >= lo) & (steps < hi)
            v = 100 * r["vel"][m]
            row[f"vel_cm_s_{lo}-{hi}"] = [round(float(np.median(v)), 3), round(float(np.percentile(v, 90)), 3)]
        c, p = 1000 * r["corner"][ahead], np.degrees(r["psi"][ahead])
        row["corner_mm_ahead_median_p90_p99"] = [round(float(x), 3) for x in np.percentile(c, [50, 90, 99])]
        row["psi_deg_ahead_median_p90_p99"] = [round(float(x), 4) for x in np.percentile(p, [50, 90, 99])]
        near = live & rec["near"]  # the gate's nearest corner within 1 m ahead
        cn = 1000 * r["corner"][near]
        row["corner_mm_near_p99_max"] = [round(float(np.percentile(cn, 99)), 3), round(float(cn.max()), 3)]
        row["episodes_corner_over_10mm_near"] = int(((1000 * r["corner"] > 10) & near).any(0).sum())
        out["results"][k] = row
        print(k, variants[k], row, flush=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
