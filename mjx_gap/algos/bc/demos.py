"""Demonstrations: open-loop plans from many starts, optimised at once, replayed in ``GapEnv`` and recorded.

A plan is ``tools.feasibility``'s (knots every ``knot`` steps, Adam through the pure-JAX full model), here for a
batch of starts drawn from SPEC §5's reset distribution, each started from the nominal sweep's plan for the nearest
|gate roll| (mirrored for a negative roll). Every plan is then replayed in ``GapEnv`` with the configured physics
(MJX by default: contacts) and recorded step by step: the privileged observation the actor would have seen, the
action and whether the world was still running. Only plans whose replay passes cleanly (``passed_cleanly``) count
as demonstrations.

Shapes: B starts, S control steps, K = S / knot + 1 knots.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.env import EnvConfig, GapEnv
from mjx_gap.tools.feasibility import (
    MIRROR,
    _frozen_step,
    _start_state,
    actions_to_knots,
    crossed_cleanly,
    knots_to_actions,
    optimise_batch,
    sample_problem_batch,
)

W_YAW_RATE = 1.0
"""Weight of the plans' yaw-rate penalty (``feasibility.cost``'s ``w_yaw_rate``) for demonstrations: without it the
plans spin the drone about z at will (most of them end beyond half a turn), headings the clone cannot predict from
the state."""


def nominal_plans(results) -> tuple[np.ndarray, np.ndarray]:
    """(rolls [deg] (R,), actions (R, S0, 4)) of a nominal sweep's results (``feasibility --out`` JSON's
    ``results``), feasible plans only."""
    keep = [r for r in results if r.get("feasible", True)]
    if not keep:
        raise ValueError("the sweep has no feasible plan to start from")
    return np.array([r["roll_deg"] for r in keep], float), np.array([r["actions"] for r in keep], np.float32)


def initial_actions(rolls_deg, plan_rolls, plan_actions, steps: int) -> np.ndarray:
    """Initial actions (B, steps, 4): for each gate roll (B,) [deg] the plan of the nearest |roll| among
    ``plan_rolls`` (R,), mirrored for a negative roll and padded with its last action (or cut) to ``steps``."""
    rolls_deg = np.asarray(rolls_deg, float)
    idx = np.argmin(np.abs(np.abs(rolls_deg)[:, None] - plan_rolls[None]), axis=1)
    a = plan_actions[idx]
    a = np.where((rolls_deg < 0)[:, None, None], a * MIRROR, a)
    if a.shape[1] < steps:
        a = np.concatenate([a, np.repeat(a[:, -1:], steps - a.shape[1], 1)], 1)
    return a[:, :steps].astype(np.float32)


def gate_rolls_deg(gates) -> np.ndarray:
    """Gate roll [deg] (B,) of stacked gates."""
    return np.degrees(np.asarray(jax.vmap(lambda q: qm.roll_pitch(q)[0])(gates.quat)))


def _fly(env: GapEnv, apply, params, state, steps: int, out):
    """Closed-loop flight of a policy ``apply(params, obs, carry)`` from ``state`` for ``steps`` control steps,
    frozen after termination: (final state, ``out(state, action, next_state)`` stacked over the steps)."""

    def body(s, _):
        a, _ = apply(params, s.obs, jnp.zeros((0,)))
        nxt = _frozen_step(env, s, a)
        return nxt, out(s, a, nxt)

    return jax.lax.scan(body, state, None, length=steps)


def _recorded(s, a, nxt):
    """What a demonstration keeps of one step."""
    return s.obs["privileged"], ~s.done, a, nxt.metrics["speed"]


@functools.lru_cache(maxsize=8)
def _recorder(env_cfg: EnvConfig, apply=None, tail: int = 0):
    env = GapEnv(env_cfg)

    def one(actions, gate, start, goal, prev_action, params):
        def body(s, a):
            nxt = _frozen_step(env, s, a)
            return nxt, _recorded(s, a, nxt)

        s0 = _start_state(env, gate, start, goal).replace(prev_action=prev_action)
        final, rec = jax.lax.scan(body, s0.replace(obs=env.observe(s0, s0.key)), actions)
        plan_end = final.quad.pos
        if tail:
            final, more = _fly(env, apply, params, final, tail, _recorded)
            rec = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), rec, more)
        return final, plan_end, rec

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None)))


def record(
    env_cfg: EnvConfig,
    actions,
    gates,
    starts,
    goals,
    prev_actions=None,
    tail_policy: str | None = None,
    tail_steps: int = 0,
) -> dict:
    """Replay actions (B, S, 4) open loop in ``GapEnv(env_cfg)`` from each problem, frozen after termination
    (``prev_actions`` (B, 4): u_{k-1} at the start, hover by default), then, with ``tail_policy`` (a privileged run
    directory), fly that policy closed loop for ``tail_steps`` more steps (T = S + tail_steps in all; with
    S + tail_steps = the episode length the demonstration is a whole episode, and the tail teaches holding the goal).
    Returns numpy arrays: ``obs`` (B, T, 29) privileged observation before each action, ``action`` (B, T, 4),
    ``valid`` (B, T) the world was running at that step, and per plan (B,) the outcome flags ``clean``,
    ``collision``, ``floor``, ``out_of_bounds`` (at the end), ``d_goal_end`` [m] (at the plan's end), ``d_goal_final``
    [m] (at the end), ``success`` (SPEC §5, meaningful for whole episodes), ``max_speed`` [m/s] and ``feasible``:
    ``feasibility.passed_cleanly`` at the plan's end, and with a tail also within 0.3 m of the goal at the end."""
    actions = jnp.asarray(actions, jnp.float32)
    if actions.ndim != 3 or actions.shape[-1] != 4:
        raise ValueError(f"actions must have shape (B, S, 4), got {actions.shape}")
    if tail_steps < 0 or (tail_steps > 0) != (tail_policy is not None):
        raise ValueError("give tail_policy and tail_steps > 0 together (or neither)")
    if prev_actions is None:
        prev_actions = jnp.broadcast_to(jnp.asarray(env_cfg.params.hover_action, jnp.float32), (actions.shape[0], 4))
    apply, params = None, None
    if tail_policy is not None:
        pol = _load_mlp_policy(tail_policy)
        apply, params = pol.apply, pol.params
    run = _recorder(env_cfg, apply, tail_steps)
    final, plan_end, (obs, valid, acts, speed) = run(actions, gates, starts, goals, jnp.asarray(prev_actions), params)
    m = jax.device_get(final.metrics)
    out = dict(
        obs=np.asarray(obs, np.float32),
        action=np.asarray(acts),
        valid=np.asarray(valid),
        clean=np.asarray(m["clean"]),
        collision=np.asarray(m["collision"]),
        floor=np.asarray(m["crashed_floor"]),
        out_of_bounds=np.asarray(m["out_of_bounds"]),
        success=np.asarray(m["success"]),
        max_speed=np.asarray(speed).max(1),
        d_goal_end=np.linalg.norm(np.asarray(plan_end) - np.asarray(goals), axis=-1),
        d_goal_final=np.linalg.norm(np.asarray(final.quad.pos) - np.asarray(goals), axis=-1),
    )
    out["feasible"] = crossed_cleanly(*(out[k] for k in ("clean", "collision", "floor", "out_of_bounds", "d_goal_end")))
    if tail_steps:
        out["feasible"] &= out["d_goal_final"] < 0.3
    return out


def _load_mlp_policy(run_dir: str):
    from mjx_gap.policy import load_policy, make_policy

    cfg, actor, stats, _, _ = load_policy(run_dir)
    if cfg.net.actor != "mlp":
        raise ValueError(f"{run_dir}: needs a privileged (mlp) policy, not {cfg.net.actor!r}")
    return make_policy(cfg, actor, stats)


def rerecord(env_cfg: EnvConfig, demos: dict, key, tail_policy: str, tail_steps: int, chunk: int = 1024) -> dict:
    """Record ``collect``'s demonstrations again (its plans are ``demos["action"]``; the starts are drawn again from
    ``key``, the key ``collect`` was given), now with a ``tail_policy`` tail (``record``). Checks that the first
    observations agree with the stored ones, so a wrong key or environment is refused."""
    gates, starts, goals = problems_of(env_cfg, demos, key)
    n = demos["action"].shape[0]
    parts = []
    for lo in range(0, n, chunk):
        sl = slice(lo, min(n, lo + chunk))
        take = lambda t, sl=sl: jax.tree.map(lambda x: x[sl], t)  # noqa: E731
        parts.append(
            record(env_cfg, demos["action"][sl], take(gates), take(starts), goals[sl], None, tail_policy, tail_steps)
        )
    out = merge(parts)
    out["gate_roll_deg"] = gate_rolls_deg(gates)
    out["optimised"] = demos.get("optimised", np.ones(n, bool))
    return out


def problems_of(env_cfg: EnvConfig, demos: dict, key):
    """(gates, starts, goals) of ``collect``'s demonstrations, drawn again from ``key`` (the key ``collect`` was
    given). Checks that the first observations agree with the stored ones, so a wrong key or environment is refused."""
    if "offset" in demos:
        raise ValueError("DAgger demonstrations start mid-flight and cannot be drawn again from a key")
    n = demos["action"].shape[0]
    gates, starts, goals = sample_problem_batch(env_cfg, key, n)
    env = GapEnv(env_cfg)
    first = jax.vmap(lambda g, st, go: _start_state(env, g, st, go).obs["privileged"])(gates, starts, goals)
    err = float(np.abs(np.asarray(first) - np.asarray(demos["obs"][:, 0], np.float32)).max())
    if err > 0.05:
        raise ValueError(
            f"the starts drawn from this key do not match the demonstrations (first observations differ "
            f"by up to {err:.3g}): pass the seed and environment they were collected with"
        )
    return gates, starts, goals


def plan_and_record(
    env_cfg: EnvConfig,
    a0,
    gates,
    starts,
    goals,
    prev_actions=None,
    steps: int = 200,
    knot: int = 5,
    iters: int = 300,
    lr: float = 0.03,
    chunk: int = 1024,
    log=print,
    label: str = "demos",
    tail_policy: str | None = None,
    tail_steps: int = 0,
    w_yaw_rate: float = W_YAW_RATE,
) -> dict:
    """Optimise plans from initial actions a0 (B, steps, 4) for stacked problems, ``chunk`` at a time, then
    ``record`` them (from u_{k-1} = ``prev_actions`` (B, 4), hover by default; with ``record``'s optional tail).
    Returns ``record``'s dict, concatenated over chunks, plus ``optimised`` (B,): the plan's cost stayed finite."""
    n = a0.shape[0]
    parts = []
    for lo in range(0, n, chunk):
        sl = slice(lo, min(n, lo + chunk))
        take = lambda t, sl=sl: jax.tree.map(lambda x: x[sl], t)  # noqa: E731
        z0 = jax.vmap(lambda a: actions_to_knots(a, knot))(jnp.asarray(a0[sl]))
        t0 = time.time()

        def progress(i, c, aux, sl=sl, t0=t0):
            if log and i > 0:
                log(
                    f"  {label} {sl.start}-{sl.stop}: iteration {i}/{iters}, median cost {float(jnp.median(c)):.3g}, "
                    f"min separation < 0 in {int(jnp.sum(aux['min_sep'] < 0))}, {time.time() - t0:.0f} s"
                )

        z, ok = optimise_batch(
            z0,
            env_cfg.params,
            take(starts),
            take(gates),
            goals[sl],
            steps,
            knot,
            iters,
            lr,
            steps - 50,
            log=progress,
            w_yaw_rate=w_yaw_rate,
        )
        plan = jax.vmap(lambda zz: knots_to_actions(zz, steps, knot))(z)
        prev = None if prev_actions is None else prev_actions[sl]
        rec = record(env_cfg, plan, take(gates), take(starts), goals[sl], prev, tail_policy, tail_steps)
        rec["optimised"] = np.asarray(ok)
        parts.append(rec)
        if log:
            log(f"{label} {sl.stop}/{n}: {int(rec['feasible'].sum())}/{sl.stop - lo} of this chunk feasible")
    return merge(parts)


def collect(
    env_cfg: EnvConfig,
    key,
    n: int,
    sweep_results,
    steps: int = 200,
    knot: int = 5,
    iters: int = 300,
    lr: float = 0.03,
    chunk: int = 256,
    log=print,
    tail_policy: str | None = None,
    tail_steps: int = 0,
    w_yaw_rate: float = W_YAW_RATE,
) -> dict:
    """Plan from n starts of ``env_cfg``'s reset distribution (in chunks of ``chunk`` optimised at once), replay and
    record them (``record``'s dict, concatenated over chunks, plus ``gate_roll_deg`` (n,) and ``optimised`` (n,):
    the plan's cost stayed finite)."""
    if n < 1 or steps % knot or steps <= 50:
        raise ValueError(f"need n >= 1 and steps ({steps}) a multiple of knot ({knot}) above 50")
    plan_rolls, plan_actions = nominal_plans(sweep_results)
    gates, starts, goals = sample_problem_batch(env_cfg, key, n)
    rolls = gate_rolls_deg(gates)
    a0 = initial_actions(rolls, plan_rolls, plan_actions, steps)
    out = plan_and_record(
        env_cfg,
        a0,
        gates,
        starts,
        goals,
        None,
        steps,
        knot,
        iters,
        lr,
        chunk,
        log,
        "demos",
        tail_policy,
        tail_steps,
        w_yaw_rate,
    )
    out["gate_roll_deg"] = rolls
    return out


@functools.lru_cache(maxsize=4)
def _flyer(env_cfg: EnvConfig, apply, steps: int):
    env = GapEnv(env_cfg)

    def one(params, gate, start, goal):
        visited = lambda s, a, nxt: (s.quad, s.prev_action, ~s.done, a)  # noqa: E731
        return _fly(env, apply, params, _start_state(env, gate, start, goal), steps, visited)[1]

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def fly_policy(env_cfg: EnvConfig, run_dir: str, gates, starts, goals, steps: int):
    """Closed-loop flights of a privileged (mlp) policy from stacked problems for ``steps`` control steps, frozen
    after termination. Returns (quad states (B, steps) before each action, u_{k-1} (B, steps, 4), running (B, steps),
    actions (B, steps, 4))."""
    pol = _load_mlp_policy(run_dir)
    return _flyer(env_cfg, pol.apply, steps)(pol.params, gates, starts, goals)


def collect_dagger(
    env_cfg: EnvConfig,
    key,
    n: int,
    run_dir: str,
    steps: int = 200,
    knot: int = 5,
    iters: int = 300,
    lr: float = 0.03,
    max_offset: int = 100,
    chunk: int = 1024,
    log=print,
    tail_policy: str | None = None,
    tail_steps: int = 0,
    w_yaw_rate: float = W_YAW_RATE,
) -> dict:
    """One DAgger round with the planner as the teacher: fly the policy of ``run_dir`` from n starts of
    ``env_cfg``'s reset distribution, stop each flight at a random step in [0, ``max_offset``] (one still running),
    and plan from the state it reached, starting from the policy's own next ``steps`` actions. Returns ``collect``'s
    dict for those states (plus ``offset`` (n,): the step each plan starts from)."""
    if n < 1 or steps % knot or steps <= 50 or max_offset < 0:
        raise ValueError(f"need n >= 1, max_offset >= 0 and steps ({steps}) a multiple of knot ({knot}) above 50")
    k_fly, k_off = jax.random.split(key)
    gates, starts, goals = sample_problem_batch(env_cfg, k_fly, n)
    quads, prev, running, acts = fly_policy(env_cfg, run_dir, gates, starts, goals, max_offset + steps)
    running = np.asarray(running)
    # the latest running step at or before a random offset (the start itself is always running)
    want = np.asarray(jax.random.randint(k_off, (n,), 0, max_offset + 1))
    last_running = np.where(running[:, : max_offset + 1], np.arange(max_offset + 1)[None], 0).max(1)
    off = np.minimum(want, last_running)
    rows = np.arange(n)
    pick = lambda x: jnp.asarray(np.asarray(x)[rows, off])  # noqa: E731
    starts_k = jax.tree.map(pick, quads)
    prev_k = pick(prev)
    a0 = np.stack([np.asarray(acts)[i, o : o + steps] for i, o in enumerate(off)])
    out = plan_and_record(
        env_cfg,
        a0,
        gates,
        starts_k,
        goals,
        prev_k,
        steps,
        knot,
        iters,
        lr,
        chunk,
        log,
        "dagger demos",
        tail_policy,
        tail_steps,
        w_yaw_rate,
    )
    out["gate_roll_deg"] = gate_rolls_deg(gates)
    out["offset"] = off
    return out


STEP_KEYS = ("obs", "action", "valid")


def merge(parts) -> dict:
    """Concatenate demonstration dicts along the plan axis; the per-step arrays (``STEP_KEYS``) of shorter ones are
    padded to the longest with steps that are not valid. Keys missing from any part are dropped."""
    parts = list(parts)
    if not parts:
        raise ValueError("no demonstrations to merge")
    t = max(p["obs"].shape[1] for p in parts)

    def pad(x, k):
        if k not in STEP_KEYS or x.shape[1] == t:
            return x
        return np.concatenate([x, np.zeros((x.shape[0], t - x.shape[1]) + x.shape[2:], x.dtype)], 1)

    common = set.intersection(*(set(p) for p in parts))
    return {k: np.concatenate([pad(np.asarray(p[k]), k) for p in parts]) for k in sorted(common)}


def mirrored(gates, starts, goals, actions):
    """The problems and plans reflected through the world x-z plane (y -> -y), stacked as given: gate roll and yaw
    change sign, the drone's y, its quaternion's x and z components and its body rates about x and z too, and the
    plans' roll- and yaw-rate commands (``MIRROR``). The physics is symmetric under this reflection and SPEC's reset
    distribution with it, so a plan that passes its problem passes the mirrored one: twice the teachers from one set
    of plans. The opening is kept as it is: all of SPEC's openings are symmetric about the gate's z axis."""
    f = jnp.array([1.0, -1.0, 1.0])
    fq = jnp.array([1.0, -1.0, 1.0, -1.0])
    fw = jnp.array([-1.0, 1.0, -1.0])
    gates = gates.replace(center=gates.center * f, quat=gates.quat * fq)
    starts = starts.replace(
        pos=starts.pos * f,
        vel=starts.vel * f,
        quat=starts.quat * fq,
        rate_dot=starts.rate_dot * fw,
        rate=starts.rate * fw,
    )
    return gates, starts, goals * f, jnp.asarray(actions) * MIRROR


def oversampled(gates, starts, goals, actions, min_roll_deg: float, times: int):
    """The plans whose gate |roll| is at least ``min_roll_deg`` repeated so that each appears ``times`` times: the
    library as given, then ``times - 1`` copies of those plans appended in their order (each copy flies its own
    noisy DART flights, so they weigh ``times`` as much in the fit). ``times = 1`` returns the library unchanged."""
    if times < 1:
        raise ValueError(f"oversampled: times must be at least 1, not {times}")
    idx = np.flatnonzero(np.abs(gate_rolls_deg(gates)) >= min_roll_deg)
    idx = np.concatenate([np.arange(goals.shape[0]), np.tile(idx, times - 1)])
    take = lambda x: x[idx]  # noqa: E731
    return jax.tree.map(take, gates), jax.tree.map(take, starts), np.asarray(goals)[idx], np.asarray(actions)[idx]


def trackers_of(cfg, env_cfg: EnvConfig, demos: dict, gates, starts, goals, steps: int):
    """The LQR teachers (``tracking.build``, stacked (B,)) of the demonstrations' plans: their first ``steps`` actions
    flown from their starts (``problems_of``)."""
    from mjx_gap.algos.bc import tracking

    us = jnp.asarray(demos["action"][:, :steps], jnp.float32)
    build = jax.jit(jax.vmap(lambda g, st, go, u: tracking.build(cfg, env_cfg.params, g, st, go, u)))
    return build(gates, starts, goals, us)


@functools.lru_cache(maxsize=4)
def _tracked_flyer(env_cfg: EnvConfig, apply=None):
    from mjx_gap.algos.bc import tracking

    env = GapEnv(env_cfg)

    def one(key, tracker, gate, start, goal, sigma, beta, radius, params):
        def body(s, inp):
            k, kk = inp
            x = s.quad.as_vector()
            label = tracking.action(tracker, k, x)
            near = tracking.position_error(tracker, k, x) < radius
            a = label
            if apply is not None:
                a_pol, _ = apply(params, s.obs, jnp.zeros((0,)))
                a = jnp.where(jax.random.uniform(kk[0]) < beta, label, a_pol)
            a = jnp.clip(a + sigma * jax.random.normal(kk[1], (4,)), -1.0, 1.0)
            nxt = _frozen_step(env, s, a)
            return nxt, (s.obs["privileged"], ~s.done & near, label)

        steps = env_cfg.episode_steps
        keys = jax.random.split(key, steps * 2).reshape(steps, 2, 2)
        final, rec = jax.lax.scan(body, _start_state(env, gate, start, goal), (jnp.arange(steps), keys))
        return final.metrics, rec

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None, None, None, None)))


def fly_tracked(
    env_cfg: EnvConfig,
    trackers,
    gates,
    starts,
    goals,
    key,
    rollouts: int = 1,
    sigma: float = 0.0,
    policy: str | None = None,
    beta: float = 0.0,
    radius: float = float("inf"),
    chunk: int = 1024,
) -> dict:
    """Whole episodes from each plan's start, labelled by its LQR teacher (DART / DAgger with a feedback expert).

    Each of the B plans is flown ``rollouts`` times for ``env_cfg.episode_steps`` steps, frozen after termination. At
    every step the teacher's action (``tracking.action``) is the label; the action flown is the teacher's (no
    ``policy``) or, with ``policy`` (a privileged run directory), the policy's deterministic action, replaced by the
    teacher's with probability ``beta``; then Gaussian noise of std ``sigma`` is added (clipped to [-1, 1]). A step
    is labelled (``valid``) while the world runs and the drone is within ``radius`` [m] of the teacher's reference
    position (``tracking.position_error``): far from the plan its linearisation, and so the label, is not to be
    trusted.
    Returns a demonstration dict (B·R rows, plan-major): ``obs`` (B·R, T, 29), ``action`` (the labels), ``valid``, the
    flights' outcome flags ``clean``, ``collision``, ``success`` and ``feasible`` (all True: every labelled state of
    a flight counts, whatever its outcome)."""
    if rollouts < 1 or sigma < 0 or not 0.0 <= beta <= 1.0 or not radius > 0:
        raise ValueError("need rollouts >= 1, sigma >= 0, beta in [0, 1] and radius > 0")
    apply, params = None, None
    if policy is not None:
        pol = _load_mlp_policy(policy)
        apply, params = pol.apply, pol.params
    rep = lambda t: jax.tree.map(lambda x: jnp.repeat(x, rollouts, axis=0), t)  # noqa: E731
    trackers, gates, starts, goals = rep(trackers), rep(gates), rep(starts), rep(goals)
    n = goals.shape[0]
    keys = jax.random.split(key, n)
    run = _tracked_flyer(env_cfg, apply)
    parts = []
    for lo in range(0, n, chunk):
        take = lambda t, lo=lo: jax.tree.map(lambda x: x[lo : lo + chunk], t)  # noqa: E731
        m, (obs, valid, label) = run(
            keys[lo : lo + chunk],
            take(trackers),
            take(gates),
            take(starts),
            goals[lo : lo + chunk],
            sigma,
            beta,
            radius,
            params,
        )
        m = jax.device_get(m)
        parts.append(
            dict(
                obs=np.asarray(obs, np.float32),
                action=np.asarray(label),
                valid=np.asarray(valid),
                clean=np.asarray(m["clean"]),
                collision=np.asarray(m["collision"]),
                success=np.asarray(m["success"]),
                gate_roll_deg=gate_rolls_deg(take(gates)),
            )
        )
    out = merge(parts)
    out["feasible"] = np.ones(n, bool)
    return out


def problem_features(gates, starts, roll_scale_deg: float = 15.0, offset_scale: float = 0.2):
    """(B, 4) features of stacked problems for a nearest-plan lookup: the gate roll [deg] / ``roll_scale_deg`` and the
    start's offset from the gate centre in the gate's yaw frame [m] / ``offset_scale``."""
    roll = jnp.degrees(jax.vmap(lambda q: qm.roll_pitch(q)[0])(gates.quat))
    yaw = jax.vmap(qm.yaw)(gates.quat)
    rel = starts.pos - gates.center
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    return jnp.stack([roll / roll_scale_deg, x / offset_scale, y / offset_scale, rel[:, 2] / offset_scale], 1)


def moved_start(gate_from, start_from, gate_to):
    """A plan's start carried to another gate: rotated about z by the gates' yaw difference around the gate centre
    and shifted with it (the plant is invariant under both), so the plan's actions fly the same path past the new
    gate if the two gates differ only in height and yaw."""
    da = qm.yaw(gate_to.quat) - qm.yaw(gate_from.quat)
    rz = qm.quat_to_rot(qm.euler_quat(0.0, 0.0, da))
    return start_from.replace(
        pos=rz @ (start_from.pos - gate_from.center) + gate_to.center,
        vel=rz @ start_from.vel,
        quat=qm.quat_mul(qm.euler_quat(0.0, 0.0, da), start_from.quat),
    )


def grow_library(tcfg, env_cfg: EnvConfig, library, key, n: int, roll_scale_deg: float = 15.0, chunk: int = 1024):
    """New plans without planning: for n starts of ``env_cfg``'s reset distribution, the LQR teacher of the nearest
    plan of ``library`` (``problem_features``; its start carried to the new gate by ``moved_start``) flies one whole
    episode from the new start; the action sequences of the flights that meet SPEC's success are new plans for their
    own starts (flown ``chunk`` at a time). ``library`` = (gates, starts, goals, actions (L, S, 4)), stacked.
    Returns the successful problems and plans in the same form, and the success rate."""
    from mjx_gap.algos.bc import tracking

    lg, ls, _, lu = library
    steps = lu.shape[1]
    gates, starts, goals = sample_problem_batch(env_cfg, key, n)
    f_lib, f_new = problem_features(lg, ls, roll_scale_deg), problem_features(gates, starts, roll_scale_deg)
    idx = jnp.argmin(jnp.sum((f_new[:, None] - f_lib[None]) ** 2, -1), axis=1)
    take = lambda t, i: jax.tree.map(lambda x: jnp.asarray(x)[i], t)  # noqa: E731
    moved = jax.vmap(moved_start)(take(lg, idx), take(ls, idx), gates)
    build = jax.jit(jax.vmap(lambda g, st, go, u: tracking.build(tcfg, env_cfg.params, g, st, go, u)))
    teachers = build(gates, moved, goals, jnp.asarray(lu)[idx])
    out = fly_tracked(env_cfg, teachers, gates, starts, goals, jax.random.fold_in(key, 1), 1, 0.0, chunk=chunk)
    ok = np.flatnonzero(out["success"])
    new = (take(gates, ok), take(starts, ok), np.asarray(goals)[ok], out["action"][ok, :steps])
    return new, float(out["success"].mean())


@functools.lru_cache(maxsize=4)
def _episode_flyer(env_cfg: EnvConfig, apply):
    env = GapEnv(env_cfg)

    def one(params, gate, start, goal):
        s0 = _start_state(env, gate, start, goal)
        final, actions = _fly(env, apply, params, s0, env_cfg.episode_steps, lambda s, a, nxt: a)
        return final.metrics["success"], actions

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def library_from_policy(env_cfg: EnvConfig, run_dir: str, key, n: int, steps: int, chunk: int = 1024):
    """Plans without a planner or a library: the privileged (mlp) policy of ``run_dir`` flies one whole episode
    (deterministic, frozen after termination) from each of n starts of ``env_cfg``'s reset distribution (``chunk`` at a
    time); the first ``steps`` actions of each flight that meets SPEC's success are a plan for its own start (its
    LQR teacher then tracks the policy's own path). Returns the library ((gates, starts, goals, actions (L, steps,
    4)), ``grow_library``'s form) and the policy's success rate."""
    if not 1 <= steps <= env_cfg.episode_steps or n < 1:
        raise ValueError(f"need n >= 1 and 1 <= steps <= the episode's {env_cfg.episode_steps}, got {n}, {steps}")
    pol = _load_mlp_policy(run_dir)
    run = _episode_flyer(env_cfg, pol.apply)
    gates, starts, goals = sample_problem_batch(env_cfg, key, n)
    ok, actions = [], []
    for lo in range(0, n, chunk):
        take = lambda t, lo=lo: jax.tree.map(lambda x: x[lo : lo + chunk], t)  # noqa: E731
        success, u = jax.device_get(run(pol.params, take(gates), take(starts), goals[lo : lo + chunk]))
        ok.append(np.asarray(success, bool))
        actions.append(np.asarray(u[:, :steps], np.float32))
    ok, actions = np.concatenate(ok), np.concatenate(actions)
    keep = np.flatnonzero(ok)
    take = lambda t: jax.tree.map(lambda x: np.asarray(x)[keep], t)  # noqa: E731
    return (take(gates), take(starts), np.asarray(goals)[keep], actions[keep]), float(ok.mean())


LIBRARY_VERSION = 1
"""Format of ``save_library``'s files (a key ``version`` in the .npz)."""


def save_library(path: str, library) -> None:
    """Write a plan library (gates, starts, goals, actions (L, S, 4), stacked; ``grow_library``'s form) to ``path``
    (.npz): the gates' and starts' fields under ``gate.NAME`` and ``start.NAME``. Written to a temporary file first,
    so an interrupted write leaves no half file."""
    from flax import serialization

    gates, starts, goals, actions = library
    arrays = {f"gate.{k}": np.asarray(v) for k, v in serialization.to_state_dict(gates).items()}
    arrays |= {f"start.{k}": np.asarray(v) for k, v in serialization.to_state_dict(starts).items()}
    arrays |= dict(goal=np.asarray(goals), action=np.asarray(actions, np.float32), version=np.array(LIBRARY_VERSION))
    n = arrays["goal"].shape[0]
    bad = [k for k, v in arrays.items() if k != "version" and v.shape[:1] != (n,)]
    if bad or arrays["action"].ndim != 3 or arrays["action"].shape[2] != 4:
        raise ValueError(
            f"a library is (gates, starts, goals, actions (L, S, 4)) stacked over L = {n} plans; "
            f"these do not match: {bad or ['action ' + str(arrays['action'].shape)]}"
        )
    save_npz(path, arrays)


def save_npz(path: str, arrays: dict) -> None:
    """``np.savez_compressed`` through a temporary file beside ``path``: an interrupted write leaves no half file."""
    import os

    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_library(path: str, env_cfg: EnvConfig):
    """The plan library ``save_library`` wrote to ``path``: (gates, starts, goals, actions), in the types of
    ``env_cfg``'s resets, the actions in float32 (a copy may store them in float16 to halve the file). Refuses a
    file of another format with a message naming what is missing."""
    from flax import serialization

    with np.load(path) as f:
        d = {k: f[k] for k in f.files}
    if int(d.get("version", -1)) != LIBRARY_VERSION:
        raise ValueError(f"{path}: not a plan library of format {LIBRARY_VERSION} (train.bc --track-library-out)")
    gates, starts, _ = sample_problem_batch(env_cfg, jax.random.PRNGKey(0), 1)
    out = []
    for prefix, template in (("gate.", gates), ("start.", starts)):
        fields = serialization.to_state_dict(template)
        missing = [k for k in fields if prefix + k not in d]
        if missing:
            raise ValueError(f"{path}: the library lacks {', '.join(prefix + k for k in missing)}")
        wrong = [k for k, v in fields.items() if d[prefix + k].shape[1:] != np.shape(v)[1:]]
        if wrong:
            raise ValueError(
                f"{path}: {', '.join(prefix + k for k in wrong)} of another shape than this environment's "
                f"(another gate shape?)"
            )
        out.append(serialization.from_state_dict(template, {k: jnp.asarray(d[prefix + k]) for k in fields}))
    return out[0], out[1], d["goal"], d["action"].astype(np.float32)
