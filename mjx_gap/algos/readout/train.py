"""A visual policy that reads the privileged expert's inputs from the student's: fit by supervision, flown by the expert.

SPEC §10's mask encoder (``networks.MaskEncoder``, 32 features) and a 256-unit GRU run over the two-camera masks and
the 12 low-dimensional values (previous action included); a linear layer reads from the GRU's state the values of the
privileged observation that the student's inputs lack: the gate's 12 body-frame corners (``read="corners"``) and, with
``read="state"``, the body velocity (3) and the attitude with its yaw measured from the gate's (4; no absolute yaw is
observable), or, with ``read="pose"``, only the two values that the gate's pose relative to the drone lacks given the
low-dimensional values (``mjx_gap.estimate``): the drone's yaw measured from the gate's, ψ, and the gate's roll, φ
(as ψ, cos 2φ, sin 2φ for the rectangle, whose roll repeats every 180°). ``reading_to_privileged`` assembles SPEC §7's 29-value observation from that reading and the low-dim values
(acceleration, goal and previous action are in both; roll and pitch are exact in the low-dim values and replace the
read ones), and the frozen privileged expert acts on it (``readout_policy``). With ``read="pose"`` the learned pose
replaces the tracker's fit (``estimate.track_pose``): the corners follow from it and the goal, and the velocity is
the tracker's Kalman filter of the position relative to the goal (dead reckoning through the known plant), which
does not depend on the pose; the policy's carry is the GRU state and the tracker state. With ``refine_pixels`` the
read pose is instead the start and prior of the tracker's fit to the mask's pixels (``estimate.track_refine``).
With ``read="state"`` or ``"pose"`` the policy reads nothing privileged; ``read="corners"`` keeps the true velocity
and attitude (a diagnosis, not a visual policy).

The targets are the true values, which the simulator knows wherever the drone flies, so no teacher labels are needed
and the data can come from the policy's own flights (``rounds``): round 0 is flown by the expert on the true values,
round r ≥ 1 by this policy in a fraction 1 − beta ** r of its episodes (the expert in the rest), all with Gaussian
action noise ``noise``; the fit sees every round's flights (DAgger's aggregation, here on the state rather than the
action). The readout is fitted over whole recorded sequences of ``steps`` steps from the zero GRU state, ``batch``
episodes a draw, on every step alive (``fit_after_crossing``) or only those before the crossing; the targets are
normalised (corners as the expert's normaliser does, the velocity and attitude by round 0's own spread) and the loss is
their mean squared error. ``val_fraction`` of each round's episodes are held out and report the median corner,
velocity and yaw errors (with ``read="pose"``: the yaw, the gate roll, and the corners that the read pose implies
with the low-dimensional values exact).

Masks are stored bit-packed (``jnp.packbits`` along the image width: 3.2 kB a two-camera step instead of 25 kB), so
8,192 flights of 96 steps take 2.5 GB. The run directory holds config.json (``algo: "readout"``, the expert's config
with the visual environment, this config), readout.msgpack (weights and the targets' normalisation) and readout.json
(per-round history), each written atomically after every round; ``train.evaluate`` and ``viz.rollout`` accept it. A
run resumes after its last round written: the earlier rounds' flights are flown again under their keys, round 0's
(the expert's) exactly, later ones with the saved readout (so they are new flights; the log says so).

Shapes: n episodes a round, T = ``steps``, masks (T, 84, W) with W = 300 (two cameras) or 150, readings
(T, 12 | 19 | 3).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap import estimate
from mjx_gap import math as qm
from mjx_gap.config import QPGConfig
from mjx_gap.env import LOWDIM_GAIN, EnvConfig, GapEnv, full_distribution, step_frozen
from mjx_gap.networks import MaskEncoder
from mjx_gap.policy import Policy, load_policy, make_policy
from mjx_gap.rundir import atomic_write, config_to_dict, run_algo

READ_SIZES = {"corners": 12, "state": 19, "pose": 3}
CORNERS = slice(10, 22)
"""The corners' place in the privileged observation (v_b 0-3, q 3-7, acc 7-10, corners 10-22, goal 22-25, a 25-29)."""
HIDDEN = 256


@dataclasses.dataclass(frozen=True)
class ReadoutConfig:
    teacher: str = "pretrained/expert_track"
    """Stage-1 run directory of the privileged expert that flies round 0 and acts on the reading."""
    read: str = "state"
    """"state": corners, body velocity and gate-relative attitude (19); "pose": the gate's pose relative to the drone
    (ψ, cos 2φ, sin 2φ), the rest from the low-dim values and the tracker's filter; "corners": the 12 corners alone
    (the true velocity and attitude: a diagnosis)."""
    rounds: int = 1
    """Rounds of flights and fit; round r ≥ 1 lets this policy fly a fraction 1 − beta ** r of its episodes."""
    beta: float = 0.5
    episodes: int = 64
    """Episodes flown a round (every round's are kept for the fit)."""
    steps: int = 96
    """Steps kept of each episode, from its start (SPEC's starts reach the gate within about 100)."""
    updates: int = 300
    """Adam updates after each round."""
    batch: int = 2
    """Episodes a draw (each a whole sequence of ``steps``)."""
    lr: float = 1e-3
    lr_decay: bool = True
    """Decay the rate linearly to 0 over each round's updates."""
    noise: float = 0.1
    """Gaussian noise on the flown actions (their range is ±1)."""
    pose_std_deg: tuple[float, float] = (0.0, 0.0)
    """read="pose": the policy's filter takes the read (ψ, φ) as measurements with these standard deviations [deg]
    (``estimate.TrackerConfig.pose_std``), averaging their step-to-step noise; (0, 0): as read."""
    refine_pixels: bool = False
    """read="pose": the read pose, fused with the filter's prediction, is the start and the prior of the tracker's
    fit to the mask's pixels (``estimate.track_refine``; pose_std_deg must be positive), instead of the pose the
    filter takes (``estimate.track_pose``)."""
    fit_after_crossing: bool = True
    """Fit the steps after the crossing too (the corners behind the drone), so the expert can fly on the reading
    to the goal; otherwise only the steps before it count."""
    val_fraction: float = 0.125
    chunk: int = 1024
    """Episodes flown at once (``episodes`` must be a multiple of it when larger)."""
    max_minutes: float = 0.0
    """End a round's fit after this long (0: no limit)."""
    eval_episodes: int = 0
    """After each round this policy flies this many train-suite episodes alone (deterministic, ``physics``)."""
    physics: str = "jax"
    """Physics of the recorded flights and the in-run evaluation (reported success rates: ``train.evaluate``, MJX)."""
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "pose_std_deg", tuple(float(x) for x in self.pose_std_deg))  # from JSON: a list
        if (
            len(self.pose_std_deg) != 2
            or min(self.pose_std_deg) < 0
            or (0.0 in self.pose_std_deg and max(self.pose_std_deg) > 0)
        ):
            raise ValueError(f"pose_std_deg={self.pose_std_deg}: two standard deviations, both positive or both 0")
        if self.refine_pixels and (self.read != "pose" or min(self.pose_std_deg) <= 0):
            raise ValueError(
                "refine_pixels weighs the read pose against the pixels: it needs read='pose' and a "
                f"positive pose_std_deg (got read={self.read!r}, pose_std_deg={self.pose_std_deg})"
            )
        if self.read not in READ_SIZES:
            raise ValueError(f"read={self.read!r}: expected one of {tuple(READ_SIZES)}")
        if self.physics not in ("jax", "mjx"):
            raise ValueError(f"physics={self.physics!r}: expected 'jax' or 'mjx'")
        for name in ("rounds", "episodes", "steps", "batch", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be at least 1")
        for name in ("updates", "eval_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)} must not be negative")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"beta={self.beta} must lie in [0, 1]")
        if not self.lr > 0 or not self.noise >= 0 or not self.max_minutes >= 0:
            raise ValueError(
                f"lr={self.lr} must be positive, noise={self.noise} and max_minutes={self.max_minutes} not negative"
            )
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction={self.val_fraction} must lie in (0, 1)")
        if self.episodes > self.chunk and self.episodes % self.chunk:
            raise ValueError(f"episodes={self.episodes} must be a multiple of chunk={self.chunk}")
        if self.episodes - n_held_out(self) < 1:
            raise ValueError(f"episodes={self.episodes} leaves nothing to fit after the held-out episodes")


def n_held_out(cfg: ReadoutConfig) -> int:
    """Episodes of each round held out (the first ones)."""
    return max(1, int(round(cfg.episodes * cfg.val_fraction)))


class ReadoutNet(nn.Module):
    """Masks (B, T, 84, W), low-dim values (B, T, 12), GRU state h0 (B, 256) (zero if None) -> normalised readings
    (B, T, outputs) and the state after the last step (B, 256)."""

    outputs: int = 19
    features: int = 32

    @nn.compact
    def __call__(self, mask, lowdim, h0=None):
        f = MaskEncoder(self.features)(mask)  # (B, T, features): the CNN once over all B·T masks
        x = jnp.concatenate([f, lowdim], -1)
        h0 = jnp.zeros(x.shape[:1] + (HIDDEN,)) if h0 is None else h0
        scan = nn.scan(
            lambda c, h, xt: c(h, xt), variable_broadcast="params", split_rngs={"params": False}, in_axes=1, out_axes=1
        )
        h_last, h = scan(nn.GRUCell(HIDDEN), h0, x)
        return nn.Dense(self.outputs)(h), h_last


def gate_relative_attitude(quat, gate_quat):
    """The attitude (4,) with its yaw measured from the gate's, sign fixed to w ≥ 0 (batched over leading axes)."""
    turn = qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), -qm.yaw(gate_quat))
    q = qm.quat_mul(turn, quat)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def pose_to_reading(pose, period: float):
    """(…, 2) pose (ψ, φ) -> (…, 3) reading (ψ, cos, sin of φ's phase 2π φ / period): continuous where φ wraps."""
    phase = 2 * math.pi / period * pose[..., 1]
    return jnp.stack([pose[..., 0], jnp.cos(phase), jnp.sin(phase)], -1)


def reading_to_pose(reading, period: float):
    """Inverse of ``pose_to_reading`` (any scale of the cos, sin pair): (…, 3) -> (…, 2) (ψ, φ in ±period / 2)."""
    return jnp.stack([reading[..., 0], jnp.arctan2(reading[..., 2], reading[..., 1]) * period / (2 * math.pi)], -1)


def targets(state, read: str, tracker: estimate.TrackerConfig | None = None):
    """What the readout reads, from a (batched) environment state: corners (…, 12) [+ v_b (…, 3), q_rel (…, 4)], or
    with ``read="pose"`` (``tracker`` needed) the pose reading (…, 3)."""
    priv = state.obs["privileged"]
    if read == "pose":
        flat = priv.reshape(-1, priv.shape[-1])
        pose = jax.vmap(lambda p: estimate.pose_of(p, tracker))(flat).reshape(priv.shape[:-1] + (2,))
        return pose_to_reading(pose, tracker.roll_period)
    if read == "corners":
        return priv[..., CORNERS]
    q_rel = gate_relative_attitude(state.quad.quat, state.gate.quat)
    return jnp.concatenate([priv[..., CORNERS], priv[..., :3], q_rel], -1)


def reading_to_privileged(reading, obs: dict, read: str):
    """SPEC §7's privileged observation (29,) assembled from a de-normalised reading (12 | 19,) and the student's
    low-dim values: acceleration, goal and previous action from ``obs["lowdim"]``, corners (and, with
    ``read="state"``, velocity and the yaw of the attitude) from the reading, roll and pitch from the low-dim values.
    With ``read="corners"`` the velocity and attitude are the true ones of ``obs["privileged"]``."""
    low = obs["lowdim"] / LOWDIM_GAIN  # [roll, pitch, acc (3), goal (3), previous action (4)]
    if read == "state":
        vel = reading[12:15]
        quat = qm.euler_quat(low[0], low[1], qm.yaw(qm.normalize(reading[15:19])))
    else:
        vel, quat = obs["privileged"][:3], obs["privileged"][3:7]
    return jnp.concatenate([vel, quat, low[2:5], reading[:12], low[5:8], low[8:12]])


@functools.lru_cache(maxsize=16)
def _readout_apply(
    net: ReadoutNet, read: str, teacher_apply, tracker: estimate.TrackerConfig | None, refine: bool = False
):
    def apply(params, obs, carry):
        net_params, mean, spread, teacher_params = params
        est, h = net.apply(net_params, obs["mask"][None, None], obs["lowdim"][None, None], carry[None, :HIDDEN])
        reading = est[0, 0] * spread + mean
        if read == "pose":
            pose = reading_to_pose(reading, tracker.roll_period)
            if refine:
                ts = estimate.track_refine(carry[HIDDEN:], pose, obs["mask"], obs["lowdim"], tracker)
            else:
                seen = estimate.lit_enough(obs["mask"], tracker)
                ts = estimate.track_pose(carry[HIDDEN:], pose, seen, obs["lowdim"], tracker)
            priv, new = estimate.privileged(ts, obs["lowdim"], tracker), jnp.concatenate([h[0], ts])
        else:
            priv, new = reading_to_privileged(reading, obs, read), h[0]
        act, _ = teacher_apply(teacher_params, dict(privileged=priv), jnp.zeros(0))
        return act, new

    return apply


def readout_policy(
    teacher: Policy,
    net: ReadoutNet,
    net_params,
    mean,
    spread,
    read: str,
    tracker: estimate.TrackerConfig | None = None,
    refine: bool = False,
) -> Policy:
    """The expert ``teacher`` (a privileged, non-recurrent Policy) flown on the reading: a recurrent Policy of the
    visual observation (mask, lowdim), carry = the GRU state (256,), with ``read="pose"`` followed by the tracker
    state (estimate.STATE_SIZE,), for which ``tracker`` (the environment's TrackerConfig) is needed; ``refine``: the
    tracker refines the read pose on the mask's pixels (``estimate.track_refine``)."""
    if teacher.carry_dim != 0:
        raise ValueError("the teacher must be a privileged (non-recurrent) policy")
    if read == "pose" and tracker is None:
        raise ValueError('read="pose" needs the tracker configuration (estimate.TrackerConfig.from_env)')
    if refine and (read != "pose" or min(tracker.pose_std) <= 0):
        raise ValueError('refine needs read="pose" and a tracker with a positive pose_std')
    carry = HIDDEN + (estimate.STATE_SIZE if read == "pose" else 0)
    return Policy(
        _readout_apply(net, read, teacher.apply, tracker if read == "pose" else None, refine),
        (net_params, mean, spread, teacher.params),
        carry,
    )


def visual_env(teacher_cfg: QPGConfig) -> EnvConfig:
    """The expert's environment with SPEC's resets and the student's observation (masks, low-dim with the previous
    action)."""
    return dataclasses.replace(full_distribution(teacher_cfg.env), visual=True, lowdim_prev_action=True)


def _normaliser(teacher_stats, read: str, state_values=None):
    """(mean, spread) of the targets: corners as the expert normalises them (spread at least 10 cm), the velocity and
    attitude (or, with ``read="pose"``, the pose reading) by ``state_values`` (N, 7 | 3)' own mean and spread (at
    least 0.05)."""
    if read == "pose":
        return state_values.mean(0).astype(np.float32), np.maximum(state_values.std(0), 0.05).astype(np.float32)
    mean = np.asarray(teacher_stats.mean[CORNERS], np.float32)
    spread = np.maximum(np.sqrt(np.asarray(teacher_stats.var[CORNERS])), 0.1).astype(np.float32)
    if read == "state":
        mean = np.concatenate([mean, state_values.mean(0)]).astype(np.float32)
        spread = np.concatenate([spread, np.maximum(state_values.std(0), 0.05)]).astype(np.float32)
    return mean, spread


def _flyer(
    env: GapEnv,
    teacher: Policy,
    net: ReadoutNet,
    read: str,
    m: int,
    steps: int,
    noise: float,
    student: bool,
    tracker: estimate.TrackerConfig | None = None,
    refine: bool = False,
):
    """jit(key, net_params, mean, spread, fraction) -> records of m episodes (m, steps, …): packed masks (uint8),
    lowdim, target, alive, ahead (every corner ahead of the drone: before the crossing), with a ``tracker``
    (read="pose") seen (the mask shows the gate: ``estimate.lit_enough``), and by_readout (m,). With
    ``student`` an episode is flown by this policy with probability ``fraction``, otherwise (and always without
    ``student``) by the expert on the true values."""

    def fly(key, net_params, mean, spread, fraction):
        k_reset, k_pick, k_run = jax.random.split(key, 3)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, m))
        mine = jax.random.uniform(k_pick, (m,)) < fraction
        pol = readout_policy(teacher, net, net_params, mean, spread, read, tracker, refine)

        def body(carry, k):
            s, h = carry
            act, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            if student:
                own, h = jax.vmap(pol.step)(s.obs, h)
                act = jnp.where(mine[:, None], own, act)
            act = jnp.clip(act + noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            corners = s.obs["privileged"][:, CORNERS].reshape(m, 4, 3)
            rec = dict(
                mask=jnp.packbits(s.obs["mask"], axis=-1),
                lowdim=s.obs["lowdim"],
                target=targets(s, read, tracker),
                alive=~s.done,
                ahead=corners[:, :, 0].min(-1) > 0.05,
            )
            if tracker is not None:  # read="pose": the steps whose mask shows the gate (the only ones read)
                rec["seen"] = jax.vmap(lambda mk: estimate.lit_enough(mk, tracker))(s.obs["mask"])
            return (step_frozen(env, s, act), h), rec

        _, rec = jax.lax.scan(body, (s0, jnp.zeros((m, pol.carry_dim))), jax.random.split(k_run, steps))
        return dict(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec), by_readout=mine & student)

    return jax.jit(fly)


def _unpack(packed, width: int):
    return jnp.unpackbits(packed, axis=-1, count=width)


@functools.lru_cache(maxsize=8)
def _pose_corners_fn(tracker: estimate.TrackerConfig):
    """The jitted (m, 3) readings, (m, 12) low-dim values -> (m, 12) corners, one per tracker configuration (each
    held-out report calls it twice a round)."""

    def one(r, low):
        pose = reading_to_pose(r, tracker.roll_period)
        return estimate.privileged(jnp.zeros(estimate.STATE_SIZE).at[2:4].set(pose), low, tracker)[CORNERS]

    return jax.jit(jax.vmap(one))


def _pose_corners(reading, lowdim, tracker: estimate.TrackerConfig):
    """(n, T, 3) pose readings and (n, T, 12) low-dim values -> (n, T, 12) body-frame corners of the gate they imply."""
    flat = _pose_corners_fn(tracker)(jnp.asarray(reading).reshape(-1, 3), jnp.asarray(lowdim).reshape(-1, 12))
    return np.asarray(flat).reshape(reading.shape[:2] + (12,))


def _step_errors(pred, rec: dict, read: str, tracker: estimate.TrackerConfig | None = None) -> dict:
    """Median errors of de-normalised readings (n, T, 12 | 19 | 3) against the records: corners [cm] before and after
    the crossing; velocity [cm/s] and yaw [deg] over the steps alive; with ``read="pose"`` the yaw and the gate roll
    [deg], and the corners that the read and the true pose imply with the low-dim values, over the steps alive whose
    mask shows the gate (the only ones the policy reads; the tracker predicts the pose on the others), and the median
    over episodes of the yaw error's mean over those steps (yaw_held_deg: what a filter cannot average away)."""
    alive = rec["alive"] & rec["seen"] if read == "pose" else rec["alive"]
    before, after = alive & rec["ahead"], alive & ~rec["ahead"]
    med = lambda x: float(np.median(x)) if x.size else float("nan")  # noqa: E731
    if read == "pose":
        c_pred = _pose_corners(pred, rec["lowdim"], tracker)
        c_true = _pose_corners(rec["target"], rec["lowdim"], tracker)
    else:
        c_pred, c_true = pred[..., :12], rec["target"][..., :12]
    corner = np.linalg.norm((c_pred - c_true).reshape(pred.shape[:2] + (4, 3)), axis=-1).mean(-1) * 100
    out = dict(corners_cm_before=med(corner[before]), corners_cm_after=med(corner[after]))
    if read == "pose":
        p_pred = np.asarray(reading_to_pose(jnp.asarray(pred), tracker.roll_period))
        p_true = np.asarray(reading_to_pose(jnp.asarray(rec["target"]), tracker.roll_period))
        period = tracker.roll_period
        d_roll = np.mod(p_pred[..., 1] - p_true[..., 1] + period / 2, period) - period / 2
        d_yaw = np.degrees(p_pred[..., 0] - p_true[..., 0])
        # the part of the yaw error held over an episode (a filter cannot average it away): |its mean| per episode
        n_seen = np.maximum(alive.sum(1), 1)
        held = np.abs((d_yaw * alive).sum(1) / n_seen)[alive.any(1)]
        out.update(
            yaw_deg=med(np.abs(d_yaw)[alive]),
            gate_roll_deg=med(np.degrees(np.abs(d_roll))[alive]),
            yaw_held_deg=med(held),
        )
    if read == "state":
        alive = rec["alive"]
        vel = np.linalg.norm(pred[..., 12:15] - rec["target"][..., 12:15], axis=-1) * 100
        yaw_err = np.asarray(qm.yaw(jnp.asarray(pred[..., 15:19])) - qm.yaw(jnp.asarray(rec["target"][..., 15:19])))
        yaw_err = np.degrees(np.abs(np.angle(np.exp(1j * yaw_err))))
        out.update(velocity_cm_s=med(vel[alive]), yaw_deg=med(yaw_err[alive]))
    return out


def _round_key(cfg: ReadoutConfig, r: int):
    return jax.random.fold_in(jax.random.PRNGKey(cfg.seed), r)


def _check_finite(tree, what: str):
    if not all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree)):
        raise FloatingPointError(f"{what} is not finite; nothing of this round was written")


def fit_readout(cfg: ReadoutConfig, out_dir: str, log=print, stop_after: int | None = None) -> dict:
    """Fly, fit and write ``cfg.rounds`` rounds into ``out_dir`` (resuming after the last round written there);
    ``stop_after`` ends the run once that many rounds are written. Returns the history (readout.json)."""
    from mjx_gap.evaluation import evaluate

    t_start = time.time()
    tcfg, actor, stats, _, _ = load_policy(cfg.teacher)
    teacher = make_policy(tcfg, actor, stats)
    if teacher.carry_dim != 0:
        raise ValueError(f"teacher {cfg.teacher!r} is recurrent (a visual policy?); a privileged expert is needed")
    env_cfg = dataclasses.replace(visual_env(tcfg), physics=cfg.physics)
    env = GapEnv(env_cfg)
    net = ReadoutNet(READ_SIZES[cfg.read])
    m = min(cfg.episodes, cfg.chunk)
    width = mask_width(env_cfg)
    tracker = _tracker(env_cfg, cfg)
    flyers = {
        s: _flyer(env, teacher, net, cfg.read, m, cfg.steps, cfg.noise, s, tracker, cfg.refine_pixels)
        for s in (False, True)
    }

    saved = _saved_run(out_dir, cfg)
    history = saved["history"] if saved else dict(rounds=[])
    done = len(history["rounds"])
    params, mean, spread = (saved["params"], saved["mean"], saved["spread"]) if saved else (None, None, None)

    def fly_round(r):
        fraction = 0.0 if r == 0 else 1.0 - cfg.beta**r
        use_student = r > 0 and fraction > 0
        p = params if use_student else init_params(net, width)
        mn = mean if use_student else jnp.zeros(READ_SIZES[cfg.read])
        sp = spread if use_student else jnp.ones(READ_SIZES[cfg.read])
        chunks = [
            jax.device_get(flyers[use_student](jax.random.fold_in(_round_key(cfg, r), c), p, mn, sp, fraction))
            for c in range(max(1, cfg.episodes // m))
        ]
        return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}, fraction

    last = cfg.rounds if stop_after is None else min(cfg.rounds, stop_after)
    if done >= last:
        log(f"{out_dir}: {done} round(s) already written, nothing to do")
        return history
    data, val = [], []
    if done:
        log(
            f"resuming {out_dir} after round {done - 1}: flying rounds 0-{done - 1} again under their keys (round 0 "
            "exactly; later rounds with the saved readout, so new flights)"
        )
    for r in range(done):
        rec, _ = fly_round(r)
        val.append({k: v[: n_held_out(cfg)] for k, v in rec.items()})
        data.append({k: v[n_held_out(cfg) :] for k, v in rec.items()})
    for r in range(done, last):
        t0 = time.time()
        rec, fraction = fly_round(r)
        val.append({k: v[: n_held_out(cfg)] for k, v in rec.items()})
        data.append({k: v[n_held_out(cfg) :] for k, v in rec.items()})
        mine = int(rec["by_readout"].sum())
        log(
            f"round {r}: {cfg.episodes} episodes x {cfg.steps} steps flown, {mine} of them by the readout policy "
            f"(probability {fraction:.2f}; {time.time() - t0:.0f} s)"
        )
        if mean is None:  # round 0 fixes the normalisation for the run
            fit_steps = data[0]["alive"]
            values = {"state": data[0]["target"][fit_steps][:, 12:], "pose": data[0]["target"][fit_steps]}
            mean, spread = _normaliser(stats, cfg.read, values.get(cfg.read))
            mean, spread = jnp.asarray(mean), jnp.asarray(spread)
        if params is None:
            params = init_params(net, width, jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 10_000))
        params, fit = _fit(cfg, net, params, mean, spread, data, val, width, log, tracker)
        _check_finite(params, f"the readout after round {r}'s fit")
        entry = dict(
            round=r, fraction_flown_by_readout=fraction, episodes=cfg.episodes, episodes_by_readout=mine, **fit
        )
        if cfg.eval_episodes:
            from mjx_gap.evaluation import suite_configs

            pol = readout_policy(teacher, net, params, mean, spread, cfg.read, tracker, cfg.refine_pixels)
            res = evaluate(
                suite_configs(env_cfg, "train")[0][1],
                pol,
                jax.random.PRNGKey(7),
                cfg.eval_episodes,
                batch=min(256, cfg.eval_episodes),
            )
            entry.update({f"eval_{k}": float(res[k]) for k in ("success", "clean", "collision", "floor")})
            log(
                f"round {r}: alone on {cfg.eval_episodes} train-suite episodes ({cfg.physics}): success "
                f"{res['success']:.3f}, clean traversal {res['clean']:.3f}, collision {res['collision']:.3f}, floor "
                f"{res['floor']:.3f}"
            )
        entry["seconds"] = time.time() - t0
        history["rounds"].append(entry)
        save_readout(out_dir, cfg, tcfg, params, mean, spread, history)
        log(f"round {r} written to {out_dir} ({time.time() - t_start:.0f} s in all)")
    return history


def _tracker(env_cfg: EnvConfig, cfg: ReadoutConfig) -> estimate.TrackerConfig | None:
    """The tracker configuration that ``read="pose"`` filters with (None for the other readings)."""
    if cfg.read != "pose":
        return None
    return estimate.TrackerConfig.from_env(env_cfg, pose_std=tuple(math.radians(d) for d in cfg.pose_std_deg))


def mask_width(env_cfg: EnvConfig) -> int:
    """Width W of the environment's mask (84, W): 150 a camera."""
    return 150 if env_cfg.cameras == "forward" else 300


def init_params(net: ReadoutNet, width: int, key=None):
    return net.init(
        key if key is not None else jax.random.PRNGKey(0),
        jnp.zeros((1, 1, 84, width), jnp.uint8),
        jnp.zeros((1, 1, 12)),
    )


def _gib(arrays: dict) -> float:
    return sum(np.asarray(v).nbytes for v in arrays.values()) / 2**30


def _fits_device(arrays: dict, fraction: float = 0.5, device=None) -> bool:
    """Whether ``arrays`` take at most ``fraction`` of the device's free memory (the rest is the fit's working room).
    False where the device does not report its memory (the CPU, where host and device memory are one)."""
    stats = (device or jax.devices()[0]).memory_stats()
    if not stats or "bytes_limit" not in stats:
        return False
    free = stats["bytes_limit"] - stats.get("bytes_in_use", 0)
    return _gib(arrays) * 2**30 <= fraction * free


def fitted_steps(cfg: ReadoutConfig, alive, ahead, seen=None):
    """The steps (episodes, steps) bool that the fit counts: those alive, before the crossing unless
    ``fit_after_crossing``, and for read="pose" only those whose mask shows the gate (``seen``; elsewhere the tracker
    predicts the pose)."""
    valid = alive if cfg.fit_after_crossing else alive & ahead
    return valid & seen if cfg.read == "pose" else valid


def fit_rate(cfg: ReadoutConfig):
    """The fit's learning rate: a linear decay to 0 over a round's updates (``lr_decay``), else constant."""
    return optax.linear_schedule(cfg.lr, 0.0, cfg.updates) if cfg.lr_decay and cfg.updates else cfg.lr


def _fit(
    cfg: ReadoutConfig,
    net: ReadoutNet,
    params,
    mean,
    spread,
    data: list,
    val: list,
    width: int,
    log,
    tracker: estimate.TrackerConfig | None = None,
):
    """Adam over every round's fitting episodes; the held-out errors before and after. Returns (params, report)."""
    keys = ("mask", "lowdim", "target", "alive", "ahead") + (("seen",) if cfg.read == "pose" else ())
    fitted = {k: np.concatenate([d[k] for d in data]) for k in keys}
    fitted["valid"] = fitted_steps(cfg, fitted["alive"], fitted["ahead"], fitted.get("seen"))
    n_fit = int(fitted["valid"].sum())
    fitted = {k: fitted[k] for k in ("mask", "lowdim", "target", "valid")}
    on_device = _fits_device(fitted)
    if on_device:  # batches are drawn on the device; otherwise from host memory (the same values, copied each update)
        fitted = {k: jnp.asarray(v) for k, v in fitted.items()}
    else:
        log(f"  the fitting data ({_gib(fitted):.1f} GiB) stay in host memory: the device reports too little free")
    held = {k: np.concatenate([d[k] for d in val]) for k in keys}
    n = fitted["valid"].shape[0]
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(fit_rate(cfg)))
    opt_state = opt.init(params)

    def loss_fn(p, b):
        est = net.apply(p, _unpack(b["mask"], width), b["lowdim"])[0]
        err = jnp.mean((est - (b["target"] - mean) / spread) ** 2, -1)
        v = b["valid"].astype(jnp.float32)
        return jnp.sum(err * v) / jnp.maximum(v.sum(), 1.0)

    @jax.jit
    def update(p, o, b):
        loss, g = jax.value_and_grad(loss_fn)(p, b)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    predict = jax.jit(lambda p, mk, low: net.apply(p, _unpack(mk, width), low)[0] * spread + mean)

    def held_out(p, rec=held):
        pred = np.concatenate(
            [
                np.asarray(predict(p, rec["mask"][i : i + 8], rec["lowdim"][i : i + 8]))
                for i in range(0, len(rec["alive"]), 8)
            ]
        )
        return _step_errors(pred, rec, cfg.read, tracker)

    before = held_out(params)
    rng = np.random.default_rng([cfg.seed, len(data)])
    t0, losses, every = time.time(), [], max(1, cfg.updates // 10)
    done = 0
    for i in range(cfg.updates):
        pick = np.sort(rng.choice(n, size=min(cfg.batch, n), replace=False))
        pick = jnp.asarray(pick) if on_device else pick
        params, opt_state, loss = update(params, opt_state, {k: v[pick] for k, v in fitted.items()})
        losses.append(loss)
        done = i + 1
        if done % every == 0 or done == cfg.updates:
            recent = float(np.mean(np.asarray(jax.device_get(losses[-every:]))))
            if not math.isfinite(recent):
                raise FloatingPointError(
                    f"the readout's fit loss is {recent} at update {done}; nothing of this round was written"
                )
            el = time.time() - t0
            log(
                f"  update {done}/{cfg.updates}: loss {recent:.4f} (last {every}), {el:.0f} s, ETA "
                f"{el / done * (cfg.updates - done):.0f} s"
            )
        if cfg.max_minutes and time.time() - t0 > 60 * cfg.max_minutes:
            log(f"  fit stopped after {done} updates (max_minutes {cfg.max_minutes})")
            break
    after = held_out(params)
    fmt = lambda e: ", ".join(f"{k} {v:.2f}" for k, v in e.items())  # noqa: E731
    log(f"  held-out median errors ({len(held['alive'])} episodes): before the fit {fmt(before)}; after {fmt(after)}")
    last = float(np.mean(np.asarray(jax.device_get(losses[-every:])))) if losses else float("nan")
    report = dict(updates=done, fit_steps=n_fit, loss=last, held_out_before=before, held_out=after)
    if len(val) > 1:  # this round's own held-out flights (partly the policy's) beside every round's
        report["held_out_this_round"] = held_out(params, val[-1])
        log(f"  of them this round's {len(val[-1]['alive'])}: {fmt(report['held_out_this_round'])}")
    return params, report


# ------------------------------------------------------------------------------------------ run directory


def save_readout(out_dir: str, cfg: ReadoutConfig, teacher_cfg: QPGConfig, params, mean, spread, history: dict):
    """readout.msgpack (weights, normalisation), readout.json (history) and config.json, each atomically;
    config.json last, so a directory with it is complete."""
    os.makedirs(out_dir, exist_ok=True)
    blob = flax.serialization.to_bytes(jax.device_get(dict(params=params, mean=mean, spread=spread)))
    atomic_write(os.path.join(out_dir, "readout.msgpack"), blob)
    atomic_write(os.path.join(out_dir, "readout.json"), json.dumps(history, indent=2).encode())
    env_cfg = visual_env(teacher_cfg)
    meta = dict(
        algo="readout",
        readout=dataclasses.asdict(cfg),
        config=config_to_dict(dataclasses.replace(teacher_cfg, env=env_cfg)),
    )
    atomic_write(os.path.join(out_dir, "config.json"), json.dumps(meta, indent=2).encode())


def is_readout_run(run_dir: str) -> bool:
    return run_algo(run_dir) == "readout"


_RESUME_FREE = (
    "rounds",
    "eval_episodes",
    "max_minutes",
    "pose_std_deg",
    "refine_pixels",
)  # may change between calls of one run


def _saved_run(out_dir: str, cfg: ReadoutConfig):
    """The run already in ``out_dir`` (None if there is none); refuses a directory of another kind or config."""
    if not os.path.exists(os.path.join(out_dir, "config.json")):
        return None
    if not is_readout_run(out_dir):
        raise ValueError(f"{out_dir!r} holds another kind of run (not a readout run); choose another directory")
    with open(os.path.join(out_dir, "config.json")) as f:
        old = json.load(f)["readout"]
    new = dataclasses.asdict(cfg)
    diff = [k for k in new if k not in _RESUME_FREE and old.get(k) != new[k]]
    if diff:
        raise ValueError(
            f"{out_dir!r} holds a readout run with other settings ({', '.join(diff)}); resume it with "
            "the same ones or choose another directory"
        )
    _, params, mean, spread, history = load_readout(out_dir)
    return dict(params=params, mean=mean, spread=spread, history=history)


def load_readout(run_dir: str):
    """(ReadoutConfig, net params, mean, spread, history) of a readout run directory."""
    if not is_readout_run(run_dir):
        raise FileNotFoundError(f"{run_dir!r} is not a readout run directory (no config.json with algo 'readout')")
    with open(os.path.join(run_dir, "config.json")) as f:
        meta = json.load(f)
    cfg = ReadoutConfig(**meta["readout"])
    net = ReadoutNet(READ_SIZES[cfg.read])
    width = 150 if meta["config"]["env"].get("cameras") == "forward" else 300
    template = dict(
        params=init_params(net, width), mean=jnp.zeros(READ_SIZES[cfg.read]), spread=jnp.zeros(READ_SIZES[cfg.read])
    )
    path = os.path.join(run_dir, "readout.msgpack")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no readout.msgpack in {run_dir!r}")
    with open(path, "rb") as f:
        blob = flax.serialization.from_bytes(template, f.read())
    history = {}
    if os.path.exists(os.path.join(run_dir, "readout.json")):
        with open(os.path.join(run_dir, "readout.json")) as f:
            history = json.load(f)
    return cfg, blob["params"], jnp.asarray(blob["mean"]), jnp.asarray(blob["spread"]), history


def load_readout_policy(run_dir: str, **overrides):
    """(the expert's QPGConfig with the visual environment, the readout Policy) of a readout run directory; the
    expert is read from the directory the run names (``teacher``). ``overrides``: fields of the run's ReadoutConfig
    that only change how the policy flies (pose_std_deg, refine_pixels), for evaluating the same weights otherwise."""
    cfg, params, mean, spread, _ = load_readout(run_dir)
    bad = set(overrides) - {"pose_std_deg", "refine_pixels"}
    if bad:
        raise ValueError(
            f"only pose_std_deg and refine_pixels can be overridden when flying a readout run, not {sorted(bad)}"
        )
    cfg = dataclasses.replace(cfg, **overrides)
    if not os.path.exists(os.path.join(cfg.teacher, "config.json")):
        raise FileNotFoundError(f"readout run {run_dir!r} names the expert {cfg.teacher!r}, which is not there")
    tcfg, actor, stats, _, _ = load_policy(cfg.teacher)
    env_cfg = visual_env(tcfg)
    policy = readout_policy(
        make_policy(tcfg, actor, stats),
        ReadoutNet(READ_SIZES[cfg.read]),
        params,
        mean,
        spread,
        cfg.read,
        _tracker(env_cfg, cfg),
        cfg.refine_pixels,
    )
    return dataclasses.replace(tcfg, env=env_cfg), policy
