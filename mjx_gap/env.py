"""The gap-traversal task: single-world reset/step, rewards, observations, success (SPEC §5-§7).

``GapEnv(config).reset(key) -> State`` and ``.step(state, action) -> State`` act on ONE world; callers
vmap and jit (``VecEnv`` does both and auto-resets). Each step evaluates the full model (MJX or pure JAX)
under stop-gradient and the differentiable surrogate, and carries the aligned state
``x = x_sim + sg(x_full - x_sim)``; rewards and observations are differentiable functions of it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from mjx_gap import math as qm
from mjx_gap.geometry import SHAPES, Gate, obb_corners, point_in_opening
from mjx_gap.groups import replace
from mjx_gap.physics import (
    BACKENDS,
    QuadState,
    align,
    batch_collisions,
    collision_at_poses,
    full_step_poses,
    surrogate_step,
)
from mjx_gap.plant import GRAVITY, PlantParams
from mjx_gap.render import FORWARD_CAMERA, TWO_CAMERAS, render_masks

PRIVILEGED_DIM = 29
LOWDIM_DIM = 12
LOWDIM_GAIN = 10.0
CLEAR_DEPTH = 0.1  # r_clear's protrusion saturates at the bar width [m]: a corner past it clears the frame (a miss)
MARGIN_MODES = ("speed", "paper")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The reward (SPEC §6): the terms' weights and widths, the margin's form and the one-time penalties of the
    first task."""

    w_prog: float = 1.0
    """Weight of r_prog, the velocity towards the target (SPEC §6)."""
    w_align: float = 8.0
    """Weight of r_align, the attitude alignment near the gate (SPEC §6)."""
    w_margin: float = 12.0
    """Weight of r_margin, the corners' clearance margin (SPEC §6)."""
    w_hover: float = 10.0
    """Weight of r_hover, holding at the goal after P (SPEC §6)."""
    w_action: float = 0.01
    """Weight of r_action, the action and action-change cost (SPEC §6)."""
    w_collision: float = 0.0
    """Penalty of a collision (or a terminating miss): once, at the termination, with ``collision_terminates``;
    otherwise at every control step in contact. 0 by SPEC's revision (no jumps in the reward)."""
    w_crash: float = 0.0
    """One-time penalty for the other terminations (floor, out of bounds, non-finite); 0 by SPEC's revision."""
    w_clear: float = 10.0
    """Weight of the continuous clearance cost r_clear = −Σ_j d·tanh(max(−m_j, 0)/d) · exp(−(c^g_{j,x}/σ_clear)²)
    · max(‖v‖, 1 m/s), m_j the clearance of OBB corner j to the opening's edges (negative: protruding), d the bar
    width 0.1 m (a corner further out passes beside the frame: a miss, charged as a deep touch). It is the
    depth by which the box sticks out of the opening, summed over corners, per metre flown near the gate plane, so
    a touch costs the same at any speed; its gradient is in the gate plane (align and centre, not back off). The audit
    ranks every clean pass above every touching one at 1-8 m/s already without it, so side-by-side QPG runs set the
    weight (docs/DEVIATIONS.md, R2)."""
    sigma_clear: float = 0.1
    """Width of r_clear's window about the gate plane [m] (the slab is ±0.025 m; the box's half length 0.18 m)."""
    margin: str = "speed"
    """"speed": paper margin × clip(v^g_x / v_ref, 0, 1) × sg(1 - P) (default); "paper": as written."""
    v_ref: float = 5.0
    """Forward speed at which the speed-weighted margin pays in full [m/s]."""
    w_center: float = 0.0
    """Weight of the optional centring term r_center = −‖p^g_yz‖² · exp(−(p^g_x/σ_c)²) · sg(1 − P) (0: off)."""
    sigma_center: float = 1.0
    """σ_c of the centring term [m]."""
    sigma_x: float = 0.6
    """σ_x of the gate-plane window of r_align and r_margin [m] (SPEC §6)."""
    sigma_p: float = 0.25
    """σ_p of r_hover's distance term [m] (SPEC §6)."""
    sigma_v: float = 0.5
    """σ_v of r_hover's speed term [m/s] (SPEC §6)."""

    def __post_init__(self):
        if self.margin not in MARGIN_MODES:
            raise ValueError(f"margin must be one of {MARGIN_MODES}, got {self.margin!r}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Task configuration; every default is SPEC's value (§4-§8) or a recorded deviation (docs/DEVIATIONS.md)."""

    physics: str = "mjx"
    """Full-model backend: "mjx" (MuJoCo MJX contacts) or "jax" (paper equations, analytic OBB test)."""
    params: PlantParams = PlantParams()
    """Plant parameters (nominal by default; PlantParams.revised() for the plant revision)."""
    reward: RewardConfig = RewardConfig()
    """The reward's weights and shapes (SPEC §6)."""
    episode_steps: int = 500
    """Control steps per episode (5 s at 100 Hz)."""
    dt: float = 0.01
    """Control interval Δt_c [s]."""
    substeps: int = 10
    """Physics substeps N per control step."""
    gate_shape: str = "rectangle"
    """Opening shape: rectangle, ellipse, trapezoid or triangle."""
    gate_z: tuple[float, float] = (1.2, 1.6)
    """Gate centre height range z_g [m] (SPEC §5)."""
    gate_roll_max: float = math.radians(90.0)
    """Gate roll range ±[rad]; lower it for a training curriculum (evaluation uses the full range)."""
    gate_roll_values: tuple[float, ...] = ()
    """If set, gate roll is drawn from these values [rad] instead (the ``real`` suite: ±45/60/70/80°)."""
    gate_yaw_max: float = math.radians(20.0)
    """Gate yaw range ±[rad] (SPEC §5)."""
    start_distance: tuple[float, float] = (1.5, 2.5)
    """Start distance d in front of the gate [m], along the gate's yawed axis (SPEC §5)."""
    start_lateral: float = 0.5
    """Start lateral offset range ±y0 [m] (SPEC §5)."""
    start_vertical: float = 0.3
    """Start vertical offset range ±z0 [m] (SPEC §5)."""
    start_speed: float = 0.2
    """Start velocity range ± per axis [m/s] (SPEC §5)."""
    start_yaw_dev: float = math.radians(15.0)
    """Start yaw range about the gate's yaw ±[rad] (SPEC §5)."""
    start_tilt: float = math.radians(5.0)
    """Start roll and pitch range ±[rad] (SPEC §5)."""
    goal_offset: float = 1.5
    """Goal distance past the gate centre along its axis [m] (SPEC §5)."""
    start_near_gate: float = 0.0
    """Training curriculum: probability that an episode starts in front of the opening on its axis (by default
    0.4-1.0 m, ±2 cm), aligned with the gate and moving through it (1.0-2.5 m/s), so the critic sees clean passes early.
    Evaluation uses 0 (``full_distribution``)."""
    near_gate_distance: tuple[float, float] = (0.4, 1.0)
    """Distance range in front of the opening of the near-gate starts [m]."""
    near_gate_lateral: float = 0.02
    """Lateral offset range ± of the near-gate starts [m]."""
    near_gate_speed: tuple[float, float] = (1.0, 2.5)
    """Speed range through the opening of the near-gate starts [m/s]."""
    near_gate_ballistic: float = 0.0
    """Probability that a near-gate start is ballistic: thrust state 0, started ½·g·t_c² below the axis and rising at
    g·t_c (t_c = distance / speed), so that the free-fall parabola has its apex at the opening's centre; a rolled
    drone then passes if it keeps its thrust low until through (gravity is the only force, and it is planned for)."""
    near_gate_roll_slack: float = 0.0
    """The near-gate starts' drone roll falls short of the gate's by up to this much [rad] (0: fully aligned). A
    drone rolled like a steep gate cannot hold its line (gravity pulls it across the opening); one rolled just
    enough to fit (the tolerance is 22.8°) drifts far less, so these starts show the critic passes that work."""
    start_past_gate: float = 0.0
    """Training curriculum: probability that an episode starts already past the gate (0.3-2.0 m beyond it,
    lateral and vertical offsets as above, P = 1, counted as a clean crossing), so the critic sees the
    value of the hover phase before the policy reaches it. Evaluation uses 0 (``full_distribution``)."""
    collision_terminates: bool = False
    """A collision ends the episode (SPEC's first version). False (SPEC's revision): ``collided`` latches and the
    flight goes on through the frame, whose contacts only detect; success is decided as before."""
    miss_terminates: bool = False
    """Crossing the gate plane with the centroid outside the opening (flying around the frame) ends the episode
    with the collision penalty, as a collision would. Off by SPEC's revision: ``w_clear`` charges a flight around
    the frame continuously (its corners pass the gate plane far outside the opening)."""
    z_min: float = 0.05
    """Termination below this height [m] (SPEC §5)."""
    max_distance: float = 4.0
    """Termination beyond this distance from the gate centre [m] (SPEC §5)."""
    goal_tolerance: float = 0.3
    """Success: the distance to the goal at which the drone counts as holding it [m] (SPEC §5)."""
    goal_hold_steps: int = 100
    """Success: the control steps at the episode's end for which it must hold the goal (SPEC §5)."""
    # observations (SPEC §7, §8)
    accel_noise: float = 0.0
    """Accelerometer noise σ [m/s²]."""
    visual: bool = False
    """Also compute the visual observation (mask + low-dim values)."""
    cameras: str = "two"
    """Visual rig: "two" (SPEC §8) or "forward" (single-camera ablation)."""
    lowdim_prev_action: bool = True
    """The visual observation's low-dim values include the previous action (SPEC §10). False: those four values are
    zero (the shape kept), an ablation against imitation's copy-the-last-action shortcut (docs/DEVIATIONS.md)."""
    # batched stepping (VecEnv)
    collision_capacity: float = 0.25
    """Fraction of a batch (VecEnv, evaluation) whose contacts are computed per step: worlds whose drone cannot reach
    the frame (bounding spheres apart at every substep pose) are skipped, up to this many near ones are gathered and
    tested; if more are near, all are tested. The flags equal those of 0 (test every world, per-world ``step``);
    only the work differs: most worlds are far from their gates at any step, and the contact test dominates a
    step's cost."""
    grad_model: str = "surrogate"
    """What the gradient of a step goes through: "surrogate" (the paper's simplified model, joined to the full model's
    state by alignment) or "full" (an ablation: the pure-JAX full model itself, every substep). "full" takes effect
    with physics="jax" only (MJX is not differentiated); the states are the same either way, so a run trained with it
    evaluates with MJX unchanged, and the QPG trainer refuses "full" with physics="mjx"."""

    def __post_init__(self):
        if self.grad_model not in ("surrogate", "full"):
            raise ValueError(f"grad_model must be 'surrogate' or 'full', got {self.grad_model!r}")
        if self.physics not in BACKENDS:
            raise ValueError(f"physics must be one of {BACKENDS}, got {self.physics!r}")
        if self.gate_shape not in SHAPES:
            raise ValueError(f"gate_shape must be one of {SHAPES}, got {self.gate_shape!r}")
        if self.cameras not in ("two", "forward"):
            raise ValueError(f"cameras must be 'two' or 'forward', got {self.cameras!r}")
        if self.episode_steps < self.goal_hold_steps:
            raise ValueError("episode_steps must be at least goal_hold_steps")
        if not 0.0 <= self.collision_capacity <= 1.0:
            raise ValueError(f"collision_capacity must be in [0, 1], got {self.collision_capacity}")

    @property
    def rig(self):
        return TWO_CAMERAS if self.cameras == "two" else FORWARD_CAMERA


EnvConfig.GROUPS = {"reward": RewardConfig}


def make_env(**fields) -> EnvConfig:
    """An EnvConfig from SPEC's defaults with ``fields`` changed, the reward's fields by their own names
    (``make_env(physics="jax", w_clear=0.0)``)."""
    return replace(EnvConfig(), **fields)


# SPEC's first version of the task, for the runs made with it and side-by-side comparisons: a collision or a miss
# ends the episode with a one-time penalty of 1,000, any other crash likewise, and no continuous clearance cost
FIRST_TASK = dict(collision_terminates=True, w_collision=1000.0, w_crash=1000.0, miss_terminates=True, w_clear=0.0)

RESET_FIELDS = (
    "gate_z",
    "gate_roll_max",
    "gate_roll_values",
    "gate_yaw_max",
    "start_distance",
    "start_lateral",
    "start_vertical",
    "start_speed",
    "start_yaw_dev",
    "start_tilt",
    "start_past_gate",
    "start_near_gate",
    "near_gate_distance",
    "near_gate_lateral",
    "near_gate_speed",
    "near_gate_roll_slack",
    "near_gate_ballistic",
)


def full_distribution(config: EnvConfig) -> EnvConfig:
    """The config with SPEC §5's full reset distribution (any training curriculum removed): every reset
    field back to its default, the rest (physics, reward, plant, shape) kept."""
    default = EnvConfig()
    return dataclasses.replace(config, **{k: getattr(default, k) for k in RESET_FIELDS})


def limit_gate_roll(config: EnvConfig, roll: float) -> EnvConfig:
    """The config with the gate roll drawn uniformly in ±``roll`` [rad] (a curriculum or a diagnosis, not a
    SPEC suite); any fixed roll values are dropped."""
    return dataclasses.replace(config, gate_roll_max=roll, gate_roll_values=())


@struct.dataclass
class State:
    """One world. Shapes are for a single environment (VecEnv adds a leading (E,))."""

    quad: QuadState
    gate: Gate
    goal: jax.Array  # (3,) goal position
    prev_action: jax.Array  # (4,) u_{k-1}
    step: jax.Array  # () int32 control steps taken
    passed: jax.Array  # () bool, latched traversal indicator P
    clean_cross: jax.Array  # () bool, centroid inside the opening at the crossing
    collided: jax.Array  # () bool, any collision so far
    goal_streak: jax.Array  # () int32 consecutive steps within goal_tolerance
    obs: dict  # "privileged" (29,), and with visual: "mask" (84, W) bool, "lowdim" (12,)
    reward: jax.Array  # () reward of the last step
    done: jax.Array  # () bool terminated | truncated
    terminated: jax.Array  # () bool (value 0 after it)
    truncated: jax.Array  # () bool (bootstrap with the critic)
    metrics: dict  # per-step reward terms and episode outcomes
    key: jax.Array  # (2,) uint32 PRNG key


def roll_error(gate: Gate, quat):
    """Roll of the gate minus roll of the drone about the gate normal [rad], from the drone's z axis seen in the
    gate frame (0 when aligned; for a level drone in front of a gate rolled by φ_g: φ_g)."""
    z = gate.rot().T @ qm.quat_to_rot(quat)[:, 2]
    return jnp.arctan2(z[1], z[2])


class GapEnv:
    """Single-world environment. ``reset`` and ``step`` are pure; the caller vmaps and jits."""

    def __init__(self, config: EnvConfig = EnvConfig()):
        self.config = config

    # ------------------------------------------------------------------ reset
    def sample_gate(self, key, gate_roll_max=None):
        """(Gate, yaw). ``gate_roll_max`` (a traced scalar [rad]) overrides the config's roll range, for a
        curriculum that widens it during training without recompiling."""
        c = self.config
        kz, kr, ky = jax.random.split(key, 3)
        z = jax.random.uniform(kz, (), minval=c.gate_z[0], maxval=c.gate_z[1])
        if c.gate_roll_values:
            vals = jnp.asarray(c.gate_roll_values, jnp.float32)
            roll = vals[jax.random.randint(kr, (), 0, len(c.gate_roll_values))]
        elif gate_roll_max is not None:
            roll = jax.random.uniform(kr, (), minval=-1.0, maxval=1.0) * jnp.minimum(gate_roll_max, c.gate_roll_max)
        else:
            roll = jax.random.uniform(kr, (), minval=-c.gate_roll_max, maxval=c.gate_roll_max)
        yaw = jax.random.uniform(ky, (), minval=-c.gate_yaw_max, maxval=c.gate_yaw_max)
        return Gate.shape(c.gate_shape, jnp.array([0.0, 0.0, 1.0]) * z, roll, yaw), yaw

    def reset(self, key, gate_roll_max=None, past_gate=None) -> State:
        """A fresh world. ``gate_roll_max``: optional traced roll range [rad], capped at the config's. ``past_gate``:
        optional traced probability of a past-gate start, in place of the config's ``start_past_gate``."""
        c = self.config
        key, kg, kd, ky, kz, kv, ka, kn, kp = jax.random.split(key, 9)
        gate, yaw_g = self.sample_gate(kg, gate_roll_max)
        u = lambda k, lo, hi, shape=(): jax.random.uniform(k, shape, minval=lo, maxval=hi)  # noqa: E731
        kp, kn2 = jax.random.split(kp)
        r_start = jax.random.uniform(kp)
        p_past = c.start_past_gate if past_gate is None else past_gate
        past = r_start < p_past
        near = (r_start >= p_past) & (r_start < p_past + c.start_near_gate)
        d = jnp.where(past, -u(kd, 0.3, 2.0), u(kd, *c.start_distance))
        offset = jnp.stack([-d, u(ky, -c.start_lateral, c.start_lateral), u(kz, -c.start_vertical, c.start_vertical)])
        rz = qm.quat_to_rot(qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), yaw_g))
        pos = gate.center + rz @ offset
        vel = u(kv, -c.start_speed, c.start_speed, (3,))
        ang = jax.random.uniform(ka, (3,), minval=-1.0, maxval=1.0)
        quat = qm.euler_quat(ang[0] * c.start_tilt, ang[1] * c.start_tilt, yaw_g + ang[2] * c.start_yaw_dev)
        # curriculum start on the gate axis, aligned with the gate, coasting towards the opening
        kn_d, kn_y, kn_v = jax.random.split(kn2, 3)
        g_rot = gate.rot()
        lat = c.near_gate_lateral
        near_local = jnp.stack([-u(kn_d, *c.near_gate_distance), u(kn_y, -lat, lat), 0.0])
        near_speed = u(kn_v, *c.near_gate_speed)
        pos = jnp.where(near, gate.center + g_rot @ near_local, pos)
        vel = jnp.where(near, g_rot[:, 0] * near_speed, vel)
        g_roll = qm.roll_pitch(gate.quat)[0]
        shortfall = jnp.sign(g_roll) * jnp.minimum(jnp.abs(g_roll), c.near_gate_roll_slack)
        near_quat = qm.quat_mul(gate.quat, qm.axis_angle_quat(jnp.array([1.0, 0.0, 0.0]), -shortfall))
        quat = jnp.where(near, near_quat, quat)
        kn_b = jax.random.fold_in(kn_v, 1)
        ballistic = near & (jax.random.uniform(kn_b) < c.near_gate_ballistic)
        t_cross = -near_local[0] / near_speed
        up = jnp.array([0.0, 0.0, 1.0])  # apex of the parabola at the crossing: start ½ g t_c² low, rising at g t_c
        pos = jnp.where(ballistic, pos - up * 0.5 * GRAVITY * t_cross**2, pos)
        vel = jnp.where(ballistic, vel + up * GRAVITY * t_cross, vel)
        quad = QuadState.at_rest(pos, quat, c.params).replace(vel=vel)
        quad = quad.replace(thrust=jnp.where(ballistic, 0.0, quad.thrust))
        goal = gate.center + rz @ jnp.array([c.goal_offset, 0.0, 0.0])
        hover = jnp.asarray(c.params.hover_action)
        f = jnp.array(False)
        zero = jnp.zeros(())
        state = State(
            quad=quad,
            gate=gate,
            goal=goal,
            prev_action=hover,
            step=jnp.zeros((), jnp.int32),
            passed=past,
            clean_cross=past,
            collided=f,
            goal_streak=jnp.zeros((), jnp.int32),
            obs={},
            reward=zero,
            done=f,
            terminated=f,
            truncated=f,
            metrics=self._zero_metrics(),
            key=key,
        )
        return state.replace(obs=self.observe(state, kn))

    def _zero_metrics(self):
        names = (
            "r_prog",
            "r_align",
            "r_margin",
            "r_hover",
            "r_action",
            "r_center",
            "r_clear",
            "r_collision",
            "r_crash",
            "speed",
        )
        flags = ("traversed", "clean", "collision", "crashed_floor", "out_of_bounds", "nonfinite", "missed", "success")
        m = {k: jnp.zeros(()) for k in names}
        m.update({k: jnp.array(False) for k in flags})
        m["pass_step"] = jnp.full((), -1, jnp.int32)
        m["roll_error_at_gate"] = jnp.full((), jnp.nan, jnp.float32)  # strong type: a fixed point of step
        return m

    # -------------------------------------------------------------- observe
    def observe(self, state: State, key) -> dict:
        """Observations of ``state`` (differentiable in state.quad)."""
        c = self.config
        q = state.quad
        r = qm.quat_to_rot(q.quat)
        acc_b = jnp.stack([jnp.zeros_like(q.thrust), jnp.zeros_like(q.thrust), q.thrust / c.params.mass])
        if c.accel_noise > 0:
            acc_b = acc_b + c.accel_noise * jax.random.normal(key, (3,))
        v_b = q.vel @ r
        corners = bounding_corners(state.gate)  # (4, 3) world
        corners_b = (corners - q.pos) @ r
        goal_b = (state.goal - q.pos) @ r
        priv = jnp.concatenate([v_b, q.quat, acc_b, corners_b.reshape(-1), goal_b, state.prev_action])
        obs = {"privileged": priv}
        if c.visual:
            roll, pitch = qm.roll_pitch(q.quat)
            prev = state.prev_action if c.lowdim_prev_action else jnp.zeros_like(state.prev_action)
            low = jnp.concatenate([jnp.stack([roll, pitch]), acc_b, goal_b, prev]) * LOWDIM_GAIN
            obs["lowdim"] = low
            obs["mask"] = render_masks(jax.lax.stop_gradient(q.pos), jax.lax.stop_gradient(q.quat), state.gate, c.rig)
        return obs

    # ----------------------------------------------------------------- reward
    def reward_terms(self, quad: QuadState, gate: Gate, goal, passed, action, prev_action):
        """The five reward terms of SPEC §6 on the post-step state. ``passed`` is P after the step."""
        c = self.config
        p_before = 1.0 - jax.lax.stop_gradient(passed.astype(jnp.float32))
        p_after = 1.0 - p_before
        target = jnp.where(passed, goal, gate.center)
        to_target = qm.normalize(target - quad.pos)
        r_prog = jnp.dot(quad.vel, jax.lax.stop_gradient(to_target))
        p_g = gate.to_gate_frame(quad.pos)
        gauss_x = jnp.exp(-((p_g[0] / c.reward.sigma_x) ** 2))
        z_g = gate.rot().T @ qm.quat_to_rot(quad.quat)[:, 2]
        r_align = -(z_g[0] ** 2 + z_g[1] ** 2) * gauss_x * p_before
        corners_g = gate.to_gate_frame(obb_corners(quad.pos, quad.quat))  # (8, 3)
        half_w, half_h = _half_extent(gate)
        m = jnp.minimum(half_w - jnp.abs(corners_g[:, 1]), half_h - jnp.abs(corners_g[:, 2]))
        sigma_m = 0.5 * half_h
        margin = jnp.sum(jnp.tanh(m / sigma_m) * jnp.exp(-((corners_g[:, 0] / c.reward.sigma_x) ** 2)))
        if c.reward.margin == "speed":
            v_gx = jnp.dot(gate.rot()[:, 0], quad.vel)
            margin = margin * jnp.clip(v_gx / c.reward.v_ref, 0.0, 1.0) * p_before
        d_goal = qm.safe_norm(goal - quad.pos)
        r_hover = (
            jnp.exp(-((d_goal / c.reward.sigma_p) ** 2) - (qm.safe_norm(quad.vel) / c.reward.sigma_v) ** 2) * p_after
        )
        r_action = -jnp.sum(action**2) - jnp.sum((action - prev_action) ** 2)
        r_center = -jnp.sum(p_g[1:] ** 2) * jnp.exp(-((p_g[0] / c.reward.sigma_center) ** 2)) * p_before
        window = jnp.exp(-((corners_g[:, 0] / c.reward.sigma_clear) ** 2))
        protrusion = CLEAR_DEPTH * jnp.tanh(jnp.maximum(-m, 0.0) / CLEAR_DEPTH)  # saturates past the frame's bars
        r_clear = -jnp.sum(protrusion * window) * jnp.maximum(qm.safe_norm(quad.vel), 1.0)
        return {
            "r_prog": r_prog,
            "r_align": r_align,
            "r_margin": margin,
            "r_hover": r_hover,
            "r_action": r_action,
            "r_center": r_center,
            "r_clear": r_clear,
        }

    def total_reward(self, terms, collided, crashed=None):
        """Weighted sum of the terms, minus the one-time penalties of a collision or another crash."""
        c = self.config
        r = (
            c.reward.w_prog * terms["r_prog"]
            + c.reward.w_align * terms["r_align"]
            + c.reward.w_margin * terms["r_margin"]
            + c.reward.w_hover * terms["r_hover"]
            + c.reward.w_action * terms["r_action"]
            + c.reward.w_center * terms["r_center"]
            + c.reward.w_clear * terms["r_clear"]
        )
        r = r - c.reward.w_collision * collided.astype(r.dtype)
        if crashed is not None:
            r = r - c.reward.w_crash * (crashed & ~collided).astype(r.dtype)
        return r

    # ------------------------------------------------------------------- step
    def step(self, state: State, action) -> State:
        """Advance one control step. action: (4,) in [-1, 1] (differentiable through the surrogate)."""
        c = self.config
        x_sim, x_full, pos, quat = self.advance(state, action)
        sg = jax.lax.stop_gradient
        hit = collision_at_poses(sg(pos), sg(quat), state.gate, c.physics, c.params, c.dt / c.substeps)
        return self.finish_step(state, action, x_sim, x_full, hit)

    def advance(self, state: State, action):
        """The physics of ``step`` without collision detection: (x_sim, x_full, pos (N+1, 3), quat (N+1, 4)),
        the poses at which ``step`` would test for collisions (``VecEnv`` tests them batched, near gates only)."""
        c = self.config
        _check_action(action)
        sg = jax.lax.stop_gradient
        if c.grad_model == "full" and c.physics == "jax":  # the full model's own gradient (alignment: identity)
            x_full, pos, quat = full_step_poses(c.params, state.quad, action, state.gate, c.physics, c.substeps, c.dt)
            return x_full, x_full, sg(pos), sg(quat)
        x_sim = surrogate_step(c.params, state.quad, action, c.dt)
        x_full, pos, quat = full_step_poses(
            c.params, sg(state.quad), sg(action), state.gate, c.physics, c.substeps, c.dt
        )
        return x_sim, x_full, pos, quat

    def finish_step(self, state: State, action, x_sim: QuadState, x_full: QuadState, hit) -> State:
        """The rest of ``step`` once the physics (x_sim, x_full) and the collision flag ``hit`` are known."""
        c = self.config
        x = state.quad
        sg = jax.lax.stop_gradient
        x_new = align(x_sim, x_full)

        gate = state.gate
        # traversal: first control step whose post-step centroid has p^g_x >= 0; crossing point interpolated
        x0 = sg(gate.to_gate_frame(x.pos))
        x1 = sg(gate.to_gate_frame(x_new.pos))
        crossing = (~state.passed) & (x1[0] >= 0.0)
        t = jnp.clip(-x0[0] / jnp.where(x1[0] - x0[0] > 1e-9, x1[0] - x0[0], 1.0), 0.0, 1.0)
        inside = point_in_opening((x0 + t * (x1 - x0))[1:], gate)
        passed = state.passed | crossing
        clean_cross = jnp.where(crossing, inside, state.clean_cross)
        collided = state.collided | hit

        finite = x_new.is_finite() & jnp.all(jnp.isfinite(action))
        x_new = jax.tree.map(lambda v: jnp.where(finite, v, sg(jnp.nan_to_num(v))), x_new)
        dist_gate = qm.safe_norm(sg(x_new.pos) - gate.center)
        floor = x_new.pos[2] < c.z_min
        oob = dist_gate > c.max_distance
        crashed = floor | oob | ~finite
        missed = crossing & ~inside  # the centroid crossed the gate plane outside the opening
        penalised = hit | (missed & c.miss_terminates)
        terminated = (hit & c.collision_terminates) | (missed & c.miss_terminates) | crashed
        terms = self.reward_terms(x_new, gate, state.goal, passed, action, state.prev_action)
        reward = self.total_reward(terms, penalised, crashed)
        reward = jnp.where(finite, reward, -c.reward.w_crash)

        step = state.step + 1
        truncated = (step >= c.episode_steps) & ~terminated
        d_goal = qm.safe_norm(sg(x_new.pos) - state.goal)
        streak = jnp.where(d_goal < c.goal_tolerance, state.goal_streak + 1, 0)
        clean = passed & clean_cross & ~collided
        success = truncated & clean & (streak >= c.goal_hold_steps)

        metrics = dict(terms)
        metrics.update(
            r_collision=-c.reward.w_collision * penalised.astype(jnp.float32),
            r_crash=-c.reward.w_crash * (crashed & ~penalised).astype(jnp.float32),
            speed=qm.safe_norm(sg(x_new.vel)),
            traversed=passed,
            clean=clean,
            collision=collided,
            crashed_floor=floor,
            out_of_bounds=oob,
            nonfinite=~finite,
            missed=missed,
            success=success,
            pass_step=jnp.where(crossing, step, state.metrics["pass_step"]),
            # gate roll minus drone roll about the gate normal [rad] at the first crossing or the termination,
            # whichever comes first (NaN before): > 0 for a gate rolled positively means under-rolled
            roll_error_at_gate=jnp.where(
                jnp.isnan(state.metrics["roll_error_at_gate"]) & (crossing | terminated),
                roll_error(gate, sg(x_new.quat)),
                state.metrics["roll_error_at_gate"],
            ),
        )
        new = state.replace(
            quad=x_new,
            prev_action=jnp.where(jnp.isfinite(action), action, 0.0),
            step=step,
            passed=passed,
            clean_cross=clean_cross,
            collided=collided,
            goal_streak=streak,
            reward=reward,
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            metrics=metrics,
        )
        key, kn = jax.random.split(state.key)
        return new.replace(key=key, obs=self.observe(new, kn))


def _check_action(action):
    if jnp.shape(action) != (4,):
        raise ValueError(f"action must have shape (4,) for one world (vmap for batches), got {jnp.shape(action)}")


def bounding_corners(gate: Gate):
    """(4, 3) world corners of the opening's axis-aligned bounding rectangle in the gate plane (the
    rectangle's own corners for the SPEC gate), ordered like Gate.rectangle's."""
    hw, hh = _half_extent(gate)
    yz = jnp.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]]) * jnp.stack([hw, hh])
    local = jnp.concatenate([jnp.zeros((4, 1)), yz], -1)
    return gate.center + local @ gate.rot().T


def _half_extent(gate: Gate):
    """Half width and half height of the opening (its bounding rectangle)."""
    c = gate.corners_yz
    return 0.5 * (jnp.max(c[:, 0]) - jnp.min(c[:, 0])), 0.5 * (jnp.max(c[:, 1]) - jnp.min(c[:, 1]))


class VecEnv:
    """A batch of E worlds with auto-reset. ``step`` returns (state after reset, pre-reset step state)."""

    def __init__(self, env: GapEnv, num_envs: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.env = env
        self.num_envs = num_envs

    def reset(self, key, desync: bool = False, gate_roll_max=None, past_gate=None) -> State:
        """Reset all worlds. ``desync`` draws each world's step counter uniformly in [0, episode_steps), so
        the first episodes end at different times and the batch covers every phase of an episode at every
        iteration (otherwise all worlds start together and a short-horizon learner sees only the approach
        for the first iterations, then only the hover, and so on: highly correlated batches)."""
        k_reset, k_step = jax.random.split(key)
        state = jax.vmap(lambda k: self.env.reset(k, gate_roll_max, past_gate))(
            jax.random.split(k_reset, self.num_envs)
        )
        if desync:
            steps = jax.random.randint(k_step, (self.num_envs,), 0, self.env.config.episode_steps)
            state = state.replace(step=steps.astype(jnp.int32))
        return state

    def step(self, state: State, action, gate_roll_max=None, past_gate=None):
        """action: (E, 4). Returns (next, stepped): ``stepped`` holds the reward, done flags, metrics and the
        pre-reset observation of this step; ``next`` is ``stepped`` with done worlds reset (their gate roll drawn in
        ±``gate_roll_max`` and their past-gate starts with probability ``past_gate`` when given: a curriculum's
        traced values)."""
        if jnp.shape(action) != (self.num_envs, 4):
            raise ValueError(f"action must have shape ({self.num_envs}, 4), got {jnp.shape(action)}")
        stepped = step_batch(self.env, state, action)
        return auto_reset(self.env, stepped, gate_roll_max, past_gate), stepped


def step_batch(env: GapEnv, state: State, action, active=None) -> State:
    """``env.step`` over a batch (leading axis), without resets. With ``collision_capacity > 0`` the physics runs for
    every world and contacts only for those near their gates (``physics.batch_collisions``; same flags). ``active``
    (E,) bool, optional: worlds whose step result will be discarded (their collision flag is then left False)."""
    c = env.config
    n = jax.tree.leaves(state.quad)[0].shape[0]
    capacity = math.ceil(c.collision_capacity * n)
    if capacity <= 0:
        return jax.vmap(env.step)(state, action)
    x_sim, x_full, pos, quat = jax.vmap(env.advance)(state, action)
    sg = jax.lax.stop_gradient
    hit = batch_collisions(sg(pos), sg(quat), state.gate, capacity, c.physics, c.params, c.dt / c.substeps, active)
    return jax.vmap(env.finish_step)(state, action, x_sim, x_full, hit)


def step_frozen(env: GapEnv, state: State, action) -> State:
    """``step_batch`` for whole-episode flights without resets: worlds whose episode has ended (``state.done``) stay
    as they were, and their contacts are not computed. From fresh resets, ``state.done`` is then True from a world's
    last step on, so a scan over ``episode_steps`` of it flies every episode to its end; the pre-step ``done`` marks
    the steps that belong to an episode (``~state.done``) and ``nxt.done & ~state.done`` the step that ends one."""
    nxt = step_batch(env, state, action, active=~state.done)
    done = state.done
    return jax.tree.map(
        lambda old, new: jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), old, new), state, nxt
    )


def auto_reset(env: GapEnv, stepped: State, gate_roll_max=None, past_gate=None) -> State:
    """Replace worlds whose episode ended by fresh resets (batched). Gradients do not cross a reset."""
    keys = jax.vmap(lambda k: jax.random.split(k)[1])(stepped.key)
    fresh = jax.vmap(lambda k: env.reset(k, gate_roll_max, past_gate))(keys)
    done = stepped.done

    def pick(a, b):
        d = done.reshape(done.shape + (1,) * (a.ndim - done.ndim))
        return jnp.where(d, a, b)

    out = jax.tree.map(pick, fresh, stepped)
    # keep the step's reward, flags and metrics visible on the returned state
    return out.replace(
        reward=stepped.reward,
        done=stepped.done,
        terminated=stepped.terminated,
        truncated=stepped.truncated,
        metrics=stepped.metrics,
    )
