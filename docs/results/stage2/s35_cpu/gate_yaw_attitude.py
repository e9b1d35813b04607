"""Does the teacher fly as well with its attitude's yaw measured from the gate's? (thirty-fifth session)

    python docs/results/stage2/s35_cpu/gate_yaw_attitude.py [--episodes 128] [--physics jax]

``sequence_readout.py --read-state`` fits the readout to the attitude with its yaw measured from the gate's (the
student cannot observe its absolute yaw), and the teacher is flown on that estimate. This flies
``pretrained/expert_track`` on the same episodes (key 7, SPEC's distribution) with its privileged attitude as it is,
and replaced by the exact gate-relative one that the readout is fitted to, so that the target's convention is checked
before any fit.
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

    def relative(p, obs, carry):  # the env hands the policy its observation only: the gate's yaw comes from
        # the goal (SPEC §5: goal_offset beyond the centre along the gate's yawed normal) and the corners
        priv = obs["privileged"]
        q = priv[3:7]
        rot = qm.quat_to_rot(q)  # body -> world
        centre_to_goal = rot @ (priv[22:25] - priv[10:22].reshape(4, 3).mean(0))  # goal_offset along the normal
        yaw_g = jnp.arctan2(centre_to_goal[1], centre_to_goal[0])
        turn = qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), -yaw_g)
        q_rel = qm.quat_mul(turn, q)
        q_rel = q_rel * jnp.where(q_rel[0] < 0, -1.0, 1.0)
        return teacher.step(dict(obs, privileged=priv.at[3:7].set(q_rel)), carry)

    for name, pol in (("teacher", teacher), ("teacher, gate-relative yaw", Policy(relative, None, 0))):
        r = evaluate(env_cfg, pol, jax.random.PRNGKey(7), a.episodes, batch=min(64, a.episodes))
        print(
            f"{name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision {r['collision']:.3f} "
            f"({a.episodes} episodes, physics={a.physics})"
        )


if __name__ == "__main__":
    main()
