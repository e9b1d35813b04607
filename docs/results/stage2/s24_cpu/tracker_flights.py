"""The privileged expert flown on the model-based reading of the masks (``mjx_gap.estimate``). (twenty-fourth session)

    python docs/results/stage2/s24_cpu/tracker_flights.py OUT.json [--episodes 128] [--suites train real]
        [--physics jax|mjx] [--seed 0] [--batch 128] [--set FIELD=VALUE ...] [--errors]

``pretrained/expert_track`` (deterministic) reads, at every step, the 29-value observation that
``estimate.track`` / ``estimate.privileged`` make of the masks and the 12 low-dimensional values alone (the
``tracker`` row; ``teacher``: the expert on the true values, same episodes; ``tracker_true_velocity``: the
tracker's reading with the true velocity put back, a diagnosis), over ``train.evaluate``'s suites and seed. ``--set`` changes a ``TrackerConfig`` field (numbers only). ``--errors`` also flies ``--batch`` episodes of
the first suite recording the estimate's errors against the truth (median over steps of corners, velocity, ψ).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import estimate
from mjx_gap import math as qm
from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy
from mjx_gap.train.evaluate import suite_configs

TEACHER = "pretrained/expert_track"


def errors(env_cfg, teacher, tc, key, n):
    """Median errors of the tracker's estimate along n flights of the tracking policy."""
    env = GapEnv(env_cfg)
    pol = estimate.tracking_policy(teacher, tc)

    @jax.jit
    def run(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(carry, _):
            s, c = carry
            act, c = jax.vmap(lambda o, x: pol.step(o, x))(s.obs, c)
            est = jax.vmap(lambda x, low: estimate.privileged(x, low, tc))(c, s.obs["lowdim"])
            true = s.obs["privileged"]
            corner = jnp.linalg.norm((est[:, 10:22] - true[:, 10:22]).reshape(n, 4, 3), axis=-1).mean(-1)
            vel = jnp.linalg.norm(est[:, :3] - true[:, :3], axis=-1)
            psi_true = jax.vmap(qm.yaw)(s.quad.quat) - jax.vmap(qm.yaw)(s.gate.quat)
            dpsi = jnp.abs(jnp.mod(c[:, 2] - psi_true + jnp.pi, 2 * jnp.pi) - jnp.pi)
            ahead = true[:, 10:22].reshape(n, 4, 3)[:, :, 0].min(-1) > 0.05
            return (step_frozen(env, s, act), c), dict(corner=corner, vel=vel, psi=dpsi, ahead=ahead, live=~s.done)

        _, rec = jax.lax.scan(body, (s0, jnp.zeros((n, estimate.STATE_SIZE))), None, env_cfg.episode_steps)
        return rec

    rec = jax.device_get(run(key))
    live, ahead = rec["live"], rec["live"] & rec["ahead"]
    med = lambda x, m: float(np.median(x[m])) if m.any() else float("nan")  # noqa: E731
    return dict(
        corner_cm_before=100 * med(rec["corner"], ahead),
        corner_cm_after=100 * med(rec["corner"], live & ~ahead),
        velocity_cm_s=100 * med(rec["vel"], live),
        velocity_cm_s_p90=100 * float(np.percentile(rec["vel"][live], 90)),
        psi_deg=float(np.degrees(med(rec["psi"], live))),
    )


def true_velocity(teacher, tc):
    """The tracking policy with the true body-frame velocity in place of the estimate (reads the privileged one)."""

    def apply(params, obs, carry):
        new = estimate.track(carry, obs["mask"], obs["lowdim"], tc)
        seen = estimate.privileged(new, obs["lowdim"], tc).at[:3].set(obs["privileged"][:3])
        return teacher.apply(params, dict(privileged=seen), jnp.zeros(0))[0], new

    return Policy(apply, teacher.params, estimate.STATE_SIZE)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--suites", nargs="+", default=["train"])
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    ap.add_argument("--seed", type=int, default=0, help="train.evaluate's seed")
    ap.add_argument("--batch", type=int, default=128, help="episodes flown at once")
    ap.add_argument("--variants", nargs="+", default=["teacher", "tracker"])
    ap.add_argument("--set", nargs="*", default=[], help="TrackerConfig FIELD=VALUE")
    ap.add_argument("--errors", action="store_true", help="record the estimate's errors on --batch flights first")
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics, visual=True)
    teacher = make_policy(tcfg, actor, stats)
    kw = {k: float(v) if "." in v or "e" in v else int(v) for k, v in (s.split("=", 1) for s in a.set)}
    tc = estimate.TrackerConfig.from_env(env_cfg, **kw)
    out = dict(args=vars(a), tracker=dataclasses.asdict(tc) | dict(rig=None), flights={})

    def save():
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2)

    if a.errors:
        t0 = time.time()
        suite_cfg = suite_configs(env_cfg, a.suites[0])[0][1]
        out["errors"] = errors(suite_cfg, teacher, tc, jax.random.PRNGKey(a.seed + 1), a.batch)
        print(f"errors ({a.batch} flights, {time.time() - t0:.0f} s): {out['errors']}", flush=True)
        save()
    policies = dict(
        teacher=lambda: teacher,
        tracker=lambda: estimate.tracking_policy(teacher, tc),
        tracker_true_velocity=lambda: true_velocity(teacher, tc),
    )
    for suite, suite_cfg in [c for name in a.suites for c in suite_configs(env_cfg, name)]:
        out["flights"][suite] = {}
        for name in a.variants:
            pol = policies[name]()
            t1 = time.time()
            r = evaluate(suite_cfg, pol, jax.random.PRNGKey(a.seed), a.episodes, batch=min(a.batch, a.episodes))
            out["flights"][suite][name] = {
                k: r[k]
                for k in ("success", "clean", "traversed", "collision", "floor", "out_of_bounds", "success_by_roll_deg")
            }
            print(
                f"{suite} ({a.physics}) {name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision "
                f"{r['collision']:.3f}, floor {r['floor']:.3f} ({a.episodes} episodes, {time.time() - t1:.0f} s)",
                flush=True,
            )
            save()


if __name__ == "__main__":
    main()
