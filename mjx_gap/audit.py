"""Reward audit (SPEC §6): discounted returns of scripted state sequences from one start.

The sequences fly along the gate normal of a gate at (0, 0, 1.4) from 2 m in front, with a trapezoidal speed
profile (cruise speed v, reached within 1 m), hover action held:

- ``clean_v``: upright gate, level drone, through the opening's centre to the goal (1.5 m behind), then hover;
- ``ram_v``: the same approach 0.07 m high, so the box's top clips the top bar (the best-scoring touch: nearly
  full clearance margin right up to contact);
- ``clean45_v``: a gate rolled 45°, the drone rolled with it: clean;
- ``level45_v``: the same gate, the drone level: its corners cut the side bars (the ramming a GPU run learnt);
- ``park_inside_v``: stopping with the centroid 1 cm before the gate plane, hovering there;
- ``park_front_v``: stopping 0.25 m in front of the gate, hovering there;
- ``around_v``: 0.6 m to the side (clear of the frame), turning back onto the axis after the gate plane to end at
  the goal: it crosses the plane outside the opening (a miss);
- ``hover_start``: hover at the start.

A touch or miss ends the sequence (with the one-time penalty) only where the config ends episodes at them
(``collision_terminates``, ``miss_terminates``); otherwise it flies on to the goal and hovers. The default reward
must rank, at every cruise speed v, each clean pass above every other sequence at v and above ``hover_start``, and
the best clean pass above every touching or missing one at any speed (so the optimum is clean). Under the first
task (touches terminate) it must also put every failed sequence below ``hover_start``.
``python -m mjx_gap.audit`` prints the table.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.env import FIRST_TASK, EnvConfig, GapEnv, RewardConfig, make_env
from mjx_gap.geometry import Gate, box_gate_collision, point_in_opening
from mjx_gap.groups import replace
from mjx_gap.physics import QuadState

GAMMA = 0.99
START_X = -2.0
GATE_Z = 1.4
AROUND_Y = 0.6  # beside the frame: outer half width 0.34 m + the box's half diagonal in y 0.18 m < 0.6 m


def _profile(x_end: float, v: float, steps: int, dt: float):
    """(steps+1,) positions and velocities along x from START_X to x_end (trapezoidal speed profile; the
    acceleration max(4, v²/2) m/s² reaches the cruise speed within 1 m)."""
    accel = max(4.0, v * v / 2.0)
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
def _batched_rewards(config: EnvConfig, gate_roll: float, drone_roll: float):
    """Jitted (K,) rewards, collisions and in-opening flags of K states along the gate normal."""
    env = GapEnv(config)
    gate = Gate.rectangle(jnp.array([0.0, 0.0, GATE_Z]), gate_roll, 0.0)
    goal = jnp.array([config.goal_offset, 0.0, GATE_Z])
    hover = jnp.asarray(config.params.hover_action)
    q = qm.euler_quat(drone_roll, 0.0, 0.0)

    def one(pos, vel, passed):
        s = QuadState.at_rest(pos, q, config.params).replace(vel=vel)
        r = env.total_reward(env.reward_terms(s, gate, goal, passed, hover, hover), jnp.array(False))
        inside = point_in_opening(gate.to_gate_frame(pos)[1:], gate)  # the env's test (at the sampled state)
        return r, box_gate_collision(pos, q, gate), inside

    return jax.jit(jax.vmap(one))


def sequence_return(
    config: EnvConfig,
    x_end: float,
    v: float,
    z_offset: float = 0.0,
    y_offset: float = 0.0,
    gate_roll: float = 0.0,
    drone_roll: float = 0.0,
    gamma: float = GAMMA,
):
    """Discounted return of one scripted sequence and whether it touched the frame or missed the opening.
    ``y_offset``: fly that far to the side and turn back onto the axis between x = 0.4 m and the goal; rolls [rad]."""
    xs, vs = _profile(x_end, v, config.episode_steps, config.dt)
    xs, vs = xs[1:], vs[1:]  # R_k is evaluated on the state after step k
    n = len(xs)
    ys = y_offset * np.clip((config.goal_offset - xs) / (config.goal_offset - 0.4), 0.0, 1.0)
    pos = np.stack([xs, ys, np.full(n, GATE_Z + z_offset)], 1)
    vel = np.stack([vs, np.zeros(n), np.zeros(n)], 1)
    passed = np.maximum.accumulate(xs >= 0.0)
    fn = _batched_rewards(config, float(gate_roll), float(drone_roll))
    r, hit, inside = (
        np.asarray(a, np.float64)
        for a in fn(jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32), jnp.asarray(passed))
    )
    hit = hit.astype(bool)
    miss = np.zeros(n, bool)
    if passed.any():
        cross = int(np.argmax(passed))
        miss[cross] = not bool(inside[cross])
    ends = (hit & config.collision_terminates) | (miss & config.miss_terminates)
    r = r - config.reward.w_collision * (hit | (miss & config.miss_terminates))  # as the env charges it, step by step
    steps = n if not ends.any() else int(np.argmax(ends)) + 1
    return float(np.sum(gamma ** np.arange(steps) * r[:steps])), bool(hit.any() | miss.any())


ROLL45 = float(np.radians(45.0))
SPEEDS = (1.0, 2.0, 4.0, 8.0)
FAILING = ("ram", "level45", "around")


def audit(config: EnvConfig = EnvConfig(), speeds=SPEEDS) -> dict:
    """Returns {name: (discounted return, touched or missed)} for the audit's sequences."""
    out = {}
    end = config.goal_offset
    for v in speeds:
        out[f"clean_{v:g}"] = sequence_return(config, end, v)
        out[f"ram_{v:g}"] = sequence_return(config, end, v, z_offset=0.07)
        out[f"clean45_{v:g}"] = sequence_return(config, end, v, gate_roll=ROLL45, drone_roll=ROLL45)
        out[f"level45_{v:g}"] = sequence_return(config, end, v, gate_roll=ROLL45)
        out[f"park_inside_{v:g}"] = sequence_return(config, -0.01, v)
        out[f"park_front_{v:g}"] = sequence_return(config, -0.25, v)
        out[f"around_{v:g}"] = sequence_return(config, end, v, y_offset=AROUND_Y)
    out["hover_start"] = sequence_return(config, START_X, 0.0)
    return out


def _speeds(results: dict):
    return [k.split("_", 1)[1] for k in results if k.startswith("clean_")]


def _pairs(results: dict):
    """(a, b) name pairs of the per-speed part of the verdict: clean pass a must beat b."""
    others = FAILING + ("park_inside", "park_front")
    return [
        (a, b)
        for v in _speeds(results)
        for a in (f"clean_{v}", f"clean45_{v}")
        for b in [f"{o}_{v}" for o in others] + ["hover_start"]
    ]


def verdict(results: dict, terminating: bool = False) -> tuple[bool, bool]:
    """(at every speed v each clean pass beats every other sequence at v and hover_start; the best clean pass beats
    every touching or missing sequence at any speed, and, with ``terminating`` (a touch ends the episode, the first
    task), so does hover_start)."""
    per_speed = all(results[a][0] > results[b][0] for a, b in _pairs(results))
    best_clean = max(r for k, (r, _) in results.items() if k.startswith("clean"))
    failed = [r for k, (r, bad) in results.items() if k.startswith(FAILING) and bad]
    below_hover = not terminating or max(failed) < results["hover_start"][0]
    return per_speed, best_clean > max(failed) and below_hover


def _threshold(lo: dict, hi: dict, a: str, b: str) -> float:
    """The smallest w >= 0 with R_a(w) > R_b(w), returns linear in w (R(0) = lo, R(1) = hi); inf if none."""
    gap = lo[b][0] - lo[a][0]
    slope = (hi[a][0] - lo[a][0]) - (hi[b][0] - lo[b][0])
    if gap < 0 and slope >= 0:
        return 0.0
    return gap / slope if slope > 0 else float("inf")


def clear_threshold(config: EnvConfig, speeds=SPEEDS) -> float:
    """The smallest ``w_clear`` for which the audit's verdict (without its first-task part) holds; inf if none."""
    lo = audit(replace(config, w_clear=0.0), speeds)
    hi = audit(replace(config, w_clear=1.0), speeds)
    need = max(_threshold(lo, hi, a, b) for a, b in _pairs(lo))
    cleans = [k for k in lo if k.startswith("clean")]
    for b in (k for k in lo if k.startswith(FAILING) and lo[k][1]):
        need = max(need, min(_threshold(lo, hi, a, b) for a in cleans))
    return need


def main():
    import argparse

    ap = argparse.ArgumentParser(description="Reward audit of SPEC §6.")
    ap.add_argument("--margin", default="speed", choices=("speed", "paper"))
    ap.add_argument("--w-hover", type=float, default=RewardConfig.w_hover)
    ap.add_argument("--w-clear", type=float, default=RewardConfig.w_clear)
    ap.add_argument("--first-task", action="store_true", help="SPEC's first task (env.FIRST_TASK; --w-clear ignored)")
    ap.add_argument("--w-collision", type=float, default=None, help="override the collision penalty")
    a = ap.parse_args()
    cfg = make_env(physics="jax", margin=a.margin, w_hover=a.w_hover, w_clear=a.w_clear)
    if a.first_task:
        cfg = replace(cfg, **FIRST_TASK)
    if a.w_collision is not None:
        cfg = replace(cfg, w_collision=a.w_collision)
    res = audit(cfg)
    print(
        f"reward audit: margin={cfg.reward.margin}, w_hover={cfg.reward.w_hover:g}, w_clear={cfg.reward.w_clear:g}, "
        f"w_collision={cfg.reward.w_collision:g}, collisions end episodes: {cfg.collision_terminates}, gamma={GAMMA}"
    )
    print(f"{'sequence':<16}{'return':>12}  touched or missed")
    for k, (r, c) in res.items():
        print(f"{k:<16}{r:>12.1f}  {c}")
    print(f"smallest w_clear for the verdict: {clear_threshold(cfg):.1f}")
    ok1, ok2 = verdict(res, terminating=cfg.collision_terminates)
    print(f"clean beats all others at each speed: {ok1};  the best clean pass beats every touch and miss: {ok2}")


if __name__ == "__main__":
    main()
