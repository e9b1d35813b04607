"""Flights of a checkpoint on level gates after the pass: height, speed, thrust command, scaled reward and the target
critic's value along eight of 64 deterministic episodes (pure-JAX physics), then the critic's value of each of the
first eight drones held still at its goal with P = 1 (its start attitude kept).

    python docs/results/stage1/revised/floor/floor_probe.py RUN_DIR
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.env import GapEnv, full_distribution, limit_gate_roll, step_frozen
from mjx_gap.policy import load_policy, make_policy, networks

WORLDS = 64


def main(ckpt: str):
    cfg, actor_params, stats, _, target_params = load_policy(ckpt)
    env = GapEnv(limit_gate_roll(dataclasses.replace(full_distribution(cfg.env), physics="jax"), 0.0))
    policy = make_policy(cfg, actor_params, stats)
    critic = networks(cfg)[1]
    value = lambda obs: critic.apply(target_params, stats.normalize(obs["privileged"]))  # noqa: E731
    start = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), WORLDS))

    def body(s, _):
        a, _ = jax.vmap(policy.step)(s.obs, jnp.zeros((WORLDS, 0)))
        n = step_frozen(env, s, a)
        out = dict(
            z=s.quad.pos[:, 2],
            vz=s.quad.vel[:, 2],
            speed=jnp.linalg.norm(s.quad.vel, axis=-1),
            d_goal=jnp.linalg.norm(s.goal - s.quad.pos, axis=-1),
            thrust=a[:, 0],
            v=value(s.obs),
            r=n.reward * cfg.reward_scale,
            passed=s.passed,
            done=s.done,
            floor=n.metrics["crashed_floor"],
        )
        return n, out

    _, tr = jax.jit(lambda s: jax.lax.scan(body, s, None, length=env.config.episode_steps))(start)
    tr = {k: np.asarray(v) for k, v in tr.items()}
    alive = ~tr["done"]
    last = [int(np.where(alive[:, e])[0][-1]) for e in range(WORLDS)]
    for e in range(8):
        passed = np.where(tr["passed"][:, e] & alive[:, e])[0]
        p0 = int(passed[0]) if len(passed) else None
        print(f"world {e}: steps {last[e] + 1}, pass at {p0}, floor {bool(tr['floor'][last[e], e])}")
        around = [p0 - 5, p0, p0 + 10, p0 + 20, p0 + 40] if p0 is not None else []
        for k in sorted({0, 10, *around, last[e] - 10, last[e] - 3, last[e]}):
            if 0 <= k <= last[e]:
                print(
                    f"   k {k:3d} z {tr['z'][k, e]:5.2f} vz {tr['vz'][k, e]:+5.2f} |v| {tr['speed'][k, e]:4.2f} "
                    f"d_goal {tr['d_goal'][k, e]:4.2f} u_T {tr['thrust'][k, e]:+.2f} V {tr['v'][k, e]:+8.2f} "
                    f"r {tr['r'][k, e]:+6.2f} P {int(tr['passed'][k, e])}"
                )
    held = start.replace(
        quad=start.quad.replace(pos=start.goal, vel=jnp.zeros_like(start.quad.vel)), passed=jnp.ones(WORLDS, bool)
    )
    held = held.replace(obs=jax.vmap(env.observe)(held, jax.random.split(jax.random.PRNGKey(2), WORLDS)))
    print("V at the goal, still (P=1):", np.round(np.asarray(value(held.obs))[:8], 2))
    print("fraction floor:", float(np.mean([tr["floor"][last[e], e] for e in range(WORLDS)])))


if __name__ == "__main__":
    main(sys.argv[1])
