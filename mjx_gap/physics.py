"""Quadrotor state, the full model (MJX or pure JAX), the surrogate and state alignment (SPEC §4, §9).

full_step(..., backend="mjx"): N physics substeps in one ``lax.scan``; each substep advances the exact
inner loop, writes ω into the free joint's (body-frame) angular velocity and the thrust force into
``xfrc_applied``, and calls ``mjx.step`` (Euler, constraint solver disabled). The contacts of every substep's
pose, and of the final pose, decide the collision flag.

full_step(..., backend="jax"): the paper's discrete equations in pure JAX, with the analytic OBB test.

Gradients never go through either: callers align the surrogate to the full state with ``align``.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import trimesh
from flax import struct
from mujoco import mjx

from mjx_gap import math as qm
from mjx_gap.geometry import (
    DRONE_HALF,
    HALF_THICKNESS,
    Gate,
    _frame_pieces_yz,
    _opening_yz,
    box_gate_collision,
)
from mjx_gap.plant import GRAVITY, PlantParams, action_to_refs, inner_loop

ASSET = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "assets", "quadrotor_gate.xml")
DT_CONTROL = 0.01
SUBSTEPS = 10
BACKENDS = ("mjx", "jax")


@struct.dataclass
class QuadState:
    """SPEC §4.2's x ∈ R^17. Leading batch dimensions are allowed where callers vmap."""

    pos: jax.Array  # (3,) world position of the centre of mass [m]
    vel: jax.Array  # (3,) world velocity [m/s]
    quat: jax.Array  # (4,) body -> world, wxyz
    rate_dot: jax.Array  # (3,) body angular acceleration state of the rate filter [rad/s^2]
    rate: jax.Array  # (3,) achieved body rate ω [rad/s]
    thrust: jax.Array  # () achieved collective thrust T [N]

    @classmethod
    def at_rest(cls, pos, quat, params: PlantParams) -> QuadState:
        """v = 0, rates 0, T = m g."""
        pos = jnp.asarray(pos, jnp.float32)
        quat = jnp.asarray(quat, jnp.float32)
        _check_shape("pos", pos, (3,))
        _check_shape("quat", quat, (4,))
        _check_unit_quat(quat)
        z3 = jnp.zeros(3, jnp.float32)
        return cls(pos, z3, quat, z3, z3, jnp.asarray(params.hover_thrust, jnp.float32))

    def as_vector(self):
        """(..., 17) [p, v, q, ω̇, ω, T]."""
        return jnp.concatenate([self.pos, self.vel, self.quat, self.rate_dot, self.rate, self.thrust[..., None]], -1)

    def is_finite(self):
        return jnp.all(jnp.isfinite(self.as_vector()), axis=-1)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_shape(name, x, shape):
    if tuple(jnp.shape(x)) != tuple(shape):
        raise ValueError(f"{name} must have shape {shape}, got {tuple(jnp.shape(x))}")


def _check_unit_quat(q):
    if _is_concrete(q):
        n = float(np.linalg.norm(np.asarray(q)))
        if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
            raise ValueError(f"quaternion must be unit norm (wxyz), got norm {n:.6f}: {np.asarray(q)}")


def check_state(state: QuadState):
    """Shape checks at the API boundary (trace-time; values are checked when concrete)."""
    for name, shape in (
        ("pos", (3,)),
        ("vel", (3,)),
        ("quat", (4,)),
        ("rate_dot", (3,)),
        ("rate", (3,)),
        ("thrust", ()),
    ):
        _check_shape(f"QuadState.{name}", getattr(state, name), shape)


def check_action(action):
    _check_shape("action", action, (4,))
    if _is_concrete(action) and not np.all(np.isfinite(np.asarray(action))):
        raise ValueError(f"action must be finite, got {np.asarray(action)}")


# ----------------------------------------------------------------------------------------------- MJX model


def _gate_geoms_xml(shape: str) -> tuple[str, str]:
    """(mesh assets, geoms) MJCF snippets of a non-rectangular frame's convex pieces."""
    pieces = _frame_pieces_yz(shape, _opening_yz(shape))
    t = HALF_THICKNESS
    assets, geoms = [], []
    for i, poly in enumerate(pieces):
        # each frame piece is a convex prism: trimesh builds its hull (vertices and triangles)
        hull = trimesh.convex.convex_hull(np.array([(x, y, z) for x in (-t, t) for (y, z) in poly]))
        vert = " ".join(f"{v:.6f}" for v in hull.vertices.ravel())
        face = " ".join(str(int(f)) for f in hull.faces.ravel())
        assets.append(f'<mesh name="frame_{i}" vertex="{vert}" face="{face}"/>')
        geoms.append(
            f'<geom name="piece_{i}" type="mesh" mesh="frame_{i}" material="frame" contype="2" conaffinity="1"/>'
        )
    return "\n".join(assets), "\n".join(geoms)


@functools.lru_cache(maxsize=16)
def build_model(
    params: PlantParams = PlantParams(),
    shape: str = "rectangle",
    dt: float = DT_CONTROL / SUBSTEPS,
    collisions: bool = True,
    contact_response: bool = False,
) -> mujoco.MjModel:
    """The MuJoCo model of SPEC §4.2 for ``params``, gate ``shape`` and physics interval ``dt``.

    Other gate shapes replace the four bars by convex mesh prisms built from the same pieces as the
    analytic test (MuJoCo takes the convex hull of each piece's vertices).
    """
    if not os.path.exists(ASSET):
        raise FileNotFoundError(f"MJCF asset not found: {ASSET}")
    with open(ASSET) as f:
        xml = f.read()
    if shape != "rectangle":
        if shape not in ("ellipse", "trapezoid", "triangle"):
            raise ValueError(f"unknown gate shape {shape!r}")
        assets, geoms = _gate_geoms_xml(shape)
        start = xml.index('<geom name="bar_top"')
        end = xml.index("</body>", start)
        xml = xml[:start] + geoms + "\n    " + xml[end:]
        xml = xml.replace("</asset>", assets + "\n  </asset>")
    if contact_response:  # viewing only (videos): contacts push, and the floor becomes solid
        xml = xml.replace('<flag constraint="disable"/>', "")
        xml = xml.replace('material="grid" contype="0" conaffinity="0"', 'material="grid" contype="2" conaffinity="1"')
    m = mujoco.MjModel.from_xml_string(xml)
    m.opt.timestep = dt
    m.body_mass[m.body("drone").id] = params.mass
    if not collisions:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return m


@functools.lru_cache(maxsize=16)
def _mjx(params: PlantParams, shape: str, dt: float, collisions: bool = True):
    m = build_model(params, shape, dt, collisions)
    with jax.ensure_compile_time_eval():  # cached: must hold concrete arrays, never tracers
        mx = mjx.put_model(m)
        return mx, mjx.make_data(mx)


def _contacts(d):
    impl = getattr(d, "_impl", None)
    return impl.contact if impl is not None and hasattr(impl, "contact") else d.contact


def _mjx_data(params, state_pos, state_quat, state_vel, gate: Gate, dt, collisions=True):
    mx, d0 = _mjx(params, gate.name, dt, collisions)
    qpos = jnp.concatenate([state_pos, state_quat]).astype(d0.qpos.dtype)
    qvel = jnp.concatenate([state_vel, jnp.zeros(3)]).astype(d0.qvel.dtype)
    mocap_pos = d0.mocap_pos.at[0].set(gate.center)
    mocap_quat = d0.mocap_quat.at[0].set(gate.quat)
    return mx, d0.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap_pos, mocap_quat=mocap_quat)


def mjx_collision(pos, quat, gate: Gate):
    """Whether MJX reports a penetrating contact (dist < 0) between the drone and the gate frame."""
    pos = jnp.asarray(pos, jnp.float32)
    quat = jnp.asarray(quat, jnp.float32)
    _check_shape("pos", pos, (3,))
    _check_shape("quat", quat, (4,))
    return _mjx_penetrating(PlantParams(), pos, quat, gate, DT_CONTROL / SUBSTEPS)


def _mjx_penetrating(params, pos, quat, gate: Gate, dt):
    """MJX kinematics and collision at one pose: any contact with dist < 0."""
    mx, d = _mjx_data(params, pos, quat, jnp.zeros(3), gate, dt)
    d = mjx.collision(mx, mjx.kinematics(mx, d))
    return jnp.any(_contacts(d).dist < 0)


def _full_step_mjx(params, state, thrust_ref, rate_ref, gate, substeps, dt_p, collisions):
    mx, d = _mjx_data(params, state.pos, state.quat, state.vel, gate, dt_p, collisions)
    loop = inner_loop(params, dt_p)
    drone = 1  # body id of the drone (0 is the world)

    def substep(carry, _):
        d, rate_dot, rate, thrust, hit = carry
        rate_dot, rate, thrust = loop.step(rate_dot, rate, thrust, rate_ref, thrust_ref)
        force = qm.quat_to_rot(d.qpos[3:7])[:, 2] * thrust  # thrust axis from the current qpos
        xfrc = d.xfrc_applied.at[drone, :3].set(force)
        pose = d.qpos[:7]  # the pose whose contacts this mjx.step computes
        d = d.replace(qvel=d.qvel.at[3:6].set(rate), xfrc_applied=xfrc)
        d = mjx.step(mx, d)  # contacts of this substep's start pose
        if collisions:
            hit = hit | jnp.any(_contacts(d).dist < 0)
        return (d, rate_dot, rate, thrust, hit), pose

    init = (d, state.rate_dot, state.rate, state.thrust, jnp.array(False))
    (d, rate_dot, rate, thrust, hit), poses = jax.lax.scan(substep, init, None, length=substeps)
    if collisions:  # the final pose too
        dk = mjx.collision(mx, mjx.kinematics(mx, d))
        hit = hit | jnp.any(_contacts(dk).dist < 0)
    quat = d.qpos[3:7] / jnp.linalg.norm(d.qpos[3:7])
    new = QuadState(d.qpos[:3], d.qvel[:3], quat, rate_dot, rate, thrust)
    poses = jnp.concatenate([poses, d.qpos[None, :7]]).astype(jnp.float32)
    return jax.tree.map(lambda x: x.astype(jnp.float32), new), hit, (poses[:, :3], poses[:, 3:7])


def _full_step_jax(params, state, thrust_ref, rate_ref, gate, substeps, dt_p, collisions):
    loop = inner_loop(params, dt_p)
    g = jnp.array([0.0, 0.0, GRAVITY], jnp.float32)

    def substep(carry, _):
        s, hit = carry
        rate_dot, rate, thrust = loop.step(s.rate_dot, s.rate, s.thrust, rate_ref, thrust_ref)
        acc = qm.quat_to_rot(s.quat)[:, 2] * thrust / params.mass - g
        vel = s.vel + acc * dt_p
        pos = s.pos + s.vel * dt_p + 0.5 * acc * dt_p**2
        qdot = 0.5 * qm.quat_mul(s.quat, jnp.concatenate([jnp.zeros(1), rate]))
        quat = qm.normalize(s.quat + qdot * dt_p)
        if collisions:
            hit = hit | box_gate_collision(pos, quat, gate)
        return (QuadState(pos, vel, quat, rate_dot, rate, thrust), hit), (pos, quat)

    init_hit = box_gate_collision(state.pos, state.quat, gate) if collisions else jnp.array(False)
    (s, hit), (pos, quat) = jax.lax.scan(substep, (state, init_hit), None, length=substeps)
    poses = (jnp.concatenate([state.pos[None], pos]), jnp.concatenate([state.quat[None], quat]))
    return s, hit, poses


def full_step(
    params: PlantParams,
    state: QuadState,
    action,
    gate: Gate,
    backend: str = "mjx",
    substeps: int = SUBSTEPS,
    dt: float = DT_CONTROL,
    collisions: bool = True,
):
    """One control step of the full model: ``substeps`` physics steps under a zero-order-hold action.

    Args:
      params: plant parameters (static).
      state: QuadState, unbatched (vmap for batches).
      action: (4,) in [-1, 1]: thrust, roll/pitch/yaw rate commands.
      gate: Gate of the environment.
      backend: "mjx" (MuJoCo MJX, contacts) or "jax" (the paper's equations, analytic OBB test).
      substeps: N physics substeps; dt / N is the physics interval.
      collisions: detect collisions (False returns collided = False and skips the work).
    Returns:
      (QuadState after the step, collided: bool () at any substep pose, start and end included).
    """
    new, hit, _ = _run_full(params, state, action, gate, backend, substeps, dt, collisions)
    return new, hit


def _run_full(params, state, action, gate, backend, substeps, dt, collisions):
    """Checked inputs, then (QuadState, hit, (pos (N+1, 3), quat (N+1, 4))) of the chosen backend."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    check_state(state)
    check_action(action)
    thrust_ref, rate_ref = action_to_refs(params, jnp.clip(action, -1.0, 1.0))
    fn = _full_step_mjx if backend == "mjx" else _full_step_jax
    return fn(params, state, thrust_ref, rate_ref, gate, substeps, dt / substeps, collisions)


def full_step_poses(
    params: PlantParams,
    state: QuadState,
    action,
    gate: Gate,
    backend: str = "mjx",
    substeps: int = SUBSTEPS,
    dt: float = DT_CONTROL,
):
    """``full_step`` without its collision work, returning instead the poses that ``full_step`` checks:
    (QuadState, pos (N+1, 3), quat (N+1, 4)): the start pose of every substep, then the final pose.
    ``collision_at_poses`` on them gives ``full_step``'s flag; ``batch_collisions`` does it for a batch,
    computing contacts only for the worlds near their gate."""
    new, _, (pos, quat) = _run_full(params, state, action, gate, backend, substeps, dt, False)
    return new, pos, quat


def collision_at_poses(
    pos, quat, gate: Gate, backend: str = "mjx", params: PlantParams = PlantParams(), dt: float = DT_CONTROL / SUBSTEPS
):
    """Whether the drone collides with the gate at any of the poses pos (P, 3), quat (P, 4) (one world)."""
    _check_shape("pos", pos, (pos.shape[0], 3))
    _check_shape("quat", quat, (pos.shape[0], 4))
    if backend == "jax":
        return jnp.any(jax.vmap(lambda p, q: box_gate_collision(p, q, gate))(pos, quat))
    return jnp.any(jax.vmap(lambda p, q: _mjx_penetrating(params, p, q, gate, dt))(pos, quat))


@functools.lru_cache(maxsize=16)
def gate_bound_radius(shape: str) -> float:
    """Radius of a sphere about the opening centre that holds the whole frame of a gate ``shape`` [m]."""
    pieces = _frame_pieces_yz(shape, _opening_yz(shape))
    return float(np.sqrt(np.max(np.sum(pieces**2, -1)) + HALF_THICKNESS**2))


def batch_collisions(
    pos,
    quat,
    gates: Gate,
    capacity: int,
    backend: str = "mjx",
    params: PlantParams = PlantParams(),
    dt: float = DT_CONTROL / SUBSTEPS,
    active=None,
):
    """Collision flags (E,) of a batch of worlds at their poses pos (E, P, 3), quat (E, P, 4).

    Broad phase (``_maybe_near``, from each world's first and last pose): a world whose path keeps the drone's
    bounding sphere clear of the frame's bounding sphere, or its centroid on one side of the gate plane further than
    the box's half diagonal plus the slab's half thickness, cannot collide. Contacts are computed for at most ``capacity`` worlds that fail this test,
    gathered into a fixed-size batch; when more worlds than that are near their gates, for all of them
    (the same flags, at the ungated cost). Exact either way: the broad phase only skips worlds that
    cannot touch. ``active`` (E,) bool, optional: worlds whose flag is not needed (finished episodes of an
    evaluation) count as far and get False.

    Under ``jax.vmap`` (several seeds, each with its own batch of worlds) the mapped axis is folded into the world
    batch, with ``capacity`` times the axis size: a plain vmap would turn the broad phase's ``lax.cond`` into a
    select that computes the contacts of every world."""
    if active is None:
        active = jnp.ones(pos.shape[0], bool)
    flags = jax.custom_batching.custom_vmap(
        lambda p, q, g, a: _batch_collisions(p, q, g, capacity, backend, params, dt, a)
    )

    @flags.def_vmap
    def _fold(axis_size, in_batched, p, q, g, a):  # (S, E, ...) -> (S·E, ...) -> flags (S, E)
        p, q, g, a = jax.tree.map(
            lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + x.shape), (p, q, g, a), tuple(in_batched)
        )
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
        hit = batch_collisions(
            flat(p), flat(q), jax.tree.map(flat, g), capacity * axis_size, backend, params, dt, flat(a)
        )
        return hit.reshape(axis_size, -1), True

    return flags(pos, quat, gates, active)


def _batch_collisions(pos, quat, gates: Gate, capacity: int, backend: str, params: PlantParams, dt: float, active):
    near = _maybe_near(pos, gates, params, dt * (pos.shape[1] - 1)) & active
    return _narrow_phase(pos, quat, gates, near, capacity, backend, params, dt)


def _maybe_near(pos, gates: Gate, params: PlantParams, span: float):
    """(E,) False for the worlds whose drone cannot touch the frame at any of the poses pos (E, P, 3), which span
    ``span`` seconds of flight; True for the rest (and for non-finite poses).

    Only the first and last pose are read: with the acceleration bounded by a_max = thrust_max / m + g (the contacts
    never push), the path between them stays within a_max·span²/8 of the straight chord. A world is far if the chord,
    widened by that, keeps the drone's bounding sphere clear of the frame's, or stays on one side of the slab of
    half-thickness (box half-diagonal + frame half-thickness) about the gate plane."""
    a_max = params.thrust_max / params.mass + GRAVITY
    bow = a_max * span**2 / 8.0 + 1e-3  # path's distance from the chord, and a millimetre for rounding
    half_diag = float(np.linalg.norm(DRONE_HALF))
    p0, p1 = pos[:, 0] - gates.center, pos[:, -1] - gates.center  # (E, 3) about the opening centre
    chord = jnp.sqrt(jnp.sum((p1 - p0) ** 2, -1))
    # every point of the chord lies within half its length of an end
    reach = half_diag + gate_bound_radius(gates.name) + 0.01 + 0.5 * chord + bow
    d2 = jnp.minimum(jnp.sum(p0**2, -1), jnp.sum(p1**2, -1))
    sphere_far = d2 > reach**2
    normal = jax.vmap(lambda q: qm.quat_to_rot(q)[:, 0])(gates.quat)  # (E, 3) the gate planes' normals
    x0, x1 = jnp.sum(p0 * normal, -1), jnp.sum(p1 * normal, -1)
    slab = half_diag + HALF_THICKNESS + 0.01 + bow
    slab_far = (jnp.minimum(x0, x1) > slab) | (jnp.maximum(x0, x1) < -slab)
    return ~(sphere_far | slab_far)


def _narrow_phase(pos, quat, gates: Gate, near, capacity: int, backend: str, params: PlantParams, dt: float):
    """Contact flags (E,) of the worlds flagged ``near`` (E,), computed in the smallest gathered batch that holds
    them all; the other worlds get False."""
    e = pos.shape[0]
    collide = jax.vmap(lambda p, q, g: collision_at_poses(p, q, g, backend, params, dt))
    k = int(min(max(capacity, 1), e))

    def gated(size):
        def run(_):
            idx = jnp.argsort(~near, stable=True)[:size]  # the near worlds first
            sub = jax.tree.map(lambda x: x[idx], gates)
            hit = collide(pos[idx], quat[idx], sub) & near[idx]
            return jnp.zeros(e, bool).at[idx].set(hit)

        return run

    def every(_):
        return collide(pos, quat, gates) & near

    if k >= e:
        return every(None)
    # the smallest batch that holds every near world: none (the common case away from the gates), for the pure-JAX
    # test a thirty-second or an eighth of the worlds, the capacity, or all of them (MJX's contacts take long to
    # compile, so MJX gets the capacity alone)
    small = (min(max(e // 32, 1), k), min(max(e // 8, 1), k)) if backend == "jax" else ()
    sizes = sorted({*small, k})
    branches = [lambda _: jnp.zeros(e, bool)] + [gated(n) for n in sizes] + [every]
    count = jnp.sum(near)
    index = jnp.searchsorted(jnp.array([0] + sizes), count, side="left")
    return jax.lax.switch(index, branches, None)


def surrogate_step(params: PlantParams, state: QuadState, action, dt: float = DT_CONTROL) -> QuadState:
    """SPEC §4.3: one Δt_c step with T = T_ref, ω = ω_ref, semi-implicit Euler, first-order quaternion."""
    check_state(state)
    _check_shape("action", action, (4,))
    thrust_ref, rate_ref = action_to_refs(params, action)
    acc = qm.quat_to_rot(state.quat)[:, 2] * thrust_ref / params.mass - jnp.array([0.0, 0.0, GRAVITY])
    vel = state.vel + acc * dt
    pos = state.pos + vel * dt
    qdot = 0.5 * qm.quat_mul(state.quat, jnp.concatenate([jnp.zeros(1, rate_ref.dtype), rate_ref]))
    quat = qm.normalize(state.quat + qdot * dt)
    return QuadState(pos, vel, quat, jnp.zeros_like(rate_ref), rate_ref, thrust_ref)


def align(x_sim: QuadState, x_full: QuadState) -> QuadState:
    """State alignment x = x_sim + sg(x_full - x_sim): value of x_full, gradient of x_sim.

    Written as sg(x_full) + (x_sim - sg(x_sim)), which is the same map in exact arithmetic and returns
    x_full bit for bit in floating point (x_sim - x_sim is exactly 0)."""
    sg = jax.lax.stop_gradient
    return jax.tree.map(lambda s, f: sg(f) + (s - sg(s)), x_sim, x_full)
