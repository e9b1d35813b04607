"""What the teacher's critic promises where the fine-tuned student stopped: V(s) of pretrained/expert_track's critic
(and target critic) at level, aligned states on the axis of an upright gate at (0, 0, 1.4) (the reward audit's
geometry, ``mjx_gap.audit``), hovering or flying towards the gate, beside the audit's discounted returns of the
scripted sequences from the start 2 m in front. Prints a table (CPU, a few seconds):

    python docs/results/stage2/s30_critic_values.py [--checkpoint pretrained/expert_track]
"""

import argparse
import dataclasses

import jax
import jax.numpy as jnp

from mjx_gap.audit import GATE_Z, _batched_rewards, sequence_return
from mjx_gap.env import GapEnv
from mjx_gap.geometry import Gate
from mjx_gap.physics import QuadState
from mjx_gap.policy import load_policy, networks

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--checkpoint", default="pretrained/expert_track")
args = ap.parse_args()

cfg, _, stats, cp, tp = load_policy(args.checkpoint)
env_cfg = dataclasses.replace(cfg.env, physics="jax", accel_noise=0.0)
env = GapEnv(env_cfg)
_, critic = networks(cfg)
gate = Gate.rectangle(jnp.array([0.0, 0.0, GATE_Z]), 0.0, 0.0)
goal = jnp.array([env_cfg.goal_offset, 0.0, GATE_Z])
base = env.reset(jax.random.PRNGKey(0)).replace(gate=gate, goal=goal)
level = jnp.array([1.0, 0.0, 0.0, 0.0])


@jax.jit
def values(x, v):
    """V and target V at the level state at (x, 0, 1.4) moving at v m/s along +x, hover thrust, hover prev action."""
    q = QuadState.at_rest(jnp.array([x, 0.0, GATE_Z]), level, env_cfg.params).replace(vel=jnp.array([v, 0.0, 0.0]))
    obs = env.observe(base.replace(quad=q, passed=x >= 0.0), jax.random.PRNGKey(1))["privileged"]
    o = stats.normalize(obs)
    return critic.apply(cp, o), critic.apply(tp, o)


rewards = _batched_rewards(env_cfg)
g = 0.99
print(f"V(s) of {args.checkpoint}'s critic / target critic; level, on the gate axis, gate at x = 0")
print("| x (m) | " + " | ".join(f"v = {v:g} m/s" for v in (0.0, 1.0, 2.0, 3.0)) + " | reward a step hovering there |")
print("|---|---|---|---|---|---|")
for x in (-2.0, -1.5, -1.0, -0.5, -0.25, -0.1, 0.3, 1.0, 1.5):
    cells = []
    for v in (0.0, 1.0, 2.0, 3.0):
        a, b = (float(t) for t in values(x, v))
        cells.append(f"{a:.0f} / {b:.0f}")
    r = float(rewards(jnp.array([[x, 0.0, GATE_Z]]), jnp.zeros((1, 3)), jnp.array([x >= 0.0]))[0][0])
    print(f"| {x:g} | " + " | ".join(cells) + f" | {r:.3f} (forever: {r / (1 - g):.0f}) |")
print()
print("the audit's discounted returns from x = -2 m (gamma 0.99, 500 steps):")
for name, x_end in (("clean", env_cfg.goal_offset), ("park_front", -0.25), ("park_inside", -0.01)):
    for v in (1.0, 2.0):
        ret, failed = sequence_return(env_cfg, x_end, v)
        print(f"  {name}_{v:g}: {ret:.1f}{'  (fails)' if failed else ''}")
print(f"  hover_start: {sequence_return(env_cfg, -2.0, 0.0)[0]:.1f}")
