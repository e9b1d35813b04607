"""A closed-loop teacher from an open-loop plan: time-varying LQR tracking of the plan, then LQR hover at the goal.

An open-loop plan (``demos.collect``) passes the gate with millimetres to spare and is fragile: replayed with action
noise of σ = 0.05 only a few percent of the yaw-penalised plans still cross cleanly. A clone of such plans sees no correction from where it drifts to. Linearising the
pure-JAX full model (SPEC §4.2, every physics substep) along the plan gives A_k = ∂f/∂x, B_k = ∂f/∂u at each control
step; the discrete Riccati recursion backwards from the plan's end gives gains K_k, and

    u_k(x) = clip(ū_k − K_k (x − x̄_k))          for k < S (the plan's length)
    u_k(x) = clip(u_h − K_h (x − x_h))            for k ≥ S: hover at the goal (x_h: at rest at the goal with the
                                                  plan's final heading, T = m g; K_h the infinite-horizon gain)

is a feedback teacher that labels any state near the plan with a corrective action (DART / DAgger with a cheap
expert: no re-planning). The state is SPEC's x ∈ R^17 (``QuadState.as_vector``; the quaternion's 4 components
enter the linearisation as they are, which is accurate near the plan).

Shapes: S plan steps, n = 17 state entries, m = 4 actions; a ``Tracker`` is one plan (vmap for batches).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from mjx_gap import math as qm
from mjx_gap.physics import QuadState, full_step
from mjx_gap.plant import PlantParams

STATE_DIM = 17
ACTION_LIMIT = 0.995
"""Labels are clipped to ±this: the clone's actions are tanh outputs and never reach ±1."""


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Weights of the tracking cost Σ (x − x̄)ᵀ Q (x − x̄) + (u − ū)ᵀ R (u − ū), Q diagonal per state block."""

    w_pos: float = 100.0
    w_vel: float = 10.0
    w_quat: float = 30.0
    w_rate_dot: float = 0.0
    w_rate: float = 0.1
    w_thrust: float = 0.0
    w_action: float = 1.0
    hover_iters: int = 400
    """Riccati iterations for the hover gain (converged well before: the closed loop settles within 1 s)."""

    def __post_init__(self):
        ws = (self.w_pos, self.w_vel, self.w_quat, self.w_rate_dot, self.w_rate, self.w_thrust)
        if min(ws) < 0 or self.w_action <= 0 or self.hover_iters < 1:
            raise ValueError("tracking weights must be >= 0, w_action > 0 and hover_iters >= 1")

    def q_diag(self):
        blocks = (
            (self.w_pos, 3),
            (self.w_vel, 3),
            (self.w_quat, 4),
            (self.w_rate_dot, 3),
            (self.w_rate, 3),
            (self.w_thrust, 1),
        )
        return jnp.concatenate([jnp.full((k,), w, jnp.float32) for w, k in blocks])


@struct.dataclass
class Tracker:
    xs: jax.Array  # (S, 17) the plan's state before each of its actions
    us: jax.Array  # (S, 4) the plan's actions
    gains: jax.Array  # (S, 4, 17) time-varying LQR gains along the plan
    x_hover: jax.Array  # (17,) at rest at the goal, the plan's final heading, T = m g
    u_hover: jax.Array  # (4,) hover action
    gain_hover: jax.Array  # (4, 17)


def _vec_to_state(x) -> QuadState:
    return QuadState(x[0:3], x[3:6], x[6:10], x[10:13], x[13:16], x[16])


def control_step(params: PlantParams, gate, x, u):
    """One control step of the pure-JAX full model on state vectors: x (17,), u (4,) -> (17,)."""
    return full_step(params, _vec_to_state(x), u, gate, backend="jax", collisions=False)[0].as_vector()


def plan_states(params: PlantParams, gate, start: QuadState, us):
    """The plan's states (S, 17) before each action us (S, 4), from ``start`` (pure-JAX full model)."""

    def body(x, u):
        return control_step(params, gate, x, u), x

    return jax.lax.scan(body, start.as_vector(), us)[1]


def _riccati_step(q, r, p, ab):
    a, b = ab
    k = jnp.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    p = q + a.T @ p @ (a - b @ k)
    return 0.5 * (p + p.T), k


def tvlqr_gains(a, b, q, r, p_final):
    """Finite-horizon discrete LQR gains K (S, m, n) for x_{k+1} = A_k x_k + B_k u_k, A (S, n, n), B (S, n, m),
    stage cost xᵀQx + uᵀRu and terminal cost xᵀ P_final x: the Riccati recursion backwards, u_k = −K_k x_k."""
    return jax.lax.scan(lambda p, ab: _riccati_step(q, r, p, ab), p_final, (a, b), reverse=True)[1]


def hover_target(params: PlantParams, goal, quat):
    """(x_h (17,), u_h (4,)): at rest at ``goal`` with the heading (yaw) of ``quat``, thrust m g, hover action."""
    q_h = qm.euler_quat(0.0, 0.0, qm.yaw(quat)).astype(jnp.float32)
    x_h = QuadState.at_rest(goal, q_h, params).as_vector()
    return x_h, jnp.asarray(params.hover_action, jnp.float32)


def build(cfg: TrackingConfig, params: PlantParams, gate, start: QuadState, goal, us) -> Tracker:
    """The teacher of one plan: actions us (S, 4) flown from ``start`` at ``gate`` towards ``goal`` (3,)."""
    f = lambda x, u: control_step(params, gate, x, u)  # noqa: E731
    xs = plan_states(params, gate, start, us)
    q, r = jnp.diag(cfg.q_diag()), cfg.w_action * jnp.eye(4)
    x_h, u_h = hover_target(params, goal, control_step(params, gate, xs[-1], us[-1])[6:10])
    a_h, b_h = jax.jacfwd(f, 0)(x_h, u_h), jax.jacfwd(f, 1)(x_h, u_h)
    p_h, k_h = jax.lax.fori_loop(
        0, cfg.hover_iters, lambda _, pk: _riccati_step(q, r, pk[0], (a_h, b_h)), (q, jnp.zeros((4, STATE_DIM)))
    )
    a = jax.vmap(jax.jacfwd(f, 0))(xs, us)
    b = jax.vmap(jax.jacfwd(f, 1))(xs, us)
    gains = tvlqr_gains(a, b, q, r, p_h)
    return Tracker(xs, us, gains, x_h, u_h, k_h)


def action(tracker: Tracker, k, x):
    """The teacher's action (4,) at control step k (int ()) of the episode in state x (17,)."""
    s = tracker.us.shape[0]
    i = jnp.clip(k, 0, s - 1)
    plan = tracker.us[i] - tracker.gains[i] @ (x - tracker.xs[i])
    hover = tracker.u_hover - tracker.gain_hover @ (x - tracker.x_hover)
    return jnp.clip(jnp.where(k < s, plan, hover), -ACTION_LIMIT, ACTION_LIMIT)


def position_error(tracker: Tracker, k, x):
    """Distance [m] () of the state x (17,) from the teacher's reference position at control step k: the plan's
    before its end, the goal after."""
    ref = jnp.where(k < tracker.us.shape[0], tracker.xs[jnp.clip(k, 0, tracker.us.shape[0] - 1)], tracker.x_hover)
    return jnp.linalg.norm(x[:3] - ref[:3])
