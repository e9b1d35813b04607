"""Reward audit (SPEC §6): discounted returns of scripted state sequences from one start.

The sequences fly along the gate normal of an upright gate at (0, 0, 1.4) from 2 m in front, with a
trapezoidal speed profile (cruise speed v, ±4 m/s² acceleration), level and aligned, hover action held:

- ``clean_v``: through the opening's centre to the goal (1.5 m behind), then hover there;
- ``ram_v``: the same approach 0.07 m high, so the box's top clips the top bar: ends in a collision
  (the best-scoring ram: nearly full clearance margin right up to contact);
- ``park_inside_v``: the same approach, stopping with the centroid 1 cm before the gate plane, hovering there;
- ``park_front_v``: the same approach, stopping 0.25 m in front of the gate, hovering there;
- ``around_v``: the same flight 0.6 m to the side (clear of the frame), turning back onto the axis after the gate
  plane to end at the goal: it crosses the plane outside the opening (a miss; ends the episode when
  ``miss_terminates``, otherwise it goes on to hover at the goal);
- ``hover_start``: hover at the start.

The default reward must rank ``clean_v`` above every other sequence flown at the same cruise speed v and
above ``hover_start``, and every ``ram_v`` and ``around_v`` below ``hover_start`` (a failed attempt never beats not
trying). ``python -m mjx_gap.audit`` prints the table.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.env import EnvConfig, GapEnv
from mjx_gap.geometry import Gate, box_gate_collision, point_in_opening
from mjx_gap.physics import QuadState

GAMMA = 0.99
START_X = -2.0
GATE_Z = 1.4
AROUND_Y = 0.6  # beside the frame: outer half width 0.34 m + the box's half diagonal in y 0.18 m < 0.6 m


def _profile(x_end: float, v: float, steps: int, dt: float, accel: float = 4.0):
    """(steps+1,) positions and velocities along x from START_X to x_end (trapezoidal speed profile)."""
    xs, vs = [START_X], [0.0]
    x, vel = START_X, 0.0
    for _ in range(steps):
        remaining = x_end - x
        stop_dist = vel**2 / (2 * accel)
        if remaining <= 1e-6 and vel <= 1e-6:
            vel, x = 0.0, x_end
        elif stop_dist >= remaining:
            vel = max(vel - accel * dt, 0.0)
            x = min(x + vel * dt, x_end)
        else:
            vel = min(vel + accel * dt, v)
            x = x + vel * dt
        xs.append(x)
        vs.append(vel)
    return np.array(xs), np.array(vs)


@functools.lru_cache(maxsize=32)
def _batched_rewards(config: EnvConfig):
    """Jitted (K,) rewards and collisions of K level, aligned states along the gate normal."""
    env = GapEnv(config)
    gate = Gate.rectangle(jnp.array([0.0, 0.0, GATE_Z]), 0.0, 0.0)
    goal = jnp.array([config.goal_offset, 0.0, GATE_Z])
    hover = jnp.asarray(config.params.hover_action)
    q = jnp.array([1.0, 0.0, 0.0, 0.0])

    def one(pos, vel, passed):
        s = QuadState.at_rest(pos, q, config.params).replace(vel=vel)
        r = env.total_reward(env.reward_terms(s, gate, goal, passed, hover, hover), jnp.array(False))
        inside = point_in_opening(gate.to_gate_frame(pos)[1:], gate)  # the env's test (at the sampled state)
        return r, box_gate_collision(pos, q, gate), inside

    return jax.jit(jax.vmap(one))


def sequence_return(config: EnvConfig, x_end: float, v: float, z_offset: float = 0.0, y_offset: float = 0.0,
                    gamma: float = GAMMA):  # fmt: skip
    """Discounted return of one scripted sequence and whether it failed (a collision, or a miss that ends the
    episode). ``y_offset``: fly that far to the side and turn back onto the axis between x = 0.4 m and the goal."""
    xs, vs = _profile(x_end, v, config.episode_steps, config.dt)
    xs, vs = xs[1:], vs[1:]  # R_k is evaluated on the state after step k
    n = len(xs)
    ys = y_offset * np.clip((config.goal_offset - xs) / (config.goal_offset - 0.4), 0.0, 1.0)
    pos = np.stack([xs, ys, np.full(n, GATE_Z + z_offset)], 1)
    vel = np.stack([vs, np.zeros(n), np.zeros(n)], 1)
    passed = np.maximum.accumulate(xs >= 0.0)
    r, hit, inside = (np.asarray(a, np.float64) for a in _batched_rewards(config)(jnp.asarray(pos, jnp.float32),
                                                                                   jnp.asarray(vel, jnp.float32),
                                                                                   jnp.asarray(passed)))  # fmt: skip
    fail = hit.astype(bool)
    if config.miss_terminates and passed.any():
        cross = int(np.argmax(passed))
        fail[cross] |= not bool(inside[cross])
    steps = n if not fail.any() else int(np.argmax(fail)) + 1  # terminated at the first collision or miss
    r = r[:steps]
    if fail.any():
        r[-1] -= config.w_collision
    return float(np.sum(gamma ** np.arange(steps) * r)), bool(fail.any())


def audit(config: EnvConfig = EnvConfig(), speeds=(1.0, 2.0, 4.0)) -> dict:
    """Returns {name: (discounted return, collided)} for the audit's sequences."""
    out = {}
    for v in speeds:
        out[f"clean_{v:g}"] = sequence_return(config, config.goal_offset, v)
        out[f"ram_{v:g}"] = sequence_return(config, config.goal_offset, v, z_offset=0.07)
        out[f"park_inside_{v:g}"] = sequence_return(config, -0.01, v)
        out[f"park_front_{v:g}"] = sequence_return(config, -0.25, v)
        out[f"around_{v:g}"] = sequence_return(config, config.goal_offset, v, y_offset=AROUND_Y)
    out["hover_start"] = sequence_return(config, START_X, 0.0)
    return out


def verdict(results: dict) -> tuple[bool, bool]:
    """(each clean_v beats every other sequence at speed v and hover_start, every ram_v and around_v below
    hover_start)."""
    hover = results["hover_start"][0]
    speeds = [k.split("_", 1)[1] for k in results if k.startswith("clean_")]
    others = ("ram", "park_inside", "park_front", "around")
    clean_ok = all(results[f"clean_{v}"][0] > max(max(results[f"{o}_{v}"][0] for o in others), hover) for v in speeds)
    failed = max(r for k, (r, _) in results.items() if k.startswith(("ram", "around")))
    return clean_ok, failed < hover


def collision_threshold(config: EnvConfig, speeds=(1.0, 2.0, 4.0)) -> float:
    """The smallest w_collision for which every ram sequence scores below hover_start (linear in w)."""
    import dataclasses

    hover = sequence_return(config, START_X, 0.0)[0]
    need = 0.0
    for v in speeds:
        r0, _ = sequence_return(dataclasses.replace(config, w_collision=0.0), config.goal_offset, v, z_offset=0.07)
        r1, _ = sequence_return(dataclasses.replace(config, w_collision=1.0), config.goal_offset, v, z_offset=0.07)
        need = max(need, (r0 - hover) / (r0 - r1))  # return falls by (r0 - r1) per unit of w
    return need


def main():
    import argparse

    ap = argparse.ArgumentParser(description="Reward audit of SPEC §6.")
    ap.add_argument("--margin", default="speed", choices=("speed", "paper"))
    ap.add_argument("--w-collision", type=float, default=None)
    a = ap.parse_args()
    cfg = EnvConfig(physics="jax", margin=a.margin)
    if a.w_collision is not None:
        cfg = EnvConfig(physics="jax", margin=a.margin, w_collision=a.w_collision)
    res = audit(cfg)
    print(f"reward audit: margin={cfg.margin}, w_collision={cfg.w_collision:g}, gamma={GAMMA}")
    print(f"{'sequence':<14}{'return':>12}  collided")
    for k, (r, c) in res.items():
        print(f"{k:<14}{r:>12.1f}  {c}")
    print(f"smallest w_collision with every ram below hover_start: {collision_threshold(cfg):.1f}")
    ok1, ok2 = verdict(res)
    print(f"clean beats all others: {ok1};  every ram and miss below hover_start: {ok2}")


if __name__ == "__main__":
    main()
