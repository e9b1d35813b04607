"""How precisely must the gate be read once the drone has crossed it? (thirty-sixth session)

    python docs/results/stage2/s36_cpu/after_crossing.py [--episodes 128] [--physics jax]

The readout policy reads the gate's corners behind the drone after the crossing from memory alone (the gate is out
of view); the thirty-fifth session's readout, fitted before the crossing only, then led the teacher to the floor
or out of bounds. This flies ``pretrained/expert_track`` on SPEC's distribution (key 7, the same episodes for every
variant) with its 12 corner values changed from the step on which every corner is behind it (body x < -0.05 m, the
oracle switch of ``sequence_readout.py``): frozen at their last value before the crossing (a reading that stops
updating), or shifted by a constant offset along the body's x, y or z axis (a held error), its other values true.
"""

import argparse
import dataclasses

import jax
import jax.numpy as jnp

from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy

CORNERS = slice(10, 22)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    a = ap.parse_args()
    tcfg, actor, stats, _, _ = load_policy("pretrained/expert_track")
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics)
    teacher = make_policy(tcfg, actor, stats)

    def frozen(p, obs, carry):  # carry: [crossed, the corners at the last step before the crossing (12)]
        priv = obs["privileged"]
        crossed = (carry[0] > 0.5) | (priv[CORNERS].reshape(4, 3)[:, 0].max() < -0.05)
        held = jnp.where(crossed, carry[1:], priv[CORNERS])
        act, _ = teacher.step(dict(obs, privileged=priv.at[CORNERS].set(held)), jnp.zeros(0))
        return act, jnp.concatenate([crossed.astype(jnp.float32)[None], held])

    def shifted(offset):
        def apply(p, obs, carry):
            priv = obs["privileged"]
            crossed = priv[CORNERS].reshape(4, 3)[:, 0].max() < -0.05
            moved = priv[CORNERS] + jnp.tile(jnp.asarray(offset), 4) * crossed
            return teacher.step(dict(obs, privileged=priv.at[CORNERS].set(moved)), carry)

        return Policy(apply, None, 0)

    runs = [("true corners", teacher), ("frozen at the crossing", Policy(frozen, None, 13))]
    for d in (0.1, 0.3):
        for i, axis in enumerate("xyz"):
            offset = [0.0, 0.0, 0.0]
            offset[i] = d
            runs.append((f"+{d * 100:.0f} cm along body {axis}", shifted(offset)))
    for name, pol in runs:
        r = evaluate(env_cfg, pol, jax.random.PRNGKey(7), a.episodes, batch=min(64, a.episodes))
        print(
            f"{name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision {r['collision']:.3f}, floor "
            f"{r['floor']:.3f}, out of bounds {r['out_of_bounds']:.3f}, median end distance to goal "
            f"{r['median_d_goal_end']:.2f} m ({a.episodes} episodes, physics={a.physics})",
            flush=True,
        )


if __name__ == "__main__":
    main()
