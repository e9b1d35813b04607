"""Is a rolled gate passable at all with this plant? Open-loop trajectory optimisation, then an MJX replay.

    python -m mjx_gap.tools.feasibility [--roll-deg 0 10 ... 90] [--iters 300] [--init chain hover [expert]]
        [--physics mjx|jax] [--plant nominal|revised] [--out FILE.json]
    python -m mjx_gap.tools.feasibility --starts 24 --plans SWEEP.json [--seed 0] [--out FILE.json]
    python -m mjx_gap.tools.feasibility --fly-expert [--expert pretrained/expert_first] [--out FILE.json]

For each gate roll: a fixed start (2 m in front of the gate centre on its axis, level, at rest, hover thrust; gate
centre at 1.4 m, no yaw: the middle of SPEC §5's reset distribution) and an open-loop plan of ``--steps`` control
steps (1.5 s by default; piecewise-linear between knots every ``--knot`` steps) optimised with Adam by
back-propagation through the **pure-JAX full model** (inner loop and every physics substep, backend "jax") against a
smooth cost: the signed OBB-frame separation at every physics pose (`geometry.box_gate_separation`, kept above
1.5 cm), the centroid on the gate axis and the drone's z axis on the gate's near the gate plane, the goal and a low
speed over the last 0.5 s, the floor, and action smoothness. Rolls are solved in ascending order and "chain"
starts from the previous roll's best plan (a homotopy in the gate roll); "hover" starts from hover thrust with a
short forward pitch; "expert" from the committed expert's closed-loop actions at that gate.

The best plan is **replayed in `GapEnv` with ``--physics`` (MJX by default: contacts)**. "Feasible" means that replay
crosses cleanly (through the opening, no contact at any physics step), is not terminated, and ends within SPEC's
0.3 m of the goal. This is a crossing test, not SPEC's success (which also holds the goal for the last 1 s of a 5 s
episode, a hover task the expert already masters). A feasible plan proves the gate passable from that start; an
infeasible one is only evidence (a local optimum of a non-convex problem).

``--starts N --plans SWEEP.json`` plans instead from N starts drawn from SPEC §5's reset distribution (2 s plans by
default), each started from the sweep's plan for the nearest |roll| (mirrored for a negative roll), and reports
the feasible fraction: an estimate of how much of the train suite can be crossed at all.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap import math as qm
from mjx_gap.env import EnvConfig, GapEnv, full_distribution, roll_error
from mjx_gap.geometry import Gate, box_gate_separation
from mjx_gap.physics import QuadState, full_step_poses
from mjx_gap.plant import PlantParams

GATE_Z = 1.4
W_FRAME = 1e4  # weight of the frame-separation penalty at the end of the continuation
START_DISTANCE = 2.0


def nominal_problem(roll: float, env_cfg: EnvConfig):
    """(gate, start QuadState, goal (3,)) of the nominal start for a gate rolled by ``roll`` [rad]."""
    center = jnp.array([0.0, 0.0, GATE_Z])
    gate = Gate.rectangle(center, roll, 0.0)
    start = QuadState.at_rest(
        center + jnp.array([-START_DISTANCE, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0, 0.0]), env_cfg.params
    )
    goal = center + jnp.array([env_cfg.goal_offset, 0.0, 0.0])
    return gate, start, goal


def knots_to_actions(z, steps: int, knot: int):
    """Pre-tanh knots z (K, 4) -> actions (steps, 4) in (-1, 1), linear between knots every ``knot`` steps."""
    t = jnp.arange(steps) / knot
    i = jnp.clip(jnp.floor(t).astype(jnp.int32), 0, z.shape[0] - 2)
    w = jnp.clip(t - i, 0.0, 1.0)[:, None]
    return jnp.tanh((1 - w) * z[i] + w * z[i + 1])


def actions_to_knots(actions, knot: int):
    """Inverse of ``knots_to_actions`` at the knots (sampled every ``knot`` steps), for a warm start."""
    a = jnp.clip(actions[::knot], -0.995, 0.995)
    a = jnp.concatenate([a, a[-1:]], 0)
    return jnp.arctanh(a)


def rollout_poses(params: PlantParams, start: QuadState, actions, gate: Gate):
    """Pure-JAX full model: (pos (S, N+1, 3), quat (S, N+1, 4), vel (S, 3)) over the action sequence (S, 4)."""

    def body(s, a):
        s, pos, quat = full_step_poses(params, s, a, gate, backend="jax")
        return s, (pos, quat, s.vel)

    _, (pos, quat, vel) = jax.lax.scan(body, start, actions)
    return pos, quat, vel


def cost(
    z,
    params,
    start,
    gate,
    goal,
    steps,
    knot,
    hold_from,
    margin=0.015,
    max_speed=0.0,
    w_frame=W_FRAME,
    w_roll=100.0,
    w_yaw_rate=0.0,
):
    """Smooth surrogate of SPEC §5's success for one open-loop plan (see the module docstring). Returns (cost, aux).
    ``w_yaw_rate`` > 0 adds w · Σ u₃² (the yaw-rate command): nothing else in the cost depends on the heading, so
    without it plans are free to spin the drone about its z axis."""
    a = knots_to_actions(z, steps, knot)
    pos, quat, vel = rollout_poses(params, start, a, gate)
    p = pos.reshape(-1, 3)
    q = quat.reshape(-1, 4)
    sep = jax.vmap(lambda pp, qq: box_gate_separation(pp, qq, gate))(p, q)
    pg = gate.to_gate_frame(p)
    near = jnp.exp(-((pg[:, 0] / 0.15) ** 2))
    z_g = jax.vmap(lambda qq: gate.rot().T @ qm.quat_to_rot(qq)[:, 2])(q)
    c_frame = w_frame * jnp.sum(jax.nn.relu(margin - sep) ** 2)
    c_axis = 1000.0 * jnp.sum(near * jnp.sum(pg[:, 1:] ** 2, -1)) / p.shape[1]
    c_roll = w_roll * jnp.sum(near * jnp.sum(z_g[:, :2] ** 2, -1)) / p.shape[1]
    end = pos[:, -1]
    d_goal = jnp.linalg.norm(end - goal, axis=-1)
    k = jnp.arange(steps)
    ramp = jnp.clip((k - hold_from / 2) / (hold_from / 2), 0.0, 1.0)
    c_goal = jnp.sum(ramp * (d_goal**2 + 0.1 * jnp.sum(vel**2, -1))) / 10.0
    c_floor = 1e3 * jnp.sum(jax.nn.relu(0.3 - p[:, 2]) ** 2)
    c_smooth = 0.1 * jnp.sum((a[1:] - a[:-1]) ** 2)
    c_speed = 1e3 * jnp.sum(jax.nn.relu(jnp.linalg.norm(vel, axis=-1) - max_speed) ** 2) if max_speed > 0 else 0.0
    c_yaw = w_yaw_rate * jnp.sum(a[:, 3] ** 2)
    total = c_frame + c_axis + c_roll + c_goal + c_floor + c_smooth + c_speed + c_yaw
    aux = dict(
        frame=c_frame, axis=c_axis, roll=c_roll, goal=c_goal, floor=c_floor, min_sep=jnp.min(sep), d_goal_end=d_goal[-1]
    )
    return total, aux


@functools.partial(jax.jit, static_argnames=("params", "steps", "knot", "hold_from", "max_speed"))
def _cost_grad(z, w_frame, *, params, start, gate, goal, steps, knot, hold_from, max_speed):
    return jax.value_and_grad(cost, has_aux=True)(
        z, params, start, gate, goal, steps, knot, hold_from, 0.015, max_speed, w_frame
    )


def optimise(
    z0, params, start, gate, goal, steps=150, knot=5, iters=600, lr=0.03, hold_from=100, log=None, max_speed=0.0
):
    """Adam on the knots, the frame penalty's weight growing geometrically from 1 % of ``W_FRAME`` to all of it
    (a continuation: early on the plan may graze the frame while it finds the opening and the roll). Returns
    (final knots, or the last finite ones if the cost ever turned non-finite; history of (iteration, cost, aux))."""
    opt = optax.chain(optax.clip_by_global_norm(10.0), optax.adam(optax.cosine_decay_schedule(lr, iters, 0.05)))
    vg = functools.partial(_cost_grad, params=params, steps=steps, knot=knot, hold_from=hold_from, max_speed=max_speed)
    vg = functools.partial(vg, start=start, gate=gate, goal=goal)

    @jax.jit
    def update(z, s, g):
        u, s = opt.update(g, s, z)
        return optax.apply_updates(z, u), s

    z, s = z0, opt.init(z0)
    last, hist = z0, []
    for i in range(iters):
        (c, aux), g = vg(z, W_FRAME * (1e-2 ** (1 - i / max(iters - 1, 1))))
        c = float(c)
        if not np.isfinite(c):
            break
        last = z
        if i % 50 == 0 or i == iters - 1:
            hist.append((i, c, {k: float(v) for k, v in aux.items()}))
            if log:
                log(i, c, aux)
        z, s = update(z, s, g)
    (c, _), _ = vg(z, W_FRAME)
    return (z if np.isfinite(float(c)) else last), hist


def optimise_batch(
    z0,
    params,
    starts,
    gates,
    goals,
    steps=200,
    knot=5,
    iters=300,
    lr=0.03,
    hold_from=150,
    log=None,
    max_speed=0.0,
    w_yaw_rate=0.0,
):
    """``optimise`` for a batch of problems at once (leading axis B of ``z0`` (B, K, 4) and of the stacked ``starts``,
    ``gates`` and ``goals``), vmapped: the same Adam and continuation per plan. A plan whose cost or gradient turns
    non-finite is frozen from then on (the knots of that step, whose cost is not finite, are kept and flagged).
    ``log(i, cost (B,), aux)`` every 50 iterations. Returns (knots (B, K, 4), finite (B,) bool)."""
    opt = optax.chain(optax.clip_by_global_norm(10.0), optax.adam(optax.cosine_decay_schedule(lr, iters, 0.05)))

    def one(z, w, st, g, go):
        return jax.value_and_grad(cost, has_aux=True)(
            z, params, st, g, go, steps, knot, hold_from, 0.015, max_speed, w, 100.0, w_yaw_rate
        )

    vg = jax.jit(jax.vmap(one, in_axes=(0, None, 0, 0, 0)))

    @jax.jit
    def update(z, s, g, ok):
        u, s2 = jax.vmap(opt.update)(g, s, z)
        z2 = jax.vmap(optax.apply_updates)(z, u)
        keep = lambda new, old: jnp.where(ok.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
        return keep(z2, z), jax.tree.map(keep, s2, s)

    def finite(c, g):
        return jnp.isfinite(c) & jnp.all(jnp.isfinite(g), axis=(1, 2))

    z, s = z0, jax.vmap(opt.init)(z0)
    alive = jnp.ones(z0.shape[0], bool)
    for i in range(iters):
        (c, aux), g = vg(z, W_FRAME * (1e-2 ** (1 - i / max(iters - 1, 1))), starts, gates, goals)
        alive = alive & finite(c, g)  # a plan dead here keeps the knots of its last finite step
        if log and (i % 50 == 0 or i == iters - 1):
            log(i, c, aux)
        z, s = update(z, s, g, alive)
    (c, _), g = vg(z, W_FRAME, starts, gates, goals)
    return z, alive & finite(c, g)


def _start_state(env: GapEnv, gate, start, goal):
    s0 = env.reset(jax.random.PRNGKey(0))
    s0 = s0.replace(
        quad=start,
        gate=gate,
        goal=goal,
        passed=jnp.array(False),
        clean_cross=jnp.array(False),
        prev_action=jnp.asarray(env.config.params.hover_action),
    )
    return s0.replace(obs=env.observe(s0, s0.key))


def _frozen_step(env: GapEnv, s, a):
    """``env.step``, except that a world already done stays as it was."""
    return jax.tree.map(lambda x, y: jnp.where(s.done, x, y), s, env.step(s, a))


@functools.lru_cache(maxsize=4)
def _replay_runner(env_cfg: EnvConfig):
    env = GapEnv(env_cfg)

    @jax.jit
    def run(actions, gate, start, goal):
        def body(s, a):
            nxt = _frozen_step(env, s, a)
            return nxt, (nxt.quad.pos, nxt.metrics["speed"])

        return jax.lax.scan(body, _start_state(env, gate, start, goal), actions)

    return run


def _outcome(final, pos, speed, goal) -> dict:
    m = jax.device_get(final.metrics)
    return dict(
        success=bool(m["success"]),
        clean=bool(m["clean"]),
        traversed=bool(m["traversed"]),
        collision=bool(m["collision"]),
        floor=bool(m["crashed_floor"]),
        out_of_bounds=bool(m["out_of_bounds"]),
        missed=bool(m["missed"]),
        steps=int(final.step),
        roll_error_at_gate_deg=float(np.degrees(m["roll_error_at_gate"])),
        pass_step=int(m["pass_step"]),
        max_speed=float(np.max(speed)),
        d_goal_end=float(np.linalg.norm(np.asarray(final.quad.pos) - np.asarray(goal))),
        min_altitude=float(np.min(np.asarray(pos)[:, 2])),
    )


def replay(actions, roll: float, env_cfg: EnvConfig):
    """Open-loop replay of actions (S, 4) in ``GapEnv`` (its physics, contacts included) from the nominal start.
    Returns the episode's outcome so far (SPEC §5's flags; ``success`` needs the full 500-step episode)."""
    return replay_problem(actions, *nominal_problem(roll, env_cfg), env_cfg)


def replay_problem(actions, gate: Gate, start: QuadState, goal, env_cfg: EnvConfig):
    """``replay`` from any (gate, start, goal), e.g. one drawn by ``sample_problems``."""
    final, (pos, speed) = _replay_runner(env_cfg)(jnp.asarray(actions, jnp.float32), gate, start, goal)
    return _outcome(final, pos, speed, goal)


def fly(run_dir: str, roll: float, env_cfg: EnvConfig, steps: int = 150):
    """A checkpoint's own closed-loop flight from the nominal start for ``steps`` control steps; ``replay``'s
    outcome dict. (Open-loop replays of its actions sampled at the knots are a different flight.)"""
    return _flight_outcome(trace(roll, env_cfg, run_dir=run_dir, steps=steps, with_state=True), roll, env_cfg)


def _flight_outcome(t: dict, roll: float, env_cfg: EnvConfig) -> dict:
    """``replay``'s outcome dict from a ``trace(..., with_state=True)`` record."""
    return _outcome(t["final"], t["pos"], t["speed"], nominal_problem(roll, env_cfg)[2])


def trace(
    roll: float,
    env_cfg: EnvConfig,
    actions=None,
    run_dir: str | None = None,
    steps: int = 150,
    with_state: bool = False,
) -> dict:
    """Per-step record (numpy arrays over the control steps) of a plan's open-loop replay (``actions`` (S, 4)) or of
    a checkpoint's closed-loop flight (``run_dir``) from the nominal start, frozen after termination: gate-frame
    position ``p_gate`` (S, 3), roll error about the gate normal ``roll_error_deg`` (gate minus drone), altitude
    ``z``, ``speed``, the action (S, 4) and ``done``; with ``with_state`` also world ``pos`` (S, 3) and the ``final``
    env State."""
    if (actions is None) == (run_dir is None):
        raise ValueError("give exactly one of actions or run_dir")
    env = GapEnv(env_cfg)
    gate, start, goal = nominal_problem(roll, env_cfg)
    s0 = _start_state(env, gate, start, goal)
    if run_dir is not None:
        from mjx_gap.policy import load_policy, make_policy

        cfg, actor, stats, _, _ = load_policy(run_dir)
        pol = make_policy(cfg, actor, stats)
        act = lambda s, h, a: pol.step(s.obs, h)  # noqa: E731
        h0, xs = jnp.zeros((pol.carry_dim,)), jnp.zeros((steps, 4))
    else:
        act = lambda s, h, a: (a, h)  # noqa: E731
        h0, xs = jnp.zeros((0,)), jnp.asarray(actions, jnp.float32)
        steps = xs.shape[0]

    def body(carry, a_plan):
        s, h = carry
        a, h = act(s, h, a_plan)
        nxt = _frozen_step(env, s, a)
        rec = dict(
            p_gate=gate.to_gate_frame(nxt.quad.pos),
            roll_error_deg=jnp.degrees(roll_error(gate, nxt.quad.quat)),
            z=nxt.quad.pos[2],
            speed=nxt.metrics["speed"],
            action=a,
            done=nxt.done,
            pos=nxt.quad.pos,
        )
        return (nxt, h), rec

    (final, _), rec = jax.jit(lambda s, x: jax.lax.scan(body, (s, h0), x))(s0, xs)
    rec = jax.tree.map(np.asarray, rec)
    if with_state:
        return dict(rec, final=final)
    rec.pop("pos")
    return rec


def hover_knots(params: PlantParams, steps: int, knot: int):
    """Hover thrust and a short forward pitch command (so the plan starts moving), as pre-tanh knots."""
    z0 = jnp.tile(jnp.arctanh(jnp.asarray(params.hover_action))[None], (steps // knot + 1, 1))
    return z0.at[: max(1, 20 // knot), 2].set(0.15)


def passed_cleanly(out: dict, max_speed: float = 0.0) -> bool:
    """The plan's outcome counts as a feasible crossing: clean traversal, no termination, ends within SPEC's 0.3 m
    (and, with ``max_speed`` > 0, never faster than that)."""
    ok = bool(crossed_cleanly(out["clean"], out["collision"], out["floor"], out["out_of_bounds"], out["d_goal_end"]))
    return ok and (max_speed <= 0 or out["max_speed"] <= max_speed + 0.05)


def crossed_cleanly(clean, collision, floor, out_of_bounds, d_goal_end):
    """``passed_cleanly`` without the speed limit, elementwise over numpy arrays (or on scalars)."""
    return np.asarray(clean) & ~(np.asarray(collision) | floor | out_of_bounds) & (np.asarray(d_goal_end) < 0.3)


def solve(
    rolls_deg,
    env_cfg: EnvConfig,
    steps=150,
    knot=5,
    iters=300,
    lr=0.03,
    inits=("chain", "hover"),
    expert=None,
    log=print,
    max_speed=0.0,
):
    """For every roll (ascending), optimise from each init and keep the best plan; "chain" starts from the best plan
    of the previous roll in the list (a homotopy in the gate roll), "hover" from ``hover_knots``, "expert" from the
    expert's closed-loop actions. ``max_speed`` > 0 adds a penalty on speeds above it [m/s] and requires the replay
    to stay under it (within 0.05 m/s). Returns one result dict per roll."""
    params = env_cfg.params
    results, prev = [], None
    for roll_deg in sorted(rolls_deg):
        roll = math.radians(roll_deg)
        gate, start, goal = nominal_problem(roll, env_cfg)
        tries = []
        # the expert's own flight from this start, flown once: its actions start the "expert" init, its outcome is
        # recorded beside the plans
        flight = trace(roll, env_cfg, run_dir=expert, steps=steps, with_state=True) if "expert" in inits else None
        for init in inits:
            if init == "chain" and prev is None:
                continue
            t0 = time.time()
            if init == "chain":
                z0 = prev
            elif init == "hover":
                z0 = hover_knots(params, steps, knot)
            else:
                z0 = actions_to_knots(jnp.asarray(flight["action"]), knot)
            before = replay(knots_to_actions(z0, steps, knot), roll, env_cfg)
            z, hist = optimise(z0, params, start, gate, goal, steps, knot, iters, lr, steps - 50, max_speed=max_speed)
            c, aux = cost(z, params, start, gate, goal, steps, knot, steps - 50, max_speed=max_speed)
            out = replay(knots_to_actions(z, steps, knot), roll, env_cfg)
            ok = passed_cleanly(out, max_speed)
            tries.append(
                dict(
                    init=init,
                    z=z,
                    cost=float(c),
                    feasible=ok,
                    before=before,
                    after=out,
                    min_separation_m=float(aux["min_sep"]),
                    seconds=time.time() - t0,
                    history=hist,
                )
            )
        best = min(tries, key=lambda t: (not t["feasible"], t["cost"]))
        flown = _flight_outcome(flight, roll, env_cfg) if flight is not None else None
        prev = best["z"]
        o = best["after"]
        log(
            f"{roll_deg:5.0f} {best['init']:>6} | {'yes' if best['feasible'] else 'no':>8} {o['clean']!s:>5} "
            f"{o['collision']!s:>5} {o['roll_error_at_gate_deg']:8.1f} {o['max_speed']:5.2f} {o['min_altitude']:5.2f} "
            f"{o['d_goal_end']:6.2f} | {best['min_separation_m']:7.3f} {sum(t['seconds'] for t in tries):5.0f}"
        )
        results.append(
            dict(
                roll_deg=roll_deg,
                best_init=best["init"],
                feasible=best["feasible"],
                expert_flight=flown,
                actions=np.asarray(knots_to_actions(best["z"], steps, knot)).round(5).tolist(),
                tries=[{k: v for k, v in t.items() if k != "z"} for t in tries],
            )
        )
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--roll-deg", type=float, nargs="+", default=[0, 10, 20, 30, 40, 50, 60, 70, 80, 90])
    ap.add_argument("--iters", type=int, default=300, help="Adam iterations per roll and init")
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--steps", type=int, default=None, help="plan length in control steps, 100 per second (150)")
    ap.add_argument("--knot", type=int, default=5, help="control steps between knots")
    ap.add_argument("--init", nargs="+", choices=("chain", "hover", "expert"), default=["chain", "hover"])
    ap.add_argument("--expert", default="pretrained/expert_first", help="run directory for --init expert")
    ap.add_argument("--physics", choices=("mjx", "jax"), default="mjx", help="physics of the replay check")
    ap.add_argument("--max-speed", type=float, default=0.0, help="speed limit of the plans [m/s] (0: none)")
    ap.add_argument("--plant", choices=("nominal", "revised"), default="nominal", help="SPEC §4.1 parameter set")
    ap.add_argument("--out", default=None, help="write the results (with the best plans' actions) as JSON here")
    ap.add_argument(
        "--starts",
        type=int,
        default=0,
        help="plan from this many starts of SPEC's distribution instead (needs --plans; --steps defaults to 200)",
    )
    ap.add_argument("--plans", default=None, help="JSON of a nominal sweep (--out of a run without --starts)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the --starts draw")
    ap.add_argument(
        "--tries", type=int, default=3, help="--starts: nominal plans tried per start (nearest |roll| first)"
    )
    ap.add_argument(
        "--fly-expert",
        action="store_true",
        help="no optimisation: fly --expert closed-loop from each nominal start and report the outcomes",
    )
    a = ap.parse_args(argv)
    if a.steps is None:
        a.steps = 200 if a.starts else 150
    if a.starts and not (a.plans and os.path.exists(a.plans)):
        ap.error(f"--starts needs --plans, the JSON of a nominal sweep (got {a.plans!r})")
    if a.steps % a.knot or a.steps <= 50:
        ap.error(f"--steps ({a.steps}) must be a multiple of --knot ({a.knot}) and more than 50")
    if ("expert" in a.init or a.fly_expert) and not os.path.exists(os.path.join(a.expert, "policy.msgpack")):
        ap.error(f"--init expert / --fly-expert need an expert checkpoint: no policy.msgpack in {a.expert!r}")
    if a.out and not os.path.isdir(os.path.dirname(os.path.abspath(a.out))):
        ap.error(f"--out: folder {os.path.dirname(os.path.abspath(a.out))!r} does not exist")
    params = PlantParams.revised() if a.plant == "revised" else PlantParams.nominal()
    env_cfg = full_distribution(EnvConfig(physics=a.physics, params=params))
    if a.fly_expert:
        return _fly_table(a, env_cfg)
    if a.starts:
        return _starts_table(a, env_cfg)
    print(
        f"open-loop plans of {a.steps} steps, {a.iters} Adam iterations per init ({', '.join(a.init)}), "
        f"replayed with {a.physics} physics, {a.plant} plant"
        + (f", speed <= {a.max_speed} m/s" if a.max_speed > 0 else "")
    )
    print(
        f"{'roll':>5} {'init':>6} | {'feasible':>8} {'clean':>5} {'coll.':>5} {'roll err':>8} {'v max':>5} "
        f"{'z min':>5} {'d_goal':>6} | {'min sep':>7} {'s':>5}"
    )
    results = solve(a.roll_deg, env_cfg, a.steps, a.knot, a.iters, a.lr, tuple(a.init), a.expert, max_speed=a.max_speed)
    if a.out:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            meta = dict(
                physics=a.physics,
                plant=a.plant,
                max_speed=a.max_speed,
                iters=a.iters,
                steps=a.steps,
                knot=a.knot,
                lr=a.lr,
                inits=a.init,
                start_distance_m=START_DISTANCE,
                gate_z_m=GATE_Z,
            )
            json.dump(dict(meta, results=results), f)
        os.replace(tmp, a.out)
        print(f"wrote {a.out}")
    return 0


def sample_problem_batch(env_cfg: EnvConfig, key, n: int):
    """(gates, starts, goals) of n resets drawn from SPEC §5's reset distribution (``env_cfg``'s reset fields),
    stacked along a leading axis n."""
    st = jax.vmap(GapEnv(env_cfg).reset)(jax.random.split(key, n))
    return st.gate, st.quad, st.goal


def sample_problems(env_cfg: EnvConfig, key, n: int):
    """n (gate, start QuadState, goal) drawn from SPEC §5's reset distribution (``env_cfg``'s reset fields)."""
    gates, starts, goals = sample_problem_batch(env_cfg, key, n)
    take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    return [(take(gates, i), take(starts, i), goals[i]) for i in range(n)]


MIRROR = np.array([1.0, -1.0, 1.0, -1.0])
"""Reflecting the task through the gate's x-z plane (gate roll φ -> −φ) flips the roll- and yaw-rate commands."""


def solve_starts(
    env_cfg: EnvConfig, key, n: int, nominal_results, steps=200, knot=5, iters=300, lr=0.03, log=print, tries: int = 3
):
    """Plans from n starts of SPEC's distribution, each started from the nominal plan (``solve``'s results) of the
    nearest |roll| (mirrored for a negative roll, padded with its last action to ``steps``) and replayed from its own
    start; if that plan is infeasible, from the next nearest, up to ``tries`` plans. Returns one dict per start: gate
    roll and yaw, start distance, attempts, feasibility and the last replay's outcome."""
    plans = {float(r["roll_deg"]): np.asarray(r["actions"], np.float32) for r in nominal_results}
    if not plans:
        raise ValueError("no nominal plans to start from")
    out = []
    for i, (gate, start, goal) in enumerate(sample_problems(env_cfg, key, n)):
        t0 = time.time()
        roll = float(np.degrees(qm.roll_pitch(gate.quat)[0]))
        yaw = float(np.degrees(np.arctan2(gate.rot()[1, 0], gate.rot()[0, 0])))
        attempts = 0
        for near in sorted(plans, key=lambda r: abs(r - abs(roll)))[:tries]:
            attempts += 1
            a0 = plans[near] * (MIRROR if roll < 0 else 1.0)
            a0 = np.concatenate([a0, np.repeat(a0[-1:], max(0, steps - len(a0)), 0)])[:steps]
            z, _ = optimise(
                actions_to_knots(jnp.asarray(a0), knot),
                env_cfg.params,
                start,
                gate,
                goal,
                steps,
                knot,
                iters,
                lr,
                steps - 50,
            )
            o = replay_problem(knots_to_actions(z, steps, knot), gate, start, goal, env_cfg)
            if passed_cleanly(o):
                break
        dist = float(-gate.to_gate_frame(start.pos)[0])
        row = dict(
            start=i,
            gate_roll_deg=roll,
            gate_yaw_deg=yaw,
            start_distance_m=dist,
            init_roll_deg=near,
            attempts=attempts,
            feasible=passed_cleanly(o),
            seconds=time.time() - t0,
            after=o,
        )
        out.append(row)
        log(
            f"{i:4d} {roll:+6.1f} {yaw:+6.1f} {dist:5.2f} | {'yes' if row['feasible'] else 'no':>8} {o['clean']!s:>5} "
            f"{o['collision']!s:>5} {o['max_speed']:5.2f} {o['d_goal_end']:6.2f} {attempts:3d} {row['seconds']:5.0f}"
        )
    return out


def _fly_table(a, env_cfg: EnvConfig) -> int:
    print(f"{a.expert} closed loop from the nominal starts, {a.steps} steps, {a.physics} physics, {a.plant} plant")
    print(
        f"{'roll':>5} | {'clean':>5} {'coll.':>5} {'missed':>6} {'roll err':>8} {'v max':>5} {'z min':>5} {'d_goal':>6}"
    )
    rows = []
    for roll_deg in sorted(a.roll_deg):
        o = fly(a.expert, math.radians(roll_deg), env_cfg, a.steps)
        rows.append(dict(roll_deg=roll_deg, **o))
        print(
            f"{roll_deg:5.0f} | {o['clean']!s:>5} {o['collision']!s:>5} {o['missed']!s:>6} "
            f"{o['roll_error_at_gate_deg']:8.1f} {o['max_speed']:5.2f} {o['min_altitude']:5.2f} {o['d_goal_end']:6.2f}"
        )
    if a.out:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            meta = dict(expert=a.expert, physics=a.physics, plant=a.plant, steps=a.steps)
            json.dump(dict(meta, flights=rows), f, indent=1)
        os.replace(tmp, a.out)
        print(f"wrote {a.out}")
    return 0


def _starts_table(a, env_cfg: EnvConfig) -> int:
    with open(a.plans) as f:
        nominal = json.load(f)["results"]
    print(
        f"plans from {a.starts} starts of SPEC's distribution (seed {a.seed}), {a.steps} steps, {a.iters} iterations, "
        f"started from {a.plans}, replayed with {a.physics} physics, {a.plant} plant"
    )
    print(
        f"{'start':>5} {'roll':>6} {'yaw':>6} {'dist':>5} | {'feasible':>8} {'clean':>5} {'coll.':>5} {'v max':>5} "
        f"{'d_goal':>6} {'try':>3} {'s':>5}"
    )
    rows = solve_starts(
        env_cfg, jax.random.PRNGKey(a.seed), a.starts, nominal, a.steps, a.knot, a.iters, a.lr, tries=a.tries
    )
    ok = np.array([r["feasible"] for r in rows])
    roll = np.abs([r["gate_roll_deg"] for r in rows])
    print(f"feasible: {ok.sum()}/{len(ok)} = {ok.mean():.3f}")
    for lo, hi in ((0, 30), (30, 60), (60, 90.001)):
        sel = (roll >= lo) & (roll < hi)
        if sel.any():
            print(f"  |roll| {lo:.0f}-{min(hi, 90):.0f}°: {ok[sel].sum()}/{sel.sum()}")
    if a.out:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            meta = dict(
                physics=a.physics,
                plant=a.plant,
                seed=a.seed,
                starts=a.starts,
                steps=a.steps,
                iters=a.iters,
                tries=a.tries,
                plans=a.plans,
                feasible=float(ok.mean()),
            )
            json.dump(dict(meta, results=rows), f, indent=1)
        os.replace(tmp, a.out)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
