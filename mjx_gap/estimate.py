"""The gate's pose and the drone's velocity from the student's inputs alone: the binary masks and the 12 low-dim values.

A model-based reading of the masks, beside the learned ones (``networks.VisualActor``). The student knows its roll
and pitch, its collective thrust (``acc_b``) and the goal in its body frame (``obs["lowdim"]``, env.py), and the goal
lies ``goal_offset`` beyond the gate's centre along the gate's yawed normal, the gate unpitched (SPEC §5). Relative to
the drone the gate then has two unknowns: the drone's yaw measured from the gate's, ψ, and the gate's roll, φ.

- ``fit_pose`` finds (ψ, φ) by Gauss-Newton on the distances of the mask's lit pixels to the outline that
  ``render`` would draw for that pose (the lit pixels lie within half a line width of it, so the fit is sub-pixel);
- ``track`` carries the fit from step to step (a coarse search when the gate first comes into view, then a few
  Gauss-Newton steps from the last estimate) and filters the drone's position relative to the goal, known up to ψ,
  into a velocity (a Kalman filter per axis driven by the known thrust);
- ``privileged`` writes the estimate as SPEC §7's 29-value privileged observation, with the attitude's yaw measured
  from the gate's (no absolute yaw is observable), so that a privileged expert can fly on it
  (``tracking_policy``).

Frame "G": axes of the world turned by the gate's yaw, so that the gate has yaw 0 and pitch 0 and roll φ; the
drone's attitude in G is ``euler_quat(roll, pitch, ψ)``. Positions are relative to the goal. Shapes are for one
world; callers vmap.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.custom_batching
import jax.numpy as jnp

from mjx_gap import math as qm
from mjx_gap.env import LOWDIM_GAIN, bounding_corners
from mjx_gap.geometry import Gate
from mjx_gap.plant import GRAVITY, PlantParams, action_to_refs, inner_loop
from mjx_gap.render import TWO_CAMERAS, CameraRig, clip_edges, points_in_cameras, project

STATE_SIZE = 25
"""Length of the tracker's flat state: [steps, seen, ψ, φ, position (3), velocity (3), covariance pp, pv, vv,
inner-loop rate derivative (3) and rate (3), roll, pitch, thrust [N] (these nine of the step before), covariance of
(ψ, φ): ψψ, ψφ, φφ]."""
LOWDIM_SIZE = 12
_FAR = 10.0  # [px] the distance given to points whose camera sees no edge of the predicted outline
# The tracker's tuning, fixed: the committed tracker and pose-reader baselines use these values.
MIN_POINTS = 8
"""Fewer lit pixels than this over all views: the fit is skipped and the prediction kept."""
HUBER_PX = 1.5
"""Distances beyond this many pixels are down-weighted (Huber), so stray assignments pull little."""
SEARCH_STEP_DEG = (5.0, 10.0)
"""Grid spacing of the coarse search in ψ and φ [deg]."""
SEARCH_STRIDE = 8
"""The coarse search scores every this-many-th of the lit pixels used."""
YAW_SEARCH_DEG = 30.0
"""The coarse search when the gate first comes into view spans ψ within ± this [deg] (at a reset ψ is the start's yaw
deviation from the gate's, within ±15°: SPEC §5)."""
PIXEL_STD = 0.45
"""Standard deviation of a lit pixel's distance to the outline [px] (uniform within half the 1.5-px line)."""
YAW_RATE_STD = 0.002
"""Random walk of ψ's prediction [rad/s] (plant mismatch: the inner loop's rates are predicted, not measured). The dead
reckoning is exact to well below it with MJX as with pure-JAX physics, and a small walk holds ψ where the gate shows
a few pixels of one edge."""
ROLL_RATE_STD = 0.001
"""Random walk of the gate roll [rad/s] (the gate is fixed; numerical slack)."""
YAW_STD0 = 0.5
"""Standard deviation of ψ before the gate is first seen [rad] (ψ = 0 assumed: the start faces the gate)."""
ACCEL_STD = 0.5
"""Kalman filter: standard deviation of the unmodelled acceleration [m/s²] (drag, contacts, thrust lag)."""
VEL_STD0 = 1.0
"""Kalman filter: prior standard deviation of the initial velocity [m/s]."""


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Static settings of the tracker; the geometry fields must match the environment's (``from_env``)."""

    rig: CameraRig = TWO_CAMERAS
    shape: str = "rectangle"
    goal_offset: float = 1.5
    """Goal beyond the gate's centre along its yawed normal [m] (EnvConfig.goal_offset)."""
    dt: float = 0.01
    """Control interval [s] (EnvConfig.dt)."""
    params: PlantParams = PlantParams()
    """The plant the prediction step assumes (EnvConfig.params)."""
    substeps: int = 10
    """Substeps of the prediction step (EnvConfig.substeps)."""
    points: int = 256
    """Lit pixels used per camera view (a uniform subsample of them where more are lit)."""
    iters: int = 4
    """Gauss-Newton steps per control step."""
    pos_std: float = 2e-4
    """Kalman filter: floor of the position measurement's standard deviation [m] (to which, unless
    ``relative_yaw``, ψ's standard deviation times the horizontal range to the goal is added)."""
    pose_std: tuple[float, float] = (0.0, 0.0)
    """``track_pose``: standard deviations of the given pose's errors (ψ, φ) [rad]. (0, 0): the pose is taken as
    given; otherwise it is a measurement, fused with the prediction (ψ dead-reckoned, φ kept; their random walks
    ``YAW_RATE_STD``, ``ROLL_RATE_STD``) by a Kalman update, which averages a reading's step-to-step noise."""
    relative_yaw: bool = True
    """Kalman filter: measure the position with the dead-reckoned ψ, then turn the estimate by the fit's correction
    of ψ. The error of ψ then moves the whole track as one rotation instead of entering every step's measurement as
    noise (range × its standard deviation), so the velocity, from the differences, is read within a few steps.
    False: ψ's error enters each position measurement."""

    @classmethod
    def from_env(cls, env_config, **kw) -> TrackerConfig:
        if not env_config.visual:
            raise ValueError("the tracker reads the visual observations: the environment needs visual=True")
        if not env_config.lowdim_prev_action:
            raise ValueError("the tracker's prediction step needs the last action in lowdim (lowdim_prev_action=True)")
        return cls(
            rig=env_config.rig,
            shape=env_config.gate_shape,
            goal_offset=env_config.goal_offset,
            dt=env_config.dt,
            params=env_config.params,
            substeps=env_config.substeps,
            **kw,
        )

    @property
    def roll_period(self) -> float:
        """The opening looks the same after this roll [rad]: π for the centrally symmetric shapes."""
        return math.pi if self.shape in ("rectangle", "ellipse") else 2 * math.pi


def split_lowdim(lowdim, cfg: TrackerConfig):
    """(12,) low-dim observation -> roll, pitch, acc_b (3,), goal_b (3,), prev_action (4,)."""
    if jnp.shape(lowdim) != (LOWDIM_SIZE,):
        raise ValueError(f"lowdim must have shape ({LOWDIM_SIZE},), got {jnp.shape(lowdim)}")
    x = lowdim / LOWDIM_GAIN
    return x[0], x[1], x[2:5], x[5:8], x[8:12]


def gate_seen_from(psi, phi, roll, pitch, goal_b, cfg: TrackerConfig):
    """The gate that (ψ, φ) implies, in frame G with the drone at the origin, and the drone's attitude there."""
    quat = qm.euler_quat(roll, pitch, psi)
    goal = qm.quat_to_rot(quat) @ goal_b
    centre = goal - jnp.array([cfg.goal_offset, 0.0, 0.0])
    return Gate.shape(cfg.shape, centre, phi, 0.0), quat


def outline_points(mask, cfg: TrackerConfig):
    """Lit pixels of a (H, W * n) mask as pixel centres: uv (n, k, 2) and valid (n, k), k = cfg.points per view,
    spread uniformly over the lit pixels (in reading order) where more are lit."""
    rig, k = cfg.rig, cfg.points
    if jnp.shape(mask) != rig.shape:
        raise ValueError(f"mask must have shape {rig.shape} for this rig, got {jnp.shape(mask)}")
    views = jnp.stack(jnp.split(jnp.asarray(mask).astype(bool), rig.n, axis=1))  # (n, H, W)
    flat = views.reshape(rig.n, -1)
    total = flat.sum(-1, keepdims=True)
    rank = jnp.cumsum(flat, -1) - 1  # 0-based rank of each lit pixel
    stride = jnp.maximum(1, -(-total // k))  # ceil(total / k)
    keep = flat & (rank % stride == 0)
    slot = jnp.where(keep, rank // stride, k)  # the kept pixels' places in the output, in reading order

    def pick(slot_one):
        idx = jnp.zeros(k, jnp.int32).at[slot_one].set(jnp.arange(slot_one.shape[0], dtype=jnp.int32), mode="drop")
        return idx, jnp.arange(k) < jnp.sum(slot_one < k)

    idx, valid = jax.vmap(pick)(slot)
    u = (idx % rig.width).astype(jnp.float32) + 0.5
    v = (idx // rig.width).astype(jnp.float32) + 0.5
    return jnp.stack([u, v], -1), valid


def _segments(theta, roll, pitch, goal_b, cfg: TrackerConfig):
    """Projected outline edges of pose theta = (ψ, φ): a, b (n, L, 2) pixel endpoints and drawn (n, L)."""
    gate, quat = gate_seen_from(theta[0], theta[1], roll, pitch, goal_b, cfg)
    cams = points_in_cameras(gate.corners_world(), jnp.zeros(3), quat, cfg.rig)  # (n, L, 3)

    def one(c):
        a, b, drawn = clip_edges(c)
        return project(a, cfg.rig), project(b, cfg.rig), drawn

    return jax.vmap(one)(cams)


def point_distances(theta, uv, valid, roll, pitch, goal_b, cfg: TrackerConfig):
    """(n, k) distance [px] of each lit pixel uv (n, k, 2) to the nearest drawn edge of pose theta's outline in its
    own view (0 where not valid; _FAR where the view shows no edge)."""
    a, b, drawn = _segments(theta, roll, pitch, goal_b, cfg)
    d = (b - a)[:, None]  # (n, 1, L, 2)
    rel = uv[:, :, None, :] - a[:, None]  # (n, k, L, 2)
    dd = jnp.sum(d * d, -1)
    s = jnp.clip(jnp.sum(rel * d, -1) / jnp.where(dd > 1e-9, dd, 1.0), 0.0, 1.0)
    diff = rel - s[..., None] * d
    d2 = jnp.where(drawn[:, None], jnp.sum(diff * diff, -1), jnp.inf)
    dist = jnp.sqrt(jnp.minimum(jnp.min(d2, -1), _FAR**2) + 1e-6)
    return jnp.where(valid, dist, 0.0)


def fit_pose(theta, uv, valid, roll, pitch, goal_b, cfg: TrackerConfig, iters: int | None = None, prior=None):
    """Gauss-Newton (Huber-weighted) from theta (2,) = (ψ, φ) on the lit pixels' distances to the outline, each
    distance of standard deviation PIXEL_STD; prior = (mean (2,), information (2, 2)) adds a Gaussian prior
    (the step's prediction; φ's difference taken modulo its period). Returns the refined theta (2,) and its
    covariance (2, 2) (the inverse of the final information)."""

    def res(t):
        return point_distances(t, uv, valid, roll, pitch, goal_b, cfg).reshape(-1)

    w_valid = valid.reshape(-1).astype(jnp.float32)
    mean, info = (theta, jnp.zeros((2, 2))) if prior is None else prior
    damp = 1e-6 * jnp.eye(2)

    def gn_step(_, theta):
        r, jvp = jax.linearize(res, theta)
        jac = jax.vmap(jvp, out_axes=-1)(jnp.eye(2))  # (n k, 2)
        w = w_valid * jnp.minimum(1.0, HUBER_PX / jnp.maximum(r, 1e-6)) / PIXEL_STD**2
        d = theta - mean
        d = d.at[1].set(wrap_roll(d[1], cfg))
        h = jac.T @ (w[:, None] * jac) + info
        g = jac.T @ (w * r) + info @ d
        step = -jnp.linalg.solve(h + 1e-3 * jnp.diag(jnp.diag(h)) + damp, g)
        return theta + jnp.clip(step, -0.1, 0.1)

    theta = jax.lax.fori_loop(0, cfg.iters if iters is None else iters, gn_step, theta)  # a loop: small programs
    jac = jax.jacfwd(res)(theta)
    h = jac.T @ (w_valid[:, None] * jac) / PIXEL_STD**2 + info + damp
    return theta, jnp.linalg.inv(h)


def _cost(theta, uv, valid, roll, pitch, goal_b, cfg):
    d = point_distances(theta, uv, valid, roll, pitch, goal_b, cfg)
    return jnp.sum(jnp.minimum(d, 3.0 * HUBER_PX))


def search_pose(uv, valid, roll, pitch, goal_b, cfg: TrackerConfig):
    """Coarse search for (ψ, φ) over a joint grid (ψ within ±YAW_SEARCH_DEG, SEARCH_STEP_DEG[0] apart; φ over its
    period, SEARCH_STEP_DEG[1] apart) on every SEARCH_STRIDE-th lit pixel; the best node is then refined by
    ``fit_pose`` (8 steps). ``track`` runs it through ``search_pose_where``, only when a gate first comes into
    view."""
    sub_uv, sub_valid = uv[:, ::SEARCH_STRIDE], valid[:, ::SEARCH_STRIDE]
    n_psi = int(round(2 * YAW_SEARCH_DEG / SEARCH_STEP_DEG[0])) + 1
    n_phi = int(round(math.degrees(cfg.roll_period) / SEARCH_STEP_DEG[1]))
    psis = jnp.radians(jnp.linspace(-YAW_SEARCH_DEG, YAW_SEARCH_DEG, n_psi))
    phis = jnp.arange(n_phi) * (cfg.roll_period / n_phi) - cfg.roll_period / 2
    grid = jnp.stack(jnp.meshgrid(psis, phis, indexing="ij"), -1).reshape(-1, 2)
    costs = jax.vmap(lambda t: _cost(t, sub_uv, sub_valid, roll, pitch, goal_b, cfg))(grid)
    return fit_pose(grid[jnp.argmin(costs)], uv, valid, roll, pitch, goal_b, cfg, iters=8)[0]


def search_pose_where(need, uv, valid, roll, pitch, goal_b, cfg: TrackerConfig):
    """``search_pose`` where ``need`` (a bool), zeros elsewhere, without paying for the search where it is not needed.

    One world: a branch (``lax.cond``). Under ``vmap`` a branch on a batched predicate would become a select that
    runs the search in every world; a custom batching rule instead runs it for the whole batch only at the steps
    where any world needs it (a gate first coming into view: at the reset for most worlds, rarely after)."""

    def one(need, uv, valid, roll, pitch, goal_b):
        return jax.lax.cond(need, lambda: search_pose(uv, valid, roll, pitch, goal_b, cfg), lambda: jnp.zeros(2))

    gated = jax.custom_batching.custom_vmap(one)

    @gated.def_vmap
    def _rule(axis_size, in_batched, need, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))) for a, b in zip(args, in_batched[1:])]
        need = need if in_batched[0] else jnp.broadcast_to(need, (axis_size,))
        search = jax.vmap(lambda *a: search_pose(*a, cfg))
        out = jax.lax.cond(jnp.any(need), lambda: search(*args), lambda: jnp.zeros((axis_size, 2)))
        return jnp.where(need[:, None], out, 0.0), True

    return gated(need, uv, valid, roll, pitch, goal_b)


def wrap_roll(phi, cfg: TrackerConfig):
    """φ into [-period/2, period/2)."""
    p = cfg.roll_period
    return jnp.mod(phi + p / 2, p) - p / 2


def _dead_reckon(state, prev_action, cfg: TrackerConfig):
    """The last estimate carried over one control step by the known plant under the last action (SPEC §4.2: the
    inner loop's body rates and thrust, N substeps): predicted ψ, position, velocity and inner-loop state."""
    params = cfg.params
    thrust_ref, rate_ref = action_to_refs(params, prev_action)
    h = cfg.dt / cfg.substeps
    loop = inner_loop(params, h)
    g = jnp.array([0.0, 0.0, GRAVITY])
    quat = qm.euler_quat(state[19], state[20], state[2])
    pos, vel, rate_dot, rate, thrust = state[4:7], state[7:10], state[13:16], state[16:19], state[21]
    for _ in range(cfg.substeps):
        rate_dot, rate, thrust = loop.step(rate_dot, rate, thrust, rate_ref, thrust_ref)
        acc = qm.quat_to_rot(quat)[:, 2] * thrust / params.mass - g
        pos = pos + vel * h + 0.5 * acc * h**2
        vel = vel + acc * h
        quat = qm.normalize(quat + 0.5 * qm.quat_mul(quat, jnp.concatenate([jnp.zeros(1), rate])) * h)
    return qm.yaw(quat), pos, vel, rate_dot, rate


def _pose_cov_pred(state, cfg: TrackerConfig):
    """The covariance (2, 2) of the predicted pose (ψ, φ): the state's last one grown by the random walks."""
    tc = state[22:25]
    walk = jnp.array([YAW_RATE_STD, ROLL_RATE_STD]) ** 2 * cfg.dt
    return jnp.array([[tc[0], tc[1]], [tc[1], tc[2]]]) + jnp.diag(walk)


def _fuse_pose(prior, t_cov, pose, seen_before, cfg: TrackerConfig):
    """The Kalman update of the predicted pose prior (2,) of covariance t_cov (2, 2) by a given pose (2,) of
    covariance diag(cfg.pose_std²) (φ's innovation modulo its period): (pose, covariance); before the gate was first
    seen, the given pose and its own covariance."""
    r = jnp.diag(jnp.asarray(cfg.pose_std, jnp.float32) ** 2)
    innovation = (pose - prior).at[1].set(wrap_roll(pose[1] - prior[1], cfg))
    gain = t_cov @ jnp.linalg.inv(t_cov + r)
    return (
        jnp.where(seen_before, prior + gain @ innovation, pose),
        jnp.where(seen_before, (jnp.eye(2) - gain) @ t_cov, r),
    )


def track(state, mask, lowdim, cfg: TrackerConfig):
    """One step of the tracker: state (STATE_SIZE,) (zeros at an episode's start), mask (H, W * n), lowdim (12,) ->
    new state.

    The last estimate is carried over the step by the known plant under the last action (``_dead_reckon``: the
    drone's yaw change, and the position and velocity the Kalman filter predicts). The pose (ψ, φ) is then searched
    for when the gate is first seen, refined from the prediction after, and the prediction kept while fewer than
    MIN_POINTS pixels are lit. The position relative to the goal that the lowdim goal and ψ give is the
    filter's measurement: with cfg.relative_yaw (default) ψ dead-reckoned, the filtered track then turned by the fit's
    correction of ψ; otherwise the fitted ψ."""
    if jnp.shape(state) != (STATE_SIZE,):
        raise ValueError(f"tracker state must have shape ({STATE_SIZE},), got {jnp.shape(state)}")
    roll, pitch, _, goal_b, prev_action = split_lowdim(lowdim, cfg)
    seen, phi_prev, first = state[1] > 0.5, state[3], state[0] < 0.5
    psi_pred, p_pred, v_pred, rate_dot, rate = _dead_reckon(state, prev_action, cfg)
    psi_pred = jnp.where(first, state[2], psi_pred)
    uv, valid = outline_points(mask, cfg)
    has = valid.sum() >= MIN_POINTS
    # (ψ, φ): the prediction as prior, its covariance grown by the random walks; a search when first seen
    t_cov = _pose_cov_pred(state, cfg)
    prior = jnp.stack([psi_pred, phi_prev])
    searched = search_pose_where(~seen & has, uv, valid, roll, pitch, goal_b, cfg)
    start = jnp.where(seen, prior, searched)
    prior_info = jnp.where(seen, jnp.linalg.inv(t_cov), jnp.zeros((2, 2)))
    theta_fit, cov_fit = fit_pose(start, uv, valid, roll, pitch, goal_b, cfg, prior=(prior, prior_info))
    theta = jnp.where(has, theta_fit, prior)
    t_cov = jnp.where(has, cov_fit, t_cov)
    t_cov = jnp.where(seen | has, t_cov, jnp.diag(jnp.array([YAW_STD0, 1.0]) ** 2))
    theta = theta.at[1].set(wrap_roll(theta[1], cfg))
    return _filter(state, theta, t_cov, seen | has, lowdim, (psi_pred, p_pred, v_pred, rate_dot, rate), cfg)


def pose_of(privileged, cfg: TrackerConfig):
    """The pose (ψ, φ) (2,) [rad] that a privileged observation (29,) implies: the drone's yaw measured from the
    gate's and the gate's roll (wrapped to cfg.roll_period), read from its body-frame corners and attitude. What
    ``track`` estimates, and the target of a learned reading of it."""
    if jnp.shape(privileged) != (29,):
        raise ValueError(f"privileged must have shape (29,), got {jnp.shape(privileged)}")
    quat = privileged[3:7]
    w = privileged[10:22].reshape(4, 3) @ qm.quat_to_rot(quat).T  # corners about the drone, world axes
    y_ax, z_ax = qm.normalize(w[0] - w[3]), qm.normalize(w[0] - w[1])  # the gate's y and z axes (bounding_corners)
    normal = jnp.cross(y_ax, z_ax)
    psi = qm.yaw(quat) - jnp.arctan2(normal[1], normal[0])
    psi = jnp.mod(psi + math.pi, 2 * math.pi) - math.pi
    return jnp.stack([psi, wrap_roll(jnp.arctan2(y_ax[2], z_ax[2]), cfg)])


def lit_enough(mask, cfg: TrackerConfig):
    """Whether a (H, W * n) mask lights at least MIN_POINTS pixels over all views (else the tracker keeps its
    prediction of the pose)."""
    if jnp.shape(mask) != cfg.rig.shape:
        raise ValueError(f"mask must have shape {cfg.rig.shape} for this rig, got {jnp.shape(mask)}")
    return jnp.asarray(mask).astype(jnp.int32).sum() >= MIN_POINTS


def track_pose(state, pose, has, lowdim, cfg: TrackerConfig):
    """One step of the tracker with the pose given instead of fitted: state (STATE_SIZE,), pose (2,) = (ψ, φ) [rad]
    (a learned reading of the mask), has (bool: the mask shows the gate, ``lit_enough``), lowdim (12,) -> new state.

    Where ``has`` is false the pose is the prediction (ψ dead-reckoned, φ kept), as in ``track``. With cfg.pose_std
    (0, 0) the pose is taken as given where ``has``; otherwise it is fused with the prediction by a Kalman update
    (the first pose seen is taken as given: the prior is wide), the covariance in the state's last three slots. The
    position relative to the goal and its velocity are filtered as in ``track``, so the body velocity
    (``privileged``) does not depend on the pose at all (with cfg.relative_yaw: an error of ψ turns the track and the
    attitude alike)."""
    if jnp.shape(state) != (STATE_SIZE,):
        raise ValueError(f"tracker state must have shape ({STATE_SIZE},), got {jnp.shape(state)}")
    if jnp.shape(pose) != (2,):
        raise ValueError(f"pose must have shape (2,) (psi, phi), got {jnp.shape(pose)}")
    _, _, _, _, prev_action = split_lowdim(lowdim, cfg)
    psi_pred, p_pred, v_pred, rate_dot, rate = _dead_reckon(state, prev_action, cfg)
    psi_pred = jnp.where(state[0] < 0.5, state[2], psi_pred)
    has, pose = jnp.asarray(has, bool), jnp.asarray(pose, jnp.float32)
    prior = jnp.stack([psi_pred, state[3]])
    seen_before = state[1] > 0.5
    if cfg.pose_std == (0.0, 0.0):
        theta, t_cov = jnp.where(has, pose, prior), jnp.zeros((2, 2))
    else:
        t_cov = jnp.where(seen_before, _pose_cov_pred(state, cfg), jnp.diag(jnp.array([YAW_STD0, 1.0]) ** 2))
        updated, t_upd = _fuse_pose(prior, t_cov, pose, seen_before, cfg)
        theta, t_cov = jnp.where(has, updated, prior), jnp.where(has, t_upd, t_cov)
    theta = theta.at[1].set(wrap_roll(theta[1], cfg))
    return _filter(state, theta, t_cov, seen_before | has, lowdim, (psi_pred, p_pred, v_pred, rate_dot, rate), cfg)


def track_refine(state, pose, mask, lowdim, cfg: TrackerConfig):
    """One step of the tracker with a given pose (a learned reading of the mask) refined on the mask's pixels: state
    (STATE_SIZE,), pose (2,) = (ψ, φ) [rad], mask (H, W * n), lowdim (12,) -> new state.

    As ``track``, but the given pose, of standard deviations cfg.pose_std (both must be positive), is a measurement:
    fused with the prediction by a Kalman update (taken as the start where the gate is first seen, in place of the
    coarse search), and that fused pose is both the start and the Gaussian prior of the pixel fit (``fit_pose``).
    The pixels sharpen a reading that is right to a degree or so; the reading keeps the fit in the right basin where
    few pixels are lit. Where fewer than MIN_POINTS pixels are lit the prediction is kept and the given pose is
    not used (``track_pose`` reads it there too only where ``has``, which ``lit_enough`` computes the same way)."""
    if jnp.shape(state) != (STATE_SIZE,):
        raise ValueError(f"tracker state must have shape ({STATE_SIZE},), got {jnp.shape(state)}")
    if jnp.shape(pose) != (2,):
        raise ValueError(f"pose must have shape (2,) (psi, phi), got {jnp.shape(pose)}")
    if min(cfg.pose_std) <= 0:
        raise ValueError(f"track_refine weighs the given pose by cfg.pose_std, which must be positive: {cfg.pose_std}")
    roll, pitch, _, goal_b, prev_action = split_lowdim(lowdim, cfg)
    seen = state[1] > 0.5
    psi_pred, p_pred, v_pred, rate_dot, rate = _dead_reckon(state, prev_action, cfg)
    psi_pred = jnp.where(state[0] < 0.5, state[2], psi_pred)
    uv, valid = outline_points(mask, cfg)
    has = valid.sum() >= MIN_POINTS
    prior = jnp.stack([psi_pred, state[3]])
    t_cov = _pose_cov_pred(state, cfg)
    fused, f_cov = _fuse_pose(prior, t_cov, jnp.asarray(pose, jnp.float32), seen, cfg)
    fused = fused.at[1].set(wrap_roll(fused[1], cfg))
    theta_fit, cov_fit = fit_pose(fused, uv, valid, roll, pitch, goal_b, cfg, prior=(fused, jnp.linalg.inv(f_cov)))
    theta = jnp.where(has, theta_fit, prior)
    t_cov = jnp.where(has, cov_fit, t_cov)
    t_cov = jnp.where(seen | has, t_cov, jnp.diag(jnp.array([YAW_STD0, 1.0]) ** 2))
    theta = theta.at[1].set(wrap_roll(theta[1], cfg))
    return _filter(state, theta, t_cov, seen | has, lowdim, (psi_pred, p_pred, v_pred, rate_dot, rate), cfg)


def _filter(state, theta, t_cov, seen, lowdim, pred, cfg: TrackerConfig):
    """The tracker's new state from this step's pose theta (2,) and its covariance t_cov (2, 2): the position
    relative to the goal in G (exact up to ψ's error) filtered into a velocity, the inner loop's predicted state
    (pred: ``_dead_reckon``'s) kept for the next step."""
    roll, pitch, acc_b, goal_b, _ = split_lowdim(lowdim, cfg)
    steps, cov = state[0], state[10:13]
    first = steps < 0.5
    psi_pred, p_pred, v_pred, rate_dot, rate = pred
    psi_z = jnp.where(first, theta[0], psi_pred) if cfg.relative_yaw else theta[0]
    rot = qm.quat_to_rot(qm.euler_quat(roll, pitch, psi_z))
    z = -rot @ goal_b
    dt = cfg.dt
    f = jnp.array([[1.0, dt], [0.0, 1.0]])
    c = jnp.array([[cov[0], cov[1]], [cov[1], cov[2]]])
    gq = jnp.array([0.5 * dt**2, dt])
    c_pred = f @ c @ f.T + ACCEL_STD**2 * jnp.outer(gq, gq)
    # ψ's error: with relative_yaw one rotation of the whole track (below), else range² × its variance every step
    z_var = cfg.pos_std**2 + (0.0 if cfg.relative_yaw else jnp.sum(z[:2] ** 2) * t_cov[0, 0])
    gain = c_pred[:, 0] / (c_pred[0, 0] + z_var)
    e = z - p_pred
    c_new = c_pred - jnp.outer(gain, c_pred[0])
    c0 = jnp.array([[cfg.pos_std**2, 0.0], [0.0, VEL_STD0**2]])
    pos = jnp.where(first, z, p_pred + gain[0] * e)
    vel = jnp.where(first, jnp.zeros(3), v_pred + gain[1] * e)
    c_out = jnp.where(first, c0, c_new)
    if cfg.relative_yaw:  # G as the fitted ψ places it: p_G(ψ + δ) = R_z(δ) p_G(ψ), the same for the velocity
        turn = qm.quat_to_rot(qm.euler_quat(0.0, 0.0, theta[0] - psi_z))
        pos, vel = turn @ pos, turn @ vel
    zero3 = jnp.zeros(3)
    return jnp.concatenate(
        [
            jnp.stack([steps + 1, jnp.asarray(seen, jnp.float32)]),
            theta,
            pos,
            vel,
            jnp.stack([c_out[0, 0], c_out[0, 1], c_out[1, 1]]),
            jnp.where(first, zero3, rate_dot),
            jnp.where(first, zero3, rate),
            jnp.stack([roll, pitch, acc_b[2] * cfg.params.mass]),
            jnp.stack([t_cov[0, 0], t_cov[0, 1], t_cov[1, 1]]),
        ]
    )


def privileged(state, lowdim, cfg: TrackerConfig):
    """SPEC §7's privileged observation (29,) as the tracker state estimates it: [v_b, quat (yaw from the gate's),
    acc_b, the opening's 4 bounding corners in the body frame (12), goal_b, prev_action]."""
    roll, pitch, acc_b, goal_b, prev = split_lowdim(lowdim, cfg)
    gate, quat = gate_seen_from(state[2], state[3], roll, pitch, goal_b, cfg)
    rot = qm.quat_to_rot(quat)
    corners_b = bounding_corners(gate) @ rot  # drone at the origin of G
    v_b = state[7:10] @ rot
    return jnp.concatenate([v_b, quat, acc_b, corners_b.reshape(-1), goal_b, prev])


def tracking_policy(expert, cfg: TrackerConfig):
    """A policy of the student's inputs alone (``obs["mask"]``, ``obs["lowdim"]``): the tracker's estimate fed to a
    privileged ``expert`` (a ``qpg.train.Policy`` of the 29-value observation, carry-free). Its carry is the tracker
    state (zeros at an episode's start)."""
    from mjx_gap.policy import Policy

    if expert.carry_dim != 0:
        raise ValueError("tracking_policy needs a privileged expert without recurrent state")

    def apply(params, obs, carry):
        new = track(carry, obs["mask"], obs["lowdim"], cfg)
        act, _ = expert.apply(params, dict(privileged=privileged(new, obs["lowdim"], cfg)), jnp.zeros(0))
        return act, new

    return Policy(apply, expert.params, STATE_SIZE)
