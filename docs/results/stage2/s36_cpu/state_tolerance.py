"""How precisely must the readout policy read the velocity and the yaw? (thirty-sixth session)

    python docs/results/stage2/s36_cpu/state_tolerance.py [--episodes 128] [--physics jax]

``train.readout --read state`` reads the body velocity and the yaw measured from the gate's and reports their
held-out median errors in cm/s and degrees. This flies ``pretrained/expert_track`` on SPEC's distribution (key 7,
the same episodes for every variant) with its true observation but for one change, in those units: a held offset of
the body-frame velocity along one body axis, white noise on it (drawn afresh every step), or a held turn of its
attitude about the world's vertical (a yaw error; the roll and pitch stay exact, as the readout policy's do).
"""

import argparse
import dataclasses

import jax
import jax.numpy as jnp

from mjx_gap import math as qm
from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    a = ap.parse_args()
    tcfg, actor, stats, _, _ = load_policy("pretrained/expert_track")
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics)
    teacher = make_policy(tcfg, actor, stats)

    def changed(fn, carry_dim=0):
        def apply(p, obs, carry):
            priv, carry = fn(obs["privileged"], carry)
            act, _ = teacher.step(dict(obs, privileged=priv), jnp.zeros(0))
            return act, carry

        return Policy(apply, None, carry_dim)

    def vel_offset(v):
        return changed(lambda priv, c: (priv.at[:3].add(jnp.asarray(v)), c))

    def vel_white(sigma):  # carry: a step counter for the noise's key, and the episode's first corner as its seed
        def fn(priv, c):
            key = jax.random.fold_in(jax.random.PRNGKey(0), jnp.int32(c[0]) * 7919 + jnp.int32(c[1] * 1e4))
            seed = jnp.where(c[0] == 0, priv[10], c[1])
            return priv.at[:3].add(sigma * jax.random.normal(key, (3,))), jnp.stack([c[0] + 1, seed])

        return changed(fn, 2)

    def yaw_offset(deg):
        turn = qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), jnp.radians(deg))
        return changed(lambda priv, c: (priv.at[3:7].set(qm.quat_mul(turn, priv[3:7])), c))

    runs = [("true", teacher)]
    runs += [
        (f"velocity + {d * 100:.0f} cm/s along body y (held)", vel_offset([0.0, d, 0.0])) for d in (0.05, 0.1, 0.2)
    ]
    runs += [
        (f"velocity + 10 cm/s along body {ax} (held)", vel_offset([0.1 * (ax == "x"), 0.0, 0.1 * (ax == "z")]))
        for ax in ("x", "z")
    ]
    runs += [(f"velocity + white noise {s * 100:.0f} cm/s a step", vel_white(s)) for s in (0.1, 0.3)]
    runs += [(f"attitude turned {d:g} deg about the vertical (held)", yaw_offset(d)) for d in (1.0, 3.0, 5.0)]
    for name, pol in runs:
        r = evaluate(env_cfg, pol, jax.random.PRNGKey(7), a.episodes, batch=min(64, a.episodes))
        print(
            f"{name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision {r['collision']:.3f}, floor "
            f"{r['floor']:.3f}, out of bounds {r['out_of_bounds']:.3f} ({a.episodes} episodes, "
            f"physics={a.physics})",
            flush=True,
        )


if __name__ == "__main__":
    main()
