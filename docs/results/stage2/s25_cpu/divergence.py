"""Where the expert on the tracker's reading parts from the expert on the truth. (twenty-fifth session)

    python docs/results/stage2/s25_cpu/divergence.py OUT.json [--episodes 128] [--suite real] [--physics jax|mjx]
        [--seed 0]

Flies the same ``--episodes`` episodes (``train.evaluate``'s suite, key ``PRNGKey(seed)``, one batch) twice:
``pretrained/expert_track`` on the true privileged observation (teacher) and on ``mjx_gap.estimate``'s reading of
the masks and low-dim values (tracker). Counts the episodes each wins, and for those only the teacher wins: the step
at which the two flights first part by more than 2 cm, the gate's roll, and the tracker's errors (velocity, corners,
ψ) up to that step (largest) and at its start, and how many of the steps before it saw fewer lit pixels than the fit
needs (the gate out of view). The exact sign test (McNemar's) on the episodes only one of them wins says whether
the difference in success exceeds what flips of marginal episodes give.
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


def sign_test_p(a: int, b: int) -> float:
    """Two-sided exact sign test (McNemar's) on the discordant episodes: a won by one policy only, b by the other."""
    from scipy.stats import binomtest

    return 1.0 if a + b == 0 else float(binomtest(a, a + b, 0.5).pvalue)


def fly(env, pol, key, n, tc=None):
    """Per step: position, the step's live flag and, with the tracker (tc given), its errors; the final success."""

    @jax.jit
    def run(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(carry, _):
            s, c = carry
            act, c = jax.vmap(pol.step)(s.obs, c)
            rec = dict(pos=s.quad.pos, live=~s.done)
            if tc is not None:
                est = jax.vmap(lambda x, low: estimate.privileged(x, low, tc))(c, s.obs["lowdim"])
                true = s.obs["privileged"]
                rec["vel"] = jnp.linalg.norm(est[:, :3] - true[:, :3], axis=-1)
                rec["corner"] = jnp.linalg.norm((est[:, 10:22] - true[:, 10:22]).reshape(n, 4, 3), axis=-1).mean(-1)
                psi = jax.vmap(qm.yaw)(s.quad.quat) - jax.vmap(qm.yaw)(s.gate.quat)
                rec["psi"] = jnp.abs(jnp.mod(c[:, 2] - psi + jnp.pi, 2 * jnp.pi) - jnp.pi)
                rec["lit"] = jnp.sum(s.obs["mask"], axis=(1, 2))
            return (step_frozen(env, s, act), c), rec

        (s, _), rec = jax.lax.scan(body, (s0, jnp.zeros((n, pol.carry_dim))), None, env.config.episode_steps)
        roll, _ = jax.vmap(qm.roll_pitch)(s0.gate.quat)
        return rec, s.metrics["success"], s.metrics["collision"], roll

    return jax.device_get(run(key))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--suite", default="real")
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    base = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics, visual=True)
    name, env_cfg = suite_configs(base, a.suite)[0]
    env, tc = GapEnv(env_cfg), estimate.TrackerConfig.from_env(env_cfg)
    teacher = make_policy(tcfg, actor, stats)
    key, n = jax.random.PRNGKey(a.seed), a.episodes
    te, te_ok, _, roll = fly(env, teacher, key, n)
    tr, tr_ok, tr_col, _ = fly(env, estimate.tracking_policy(teacher, tc), key, n, tc)
    te_ok, tr_ok = te_ok.astype(bool), tr_ok.astype(bool)
    lost = np.nonzero(te_ok & ~tr_ok)[0]
    apart = np.linalg.norm(te["pos"] - tr["pos"], axis=-1) > 0.02  # (T, n)
    rows = []
    for i in lost:
        k = int(np.argmax(apart[:, i])) if apart[:, i].any() else int(tr["live"][:, i].sum())
        win = slice(0, k + 1)
        rows.append(
            dict(
                episode=int(i),
                gate_roll_deg=round(float(np.degrees(roll[i])), 1),
                parted_step=k,
                end_step=int(tr["live"][:, i].sum()),
                collision=bool(tr_col[i]),
                vel_cm_s_max=round(100 * float(tr["vel"][win, i].max()), 2),
                vel_cm_s_at_start=round(100 * float(tr["vel"][0, i]), 2),
                corner_mm_max=round(1000 * float(tr["corner"][win, i].max()), 2),
                psi_deg_max=round(float(np.degrees(tr["psi"][win, i].max())), 3),
                steps_out_of_view=int((tr["lit"][win, i] < tc.min_points).sum()),
            )
        )
    out = dict(
        args=vars(a),
        suite=name,
        episodes=n,
        teacher_success=float(te_ok.mean()),
        tracker_success=float(tr_ok.mean()),
        both=int((te_ok & tr_ok).sum()),
        teacher_only=len(lost),
        tracker_only=int((~te_ok & tr_ok).sum()),
        neither=int((~te_ok & ~tr_ok).sum()),
        lost=rows,
    )
    out["sign_test_p"] = sign_test_p(out["teacher_only"], out["tracker_only"])
    print(
        f"{name} ({a.physics}, {n} episodes): teacher {out['teacher_success']:.3f}, tracker "
        f"{out['tracker_success']:.3f}; both {out['both']}, teacher only {out['teacher_only']}, tracker only "
        f"{out['tracker_only']}, neither {out['neither']} (sign test p {out['sign_test_p']:.3f})"
    )
    for r in rows:
        print("  " + ", ".join(f"{k} {v}" for k, v in r.items()))
    with open(a.out, "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
