"""QPG trainer (SPEC §10): short-horizon actor-critic on quasi-analytical policy gradients.

The jitted iteration rolls out ``horizon`` steps of the batched environment, differentiates SHAC's actor
loss with every actor observation stop-gradiented (QPG) and the terminal value through the critic (the
terminal adjoint), updates the actor, then fits the critic to TD-λ targets over minibatches and
soft-updates the target critic. Evaluation, logging and checkpoints live in the thin host loop ``train``.

Baselines as options: ``critic=False`` with ``horizon=500`` is full-episode BPTT; ``value_grad=False``
stop-gradients the terminal value (≡ h-step BPTT with a critic-valued but gradient-free bootstrap).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import sys
import time

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjx_gap.algos.qpg.losses import actor_objective, td_lambda
from mjx_gap.config import QPGConfig, make_config, replace
from mjx_gap.env import (
    FIRST_TASK,
    PRIVILEGED_DIM,
    EnvConfig,
    GapEnv,
    VecEnv,
    full_distribution,
    limit_gate_roll,
    make_env,
)
from mjx_gap.evaluation import evaluate
from mjx_gap.networks import RunningStats, encode_masks
from mjx_gap.policy import load_policy, make_policy, networks
from mjx_gap.rundir import (
    append_csv_row,
    atomic_write,
    best_success,
    config_to_dict,
    csv_writer,
    drop_rows_after,
    load_config,
    save_policy_run,
    tb_scalars,
    tensorboard_writer,
)

# privileged observation layout (SPEC §7): v^b 0:3, q 3:7, ã^b 7:10, corners 10:22, p^b_goal 22:25, u_{k-1} 25:29
STATE_FEATURES = np.array([True] * 7 + [False] * 3 + [True] * 15 + [False] * 4)


# CPU preset: trains end to end in minutes on 2 cores (pure-JAX physics, small batch) and learns the level gate: level
# gates with near-gate / past-gate starts, a centring term and log σ = -2 (every other reset field is SPEC's). The miss
# termination stays off: with it the short run learns to hover short of the gate.
_CPU = make_config(
    env=replace(
        make_env(**FIRST_TASK),
        physics="jax",
        gate_roll_max=0.0,
        start_near_gate=0.3,
        start_past_gate=0.2,
        w_center=4.0,
        sigma_center=2.0,
        miss_terminates=False,
    ),
    num_envs=64,
    horizon=32,
    iterations=800,
    eval_every=100,
    eval_envs=64,
    checkpoint_every=50,
    hidden=(128, 128),
    critic_epochs=4,
    log_std_init=-2.0,
)

# GPU preset of the first task: the cpu recipe at 1,024 envs with MJX physics, the automatic roll curriculum from 0°
# and the hover weight 40 (a drone that must hold the goal against the approach's momentum needs the larger weight).
# Resumable: repeat the command with the same --out and --max-minutes per call.
_GPU = replace(
    _CPU,
    env=replace(_CPU.env, physics="mjx", gate_roll_max=EnvConfig().gate_roll_max, w_hover=40.0, miss_terminates=True),
    num_envs=1024,
    iterations=6000,
    eval_envs=256,
    roll_curriculum=True,
)

# The paper's configuration (SPEC §10: 3 × 256 ELU, h = 64, lr 5e-4 / 2e-3 decaying linearly, 1,024 envs, at most
# 25,000 iterations) on SPEC's revised task, the full reset distribution from the first iteration and no start
# curriculum. It trains with the pure-JAX full model (the analytic OBB test flags collisions; the gradient is the
# surrogate's either way) and is evaluated with MJX physics.
_QPG = make_config(
    env=EnvConfig(physics="jax"),
    hidden=(256, 256, 256),
    layer_norm=False,
    eval_every=250,
    eval_envs=512,
    checkpoint_every=250,
)

PRESETS = {
    "default": QPGConfig(),
    "qpg": _QPG,
    # the paper's configuration with the clearance cost at 300 and the automatic roll curriculum from level gates: a
    # level pass needs no bank, so the drones learn to fly through before a rolled gate's margin can hold them at the
    # start, and the roll range widens only once passes on it are clean
    "qpg_roll": replace(_QPG, env=replace(_QPG.env, w_clear=300.0), roll_curriculum=True),
    "cpu": _CPU,
    "gpu": _GPU,
    # the second phase of pretrained/expert_first: fine-tune a `gpu` run (init_from: train.expert's --init-from)
    # with fresh optimisers, lower learning rates, no value-gradient warm-up and the roll curriculum from ±60°
    "gpu_continue": replace(
        _GPU,
        iterations=3500,
        actor_lr=2e-4,
        critic_lr=1e-3,
        value_grad_warmup=0,
        value_grad_ramp=0,
        roll_start_deg=60.0,
    ),
    "bptt": QPGConfig(critic=False, horizon=500, num_envs=256),
    "no_value_grad": QPGConfig(value_grad=False),
    "gpu_short": make_config(num_envs=1024, eval_every=100, eval_envs=1024, checkpoint_every=100),
}


@struct.dataclass
class TrainState:
    actor_params: dict
    critic_params: dict
    target_params: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    obs_stats: RunningStats
    env_state: object
    actor_carry: jax.Array  # (E, carry_dim) recurrent state of the actor (carry_dim 0 for the MLP)
    key: jax.Array
    iteration: jax.Array
    gate_roll_max: jax.Array  # () current training roll range [rad] (the curriculum's; env.gate_roll_max without)
    past_gate: jax.Array  # () probability of a past-gate start at reset (past_gate_on_clean's; else the env's)


def initial_roll(cfg: QPGConfig) -> float:
    """The training roll range [rad] at iteration 0."""
    if cfg.roll_curriculum:
        return min(math.radians(cfg.roll_start_deg), cfg.env.gate_roll_max)
    return cfg.env.gate_roll_max


def widen_roll(cfg: QPGConfig, current: float, success: float) -> float:
    """The curriculum's next roll range [rad] after an evaluation on the current range with ``success``."""
    if not cfg.roll_curriculum or success < cfg.roll_threshold:
        return current
    nxt = current + math.radians(cfg.roll_step_deg)
    return cfg.env.gate_roll_max if nxt >= cfg.env.gate_roll_max - 1e-6 else nxt


# past_gate_on_clean switches on at the first periodic evaluation of the training range (the roll curriculum's, else
# the full distribution) in which at least this share of the episodes passes the opening without touching the frame
PAST_GATE_TRIGGER = 0.5


def initial_past_gate(cfg: QPGConfig) -> float:
    """The probability of a past-gate start at iteration 0."""
    return 0.0 if cfg.past_gate_on_clean > 0 else cfg.env.start_past_gate


def next_past_gate(cfg: QPGConfig, current: float, clean: float) -> float:
    """The past-gate probability after an evaluation of the training range in which ``clean`` of the episodes passed
    the opening cleanly: ``past_gate_on_clean`` from the first that reaches PAST_GATE_TRIGGER on (it latches)."""
    if cfg.past_gate_on_clean > 0 and clean >= PAST_GATE_TRIGGER:
        return cfg.past_gate_on_clean
    return current


def value_grad_weight(cfg: QPGConfig, iteration):
    """Weight of the terminal value's gradient at ``iteration`` (0-based): 0 during the warm-up, then a
    linear ramp to 1."""
    ramp = jnp.clip((iteration - cfg.value_grad_warmup + 1) / max(cfg.value_grad_ramp, 1), 0.0, 1.0)
    return jnp.where(iteration < cfg.value_grad_warmup, 0.0, ramp)


def lr_schedules(cfg: QPGConfig):
    """Linear decay to 0 over the run. Schedules count optimiser updates: one per iteration for the actor,
    critic_epochs x critic_minibatches per iteration for the critic."""
    actor_updates = cfg.iterations
    critic_updates = cfg.iterations * cfg.critic_epochs * cfg.critic_minibatches
    return (
        optax.linear_schedule(cfg.optim.actor_lr, 0.0, actor_updates),
        optax.linear_schedule(cfg.optim.critic_lr, 0.0, critic_updates),
    )


def _optimizers(cfg: QPGConfig):
    def opt(sched):
        return optax.chain(optax.clip_by_global_norm(cfg.optim.grad_clip), optax.adam(sched, *cfg.optim.betas))

    actor_sched, critic_sched = lr_schedules(cfg)
    return opt(actor_sched), opt(critic_sched)


# Fields the host loop reads and the jitted iteration does not: runs that differ only in them share one program.
RUN_ONLY = dict(
    init_from="",
    critic_from="",
    init_critic=True,
    max_minutes=0.0,
    seed=0,
    eval_every=0,
    eval_envs=1,
    eval_full=True,
    checkpoint_every=1,
    tensorboard=False,
    roll_step_deg=10.0,
    roll_threshold=0.6,
)


def make_trainer(cfg: QPGConfig):
    """Returns (init(key) -> TrainState, iteration(TrainState) -> (TrainState, metrics)), both jitted.

    Cached per (hashable, frozen) config, ``RUN_ONLY`` fields aside, so repeated ``train`` calls (a resumed run, the
    phases of ``train_phases`` at one weight, runs that differ in their seed) reuse the compiled functions."""
    return _make_trainer(replace(cfg, **RUN_ONLY))


@functools.lru_cache(maxsize=8)
def _make_trainer(cfg: QPGConfig):
    parts = trainer_parts(cfg)
    return jax.jit(parts["init"]), jax.jit(parts["iteration"])


def trainer_parts(cfg: QPGConfig) -> dict:
    """The un-jitted pieces of one QPG iteration, for the benchmark's split timing:
    ``init(key)``, ``rollout_loss(actor_params, ts, eps) -> (loss, aux)``, ``actor_gradient(actor_params, ts, eps)
    -> ((loss, aux), grads)`` (per ``visual_encoder_grad``), ``critic_update(ts, traj, key)``, ``iteration(ts)``;
    ``eps`` has shape (horizon, num_envs, 4)."""
    if cfg.env.grad_model == "full" and cfg.env.physics != "jax":
        raise ValueError("env.grad_model='full' differentiates the pure-JAX full model: train with physics='jax'")
    env = GapEnv(cfg.env)
    venv = VecEnv(env, cfg.num_envs)
    actor, critic = networks(cfg)
    actor_opt, critic_opt = _optimizers(cfg)
    h, e = cfg.horizon, cfg.num_envs

    def init(key):
        ka, kc, ke, key = jax.random.split(key, 4)
        ap = actor.init(ka)
        cp = critic.init(kc, jnp.zeros((PRIVILEGED_DIM,)))
        roll = jnp.float32(initial_roll(cfg))
        past = jnp.float32(initial_past_gate(cfg))
        env_state = venv.reset(
            ke,
            desync=cfg.desync,
            gate_roll_max=roll if cfg.roll_curriculum else None,
            past_gate=past,
        )
        stats = RunningStats.create(PRIVILEGED_DIM).update(env_state.obs["privileged"])
        carry = jnp.zeros((e, actor.carry_dim))
        return TrainState(
            ap,
            cp,
            cp,
            actor_opt.init(ap),
            critic_opt.init(cp),
            stats,
            env_state,
            carry,
            key,
            jnp.zeros((), jnp.int32),
            roll,
            past,
        )

    def rollout_loss(actor_params, ts: TrainState, eps, offsets=None):
        """``offsets`` (h, E, features), zeros, for visual_encoder_grad="batched": the GRU reads the encoder's
        features (its parameters stopped) plus them, so their gradient is ∂L/∂f_t; the masks go into the trajectory."""
        stats = ts.obs_stats
        w_value = value_grad_weight(cfg, ts.iteration)

        def body(carry, xs):
            eps_k, off_k = xs
            env_state, hc = carry
            obs_all = env_state.obs if cfg.obs_gradient else jax.lax.stop_gradient(env_state.obs)  # QPG: constants
            obs = obs_all["privileged"]
            # the recurrent state carries gradient within the horizon (through its own recurrence only)
            if off_k is None:
                mu, log_std, hc = actor.apply(actor_params, obs_all, stats, hc)
            else:
                feats = encode_masks(actor.net, jax.lax.stop_gradient(actor_params), obs_all["mask"]) + off_k
                mu, log_std, hc = actor.apply_features(actor_params, obs_all["lowdim"], hc, feats)
            a = jnp.tanh(mu + eps_k * jnp.exp(log_std))
            nxt, stepped = venv.step(
                env_state,
                a,
                ts.gate_roll_max if cfg.roll_curriculum else None,
                ts.past_gate,
            )
            hc = jnp.where(stepped.done[:, None], 0.0, hc)  # reset with the episode
            # the terminal adjoint flows through the critic's kinematic inputs only (velocity, attitude, gate
            # corners, goal): u_{k-1} and the accelerometer enter stop-gradiented, so that the actor cannot raise V
            # by moving its last action along the critic's spurious slopes
            c_obs = stepped.obs["privileged"]
            c_obs = jnp.where(STATE_FEATURES, c_obs, jax.lax.stop_gradient(c_obs))
            r_k = stepped.reward * cfg.reward_scale
            if cfg.critic:
                v_next = critic.apply(ts.target_params, stats.normalize(c_obs))  # terminal adjoint
            else:
                v_next = jnp.zeros_like(r_k)
            # after a termination: 0 (SPEC), or the final reward for ever (absorbing_termination, critic or not)
            v_next = jnp.where(
                stepped.terminated, r_k / (1.0 - cfg.gamma) if cfg.absorbing_termination else 0.0, v_next
            )
            if not cfg.value_grad:
                v_next = jax.lax.stop_gradient(v_next)
            else:  # same value, gradient scaled by the warm-up weight
                v_next = jax.lax.stop_gradient(v_next) + w_value * (v_next - jax.lax.stop_gradient(v_next))
            m = stepped.metrics
            out = dict(
                obs=obs,
                r=r_k,
                done=stepped.done,
                v=v_next,
                terminated=stepped.terminated,
                success=m["success"] & stepped.done,
                collision=m["collision"] & stepped.done,
                traversed=m["traversed"] & stepped.done,
                raw_reward=stepped.reward,
            )
            if off_k is not None:
                out["mask"] = obs_all["mask"]
            return (nxt, hc), out

        # detached at the horizon boundary
        init = (ts.env_state, jax.lax.stop_gradient(ts.actor_carry))
        (env_final, carry_final), traj = jax.lax.scan(body, init, (eps, offsets))
        total = actor_objective(traj["r"], traj["done"], traj["v"], cfg.gamma)
        loss = -jnp.mean(total) / h
        return loss, ((env_final, carry_final), traj)

    def critic_update(ts: TrainState, traj, key):
        targets = td_lambda(
            jax.lax.stop_gradient(traj["r"]), traj["done"], jax.lax.stop_gradient(traj["v"]), cfg.gamma, cfg.lam
        )
        obs = ts.obs_stats.normalize(traj["obs"]).reshape(h * e, -1)
        targets = targets.reshape(h * e)
        mb = h * e // cfg.critic_minibatches

        def loss_fn(cp, o, t):
            return jnp.mean((critic.apply(cp, o) - t) ** 2)

        def epoch(carry, k):
            cp, opt = carry
            perm = jax.random.permutation(k, h * e).reshape(cfg.critic_minibatches, mb)

            def minibatch(carry, idx):
                cp, opt = carry
                loss, g = jax.value_and_grad(loss_fn)(cp, obs[idx], targets[idx])
                upd, opt = critic_opt.update(g, opt, cp)
                return (optax.apply_updates(cp, upd), opt), loss

            (cp, opt), losses = jax.lax.scan(minibatch, (cp, opt), perm)
            return (cp, opt), losses.mean()

        (cp, opt), losses = jax.lax.scan(
            epoch, (ts.critic_params, ts.critic_opt), jax.random.split(key, cfg.critic_epochs)
        )
        tp = jax.tree.map(lambda t, c: cfg.target_alpha * t + (1 - cfg.target_alpha) * c, ts.target_params, cp)
        return cp, opt, tp, losses[-1], targets.mean()

    def actor_gradient(actor_params, ts: TrainState, eps):
        """((loss, aux), gradient) of rollout_loss with respect to the actor's parameters."""
        if not (actor.visual and cfg.net.visual_encoder_grad == "batched"):
            return jax.value_and_grad(rollout_loss, has_aux=True)(actor_params, ts, eps)
        n_feat = jax.eval_shape(lambda m: encode_masks(actor.net, actor_params, m), jnp.zeros(actor.mask_shape))
        offsets = jnp.zeros((h, e, *n_feat.shape), n_feat.dtype)
        (loss, aux), (grads, g_feat) = jax.value_and_grad(rollout_loss, argnums=(0, 3), has_aux=True)(
            actor_params, ts, eps, offsets
        )
        traj = dict(aux[1])
        masks = traj.pop("mask")  # (h, E, 84, W)
        _, vjp = jax.vjp(lambda p: encode_masks(actor.net, p, masks), actor_params)
        grads = jax.tree.map(jnp.add, grads, vjp(g_feat)[0])  # the encoder's leaves: zero in grads
        return (loss, (aux[0], traj)), grads

    def iteration(ts: TrainState):
        key, k_eps, k_c = jax.random.split(ts.key, 3)
        eps = jax.random.normal(k_eps, (h, e, 4))
        (loss, ((env_final, carry_final), traj)), grads = actor_gradient(ts.actor_params, ts, eps)
        upd, aopt = actor_opt.update(grads, ts.actor_opt, ts.actor_params)
        ap = optax.apply_updates(ts.actor_params, upd)
        if cfg.critic and cfg.train_critic:
            cp, copt, tp, closs, vmean = critic_update(ts, traj, k_c)
        else:
            cp, copt, tp, closs, vmean = ts.critic_params, ts.critic_opt, ts.target_params, 0.0, 0.0
        stats = ts.obs_stats.update(traj["obs"])
        n_done = jnp.maximum(traj["done"].sum(), 1)
        metrics = dict(
            actor_loss=loss,
            critic_loss=closs,
            value_mean=vmean,
            grad_norm=optax.tree_utils.tree_norm(grads),
            reward=traj["raw_reward"].mean(),
            episodes=traj["done"].sum(),
            train_success=traj["success"].sum() / n_done,
            train_collision=traj["collision"].sum() / n_done,
            train_traversed=traj["traversed"].sum() / n_done,
            log_std=ap["params"]["log_std"].mean(),
        )
        if not cfg.train_critic:
            stats = ts.obs_stats  # a frozen critic keeps its normaliser too
        new = TrainState(
            ap,
            cp,
            tp,
            aopt,
            copt,
            stats,
            jax.lax.stop_gradient(env_final),
            carry_final,
            key,
            ts.iteration + 1,
            ts.gate_roll_max,
            ts.past_gate,
        )
        return new, metrics

    return dict(
        init=init,
        rollout_loss=rollout_loss,
        actor_gradient=actor_gradient,
        critic_update=critic_update,
        iteration=iteration,
    )


def init_from_run(ts: TrainState, run_dir: str, actor_only: bool = False) -> TrainState:
    """Copy actor, critic, target critic and normaliser of another run into ``ts`` (fine-tuning; with
    ``actor_only`` the actor alone); the optimisers, the environment batch and the iteration counter stay those of
    ``ts``."""
    _, ap, stats, cp, tp = load_policy(run_dir)
    shapes = lambda t: jax.tree.map(jnp.shape, t)  # noqa: E731
    if shapes(ap) != shapes(ts.actor_params) or (not actor_only and shapes(cp) != shapes(ts.critic_params)):
        raise ValueError(f"networks in {run_dir} have other layer sizes than this config's (set hidden to match)")
    if actor_only:
        return ts.replace(actor_params=ap)
    return ts.replace(actor_params=ap, critic_params=cp, target_params=tp, obs_stats=stats)


def warm_start_critic(ts: TrainState, run_dir: str) -> TrainState:
    """Copy the critic, the target critic and the observation normaliser of a stage-1 run into ``ts``
    (SPEC §10 stage-2 warm start); the critic's optimiser starts afresh."""
    _, _, stats, cp, tp = load_policy(run_dir)
    shapes = lambda t: jax.tree.map(jnp.shape, t)  # noqa: E731
    if shapes(cp) != shapes(ts.critic_params):
        raise ValueError(f"critic in {run_dir} has other layer sizes than this config's (set hidden to match)")
    return ts.replace(critic_params=cp, target_params=tp, obs_stats=stats)


def shard_state(ts: TrainState, devices=None) -> TrainState:
    """Place the environment batch across ``devices`` (default: all visible) along its leading axis and
    replicate everything else; the jitted iteration then runs data-parallel (XLA inserts the reductions)."""
    devices = list(devices or jax.devices())
    if len(devices) == 1:
        return ts
    n = jax.tree.leaves(ts.env_state)[0].shape[0]
    if n % len(devices):
        raise ValueError(f"num_envs={n} must be divisible by the {len(devices)} devices")
    mesh = jax.sharding.Mesh(np.array(devices), ("env",))
    batch = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("env"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    env_state = jax.tree.map(lambda x: jax.device_put(x, batch), ts.env_state)
    rest = jax.tree.map(lambda x: jax.device_put(x, rep), ts.replace(env_state=None))
    return rest.replace(env_state=env_state)


# -------------------------------------------------------------------------------------------- evaluation


# ------------------------------------------------------------------------------------- checkpoints / IO


def save_checkpoint(out_dir: str, cfg: QPGConfig, ts: TrainState, extra: dict | None = None):
    """checkpoint.msgpack (the whole TrainState: exact resume) + policy.msgpack (actor + normaliser +
    critic, small) + config.json, each written atomically."""
    os.makedirs(out_dir, exist_ok=True)
    ts = jax.device_get(ts)
    atomic_write(os.path.join(out_dir, "checkpoint.msgpack"), flax.serialization.to_bytes(ts))
    policy = dict(
        actor_params=ts.actor_params,
        critic_params=ts.critic_params,
        target_params=ts.target_params,
        obs_stats=ts.obs_stats,
        iteration=ts.iteration,
    )
    atomic_write(os.path.join(out_dir, "policy.msgpack"), flax.serialization.to_bytes(policy))
    meta = dict(config=config_to_dict(cfg), **(extra or {}))
    atomic_write(os.path.join(out_dir, "config.json"), json.dumps(meta, indent=2).encode())


def mastered_roll(ckpt_dir: str, cfg: QPGConfig | None = None) -> float:
    """The gate-roll range [rad] a checkpoint was trained to: for a roll-curriculum run, the widest range whose
    curriculum evaluation reached the threshold (``curriculum.csv``; the start range if none did); otherwise the
    config's ``env.gate_roll_max``."""
    cfg = cfg or load_config(ckpt_dir)
    path = os.path.join(ckpt_dir, "curriculum.csv")
    if not cfg.roll_curriculum or not os.path.exists(path):
        return cfg.env.gate_roll_max
    with open(path) as f:
        rows = list(csv.DictReader(f))
    passed = [float(r["roll_deg"]) for r in rows if float(r["success"]) >= cfg.roll_threshold]
    return math.radians(max(passed)) if passed else initial_roll(cfg)


# ------------------------------------------------------------------------------------------- host loop


def _fmt_time(s: float) -> str:
    return f"{int(s // 60)}m{int(s % 60):02d}s"


def train(cfg: QPGConfig, out_dir: str, resume: bool = True, log=print, stop_at: int | None = None) -> TrainState:
    """Train with progress output, CSV metrics, periodic evaluation and resumable checkpoints.

    ``stop_at`` ends this call after that iteration (with a checkpoint); running again resumes exactly."""
    return _train_runs(cfg, [out_dir], [cfg.run.seed], resume, log, stop_at)[0]


def train_phases(cfg: QPGConfig, out_dir: str, phases, resume: bool = True, log=print) -> str | None:
    """Train in phases, each with its own clearance weight: ``phases`` is a sequence of (env.w_clear, iterations).

    Phase k is the run directory ``out_dir/phase<k>`` (1-based), trained to its iterations (``stop_at``; the learning
    rates keep decaying over ``cfg.iterations``); every phase after the first starts from the previous one's actor,
    critic, target critic and normaliser with fresh optimisers (``init_from``), the first from ``cfg.init_from`` or
    random initialisation. The result is the last phase's ``best`` (its best periodic evaluation), or its last
    policy where no evaluation succeeded; its config.json and policy.msgpack are copied to ``out_dir``, which then
    evaluates like any run. ``cfg.run.max_minutes`` (if set) bounds the whole call: a phase stopped by it ends the call
    (None is returned), and running again resumes the phase that was under way. Returns the result's directory."""
    phases = [(float(w), int(n)) for w, n in phases]
    if not phases or any(n < 1 or n > cfg.iterations or w < 0 for w, n in phases):
        raise ValueError(f"phases must be (w_clear >= 0, 1 <= iterations <= {cfg.iterations}) pairs, got {phases}")
    prev, t0 = cfg.init_from, time.time()
    for k, (w, n) in enumerate(phases, 1):
        d = os.path.join(out_dir, f"phase{k}")
        left = cfg.run.max_minutes - (time.time() - t0) / 60  # a phase begun past the limit trains one iteration
        log(f"phase {k}/{len(phases)}: w_clear {w:g}, {n} iterations -> {d}")
        phase = replace(
            cfg,
            env=replace(cfg.env, w_clear=w),
            init_from=prev,
            max_minutes=max(left, 1e-6) if cfg.run.max_minutes > 0 else 0.0,
        )
        if int(train(phase, d, resume=resume, log=log, stop_at=n).iteration) < n:
            return None  # stopped by the time limit: the same call again goes on from here
        prev = d
    best = os.path.join(prev, "best")
    result = best if os.path.exists(os.path.join(best, "policy.msgpack")) else prev
    for name in ("config.json", "policy.msgpack"):
        with open(os.path.join(result, name), "rb") as f:
            atomic_write(os.path.join(out_dir, name), f.read())
    log(f"result: {result} (copied to {out_dir})")
    return result


def train_seeds(
    cfg: QPGConfig, out_dir: str, seeds, resume: bool = True, log=print, stop_at: int | None = None
) -> list[TrainState]:
    """Train one run per seed in a single program (the iteration vmapped over a leading seed axis of the state).

    Run k is the complete run directory ``out_dir/seed_<seeds[k]>`` (its config has ``seed=seeds[k]``; checkpoint,
    CSVs, evaluations and curriculum of its own), the same run ``train`` would make with that seed up to floating-
    point rounding, and each resumes from its own checkpoint. On one device: memory grows with the number of
    seeds."""
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
    if len(seeds) > 1 and len(jax.devices()) > 1:
        raise ValueError("several seeds run on one device; with several devices train one seed per call (sharded)")
    return _train_runs(cfg, [os.path.join(out_dir, f"seed_{s}") for s in seeds], seeds, resume, log, stop_at)


@functools.lru_cache(maxsize=4)
def make_seeds_trainer(cfg: QPGConfig):
    """(init(key) -> TrainState, iteration(stacked TrainState) -> (stacked TrainState, stacked metrics)), the
    iteration vmapped over the leading seed axis; both jitted."""
    parts = trainer_parts(cfg)
    return jax.jit(parts["init"]), jax.jit(jax.vmap(parts["iteration"]))


def _per_seed(metrics: dict, key: str) -> str:
    return "/".join(f"{float(v):.2f}" for v in metrics[key])


def stack_runs(states: list) -> TrainState:
    """Several runs' TrainStates as the seeds program's one state, stacked along a leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def _take(tree, k: int):
    """Run k of a stacked state (the inverse of ``stack_runs``)."""
    return jax.tree.map(lambda x: x[k], tree)


def _start_run(cfg: QPGConfig, out_dir: str, init, resume: bool, log) -> tuple[TrainState, float]:
    """A run's initial state (fresh, resumed from its checkpoint, or initialised from another run) and the training
    seconds it already has."""
    os.makedirs(out_dir, exist_ok=True)
    ckpt = os.path.join(out_dir, "checkpoint.msgpack")
    ts = init(jax.random.PRNGKey(cfg.run.seed))
    if resume and os.path.exists(ckpt):
        saved = load_config(out_dir)
        if replace(saved, max_minutes=cfg.run.max_minutes) != cfg:  # a time limit may change per call
            raise ValueError(f"{out_dir} holds a run with a different config; use another --out or --no-resume")
        with open(ckpt, "rb") as f:
            saved_state = flax.serialization.msgpack_restore(f.read())
        # checkpoints written before the past-gate curriculum existed resume with the config's probability
        saved_state.setdefault("past_gate", np.asarray(initial_past_gate(cfg), np.float32))
        ts = flax.serialization.from_state_dict(ts, saved_state)
        with open(os.path.join(out_dir, "config.json")) as f:
            elapsed = json.load(f).get("train_seconds", 0.0)
        log(f"resumed from {ckpt} at iteration {int(ts.iteration)}")
        return ts, elapsed
    if cfg.init_from:
        ts = init_from_run(ts, cfg.init_from, actor_only=not cfg.init_critic)
        log(
            f"{'actor' if not cfg.init_critic else 'actor, critic, target critic and normaliser'} initialised from "
            f"{cfg.init_from}"
        )
    if cfg.critic_from and not (cfg.init_from and cfg.init_critic):
        ts = warm_start_critic(ts, cfg.critic_from)
        log(f"critic, target critic and normaliser warm-started from {cfg.critic_from}")
    return ts, 0.0


def _train_runs(cfg: QPGConfig, out_dirs: list[str], seeds: list[int], resume: bool, log, stop_at) -> list:
    """The training loop of ``train`` (one run) and ``train_seeds`` (several, vmapped)."""
    n = len(out_dirs)
    cfgs = [replace(cfg, seed=s) for s in seeds]
    init, iteration = make_trainer(cfgs[0]) if n == 1 else make_seeds_trainer(replace(cfg, seed=0))
    t_start = time.time()
    started = [_start_run(c, d, init, resume, log) for c, d in zip(cfgs, out_dirs)]
    train_seconds = [e for _, e in started]
    start_its = sorted({int(ts.iteration) for ts, _ in started})
    if len(start_its) > 1:
        raise ValueError(f"the runs {out_dirs} stand at different iterations {start_its}; resume them one by one")
    start_it = start_its[0]
    if n == 1:
        ts = started[0][0]
        if len(jax.devices()) > 1:
            ts = shard_state(ts)
            log(f"environment batch sharded over {len(jax.devices())} devices")
    else:
        ts = stack_runs([t for t, _ in started])
        log(f"{n} seeds ({', '.join(map(str, seeds))}) in one program -> {os.path.dirname(out_dirs[0])}/seed_*")
    run_ts = (lambda k: ts) if n == 1 else (lambda k: _take(ts, k))  # noqa: E731  (late-bound: the current ts)
    if start_it >= min(cfg.iterations, stop_at or cfg.iterations):
        log(f"already at iteration {start_it} (iterations {cfg.iterations}, stop at {stop_at})")
        return [run_ts(k) for k in range(n)]
    rolls = [float(run_ts(k).gate_roll_max) for k in range(n)]
    pasts = [float(run_ts(k).past_gate) for k in range(n)]
    tbs = [tensorboard_writer(d, log) if cfg.run.tensorboard else None for d in out_dirs]
    for d in out_dirs:  # rows written after the checkpoint a killed process last wrote are done again now
        for name in ("metrics.csv", "eval.csv", "curriculum.csv"):
            drop_rows_after(os.path.join(d, name), start_it)
    files = [open(os.path.join(d, "metrics.csv"), "a", newline="") for d in out_dirs]
    writers = [None] * n
    t_last = time.time()
    try:
        for it in range(start_it, cfg.iterations):
            ts, m = iteration(ts)
            m = jax.device_get(m)
            now = time.time()
            for k in range(n):
                if it > start_it:  # the first iteration of each process (a resumed one too) includes compilation
                    train_seconds[k] += now - t_last
                mk = {key: float(v if n == 1 else v[k]) for key, v in m.items()}
                row = dict(
                    iteration=it + 1,
                    minutes=train_seconds[k] / 60,
                    gate_roll_max_deg=math.degrees(rolls[k]),
                    past_gate=pasts[k],
                    **mk,
                )
                if writers[k] is None:  # a resumed run keeps the columns of its metrics.csv
                    writers[k] = csv_writer(files[k], os.path.join(out_dirs[k], "metrics.csv"), row)
                writers[k].writerow(row)
                tb_scalars(tbs[k], "train", row, it + 1)
            t_last = now
            rate = (now - t_start) / (it + 1 - start_it)
            if (it + 1) % max(1, min(10, cfg.run.eval_every or 10)) == 0 or it == start_it:
                eta = _fmt_time(rate * (cfg.iterations - it - 1))
                if n == 1:
                    log(
                        f"[{it + 1}/{cfg.iterations}] reward {mk['reward']:+.2f} actor {mk['actor_loss']:+.3f} "
                        f"critic {mk['critic_loss']:.3f} |g| {mk['grad_norm']:.2f} succ(train) {mk['train_success']:.2f} "
                        f"coll {mk['train_collision']:.2f} logσ {mk['log_std']:.2f}  {rate:.2f}s/it ETA {eta}"
                    )
                else:
                    per = functools.partial(_per_seed, m)
                    log(
                        f"[{it + 1}/{cfg.iterations}] seeds {'/'.join(map(str, seeds))}: reward {per('reward')} "
                        f"succ(train) {per('train_success')} coll {per('train_collision')}  {rate:.2f}s/it ETA {eta}"
                    )
            last = it + 1 == cfg.iterations
            over = (cfg.run.max_minutes > 0 and (now - t_start) / 60 > cfg.run.max_minutes) or (
                stop_at is not None and it + 1 >= stop_at
            )
            if cfg.run.eval_every and ((it + 1) % cfg.run.eval_every == 0 or last or over):
                for k in range(n):
                    new_roll, clean = _evaluate_run(
                        cfgs[k],
                        out_dirs[k],
                        run_ts(k),
                        it,
                        rolls[k],
                        train_seconds[k],
                        tbs[k],
                        log,
                        f"seed {seeds[k]} " if n > 1 else "",
                    )
                    if new_roll != rolls[k]:
                        rolls[k] = new_roll
                        roll = jnp.asarray(new_roll, jnp.float32)
                        ts = ts.replace(gate_roll_max=roll if n == 1 else ts.gate_roll_max.at[k].set(roll))
                    new_past = next_past_gate(cfgs[k], pasts[k], clean)
                    if new_past != pasts[k]:
                        log(
                            f"  {f'seed {seeds[k]} ' if n > 1 else ''}past-gate starts on: {new_past:.2f} of the resets"
                        )
                        pasts[k] = new_past
                        past = jnp.asarray(new_past, jnp.float32)
                        ts = ts.replace(past_gate=past if n == 1 else ts.past_gate.at[k].set(past))
                t_last = time.time()
            if (it + 1) % cfg.run.checkpoint_every == 0 or last or over:
                for k in range(n):
                    files[k].flush()
                    save_checkpoint(out_dirs[k], cfgs[k], run_ts(k), dict(train_seconds=train_seconds[k]))
            if over:
                log(f"stopping at iteration {it + 1} (resume with the same command)")
                break
    finally:
        for f in files:
            f.close()
        for tb in tbs:
            if tb is not None:
                tb.close()
    sys.stdout.flush()
    return [run_ts(k) for k in range(n)]


def _evaluate_run(
    cfg: QPGConfig, out_dir: str, ts: TrainState, it: int, roll: float, train_seconds: float, tb, log, prefix: str = ""
) -> tuple[float, float]:
    """The periodic evaluation of one run after iteration ``it`` (0-based): the curriculum's stage (when on) and SPEC's
    full distribution; writes curriculum.csv / eval.csv. Returns the next training roll range [rad] and the clean
    traversal rate on the training range (the curriculum's evaluation when it ran, else the full distribution's)."""
    policy = make_policy(cfg, ts.actor_params, ts.obs_stats)
    new_roll, sev = roll, None
    if cfg.roll_curriculum and roll < cfg.env.gate_roll_max - 1e-6:
        stage_env = limit_gate_roll(full_distribution(cfg.env) if cfg.run.eval_full else cfg.env, roll)
        sev = evaluate(stage_env, policy, jax.random.PRNGKey(20_000 + it), cfg.run.eval_envs, batch=cfg.run.eval_envs)
        new_roll = widen_roll(cfg, roll, sev["success"])
        log(
            f"  {prefix}curriculum @ {it + 1}: success {sev['success']:.3f} on roll ±{math.degrees(roll):.0f}°"
            + (f" -> widening to ±{math.degrees(new_roll):.0f}°" if new_roll > roll else "")
        )
        with open(os.path.join(out_dir, "curriculum.csv"), "a", newline="") as cf:
            cw = csv.writer(cf)
            if cf.tell() == 0:
                cw.writerow(
                    ["iteration", "minutes", "roll_deg", "success", "clean", "collision", "stalled", "next_roll_deg"]
                )
            cw.writerow(
                [
                    it + 1,
                    train_seconds / 60,
                    math.degrees(roll),
                    sev["success"],
                    sev["clean"],
                    sev["collision"],
                    sev["stalled"],
                    math.degrees(new_roll),
                ]
            )
    # always on the full reset distribution, whatever curriculum trains
    key = jax.random.PRNGKey(10_000 + it)
    ev = evaluate(
        full_distribution(cfg.env) if cfg.run.eval_full else cfg.env,
        policy,
        key,
        cfg.run.eval_envs,
        batch=cfg.run.eval_envs,
    )
    erow = dict(
        iteration=it + 1, minutes=train_seconds / 60, **{k: v for k, v in ev.items() if not isinstance(v, dict)}
    )
    path = os.path.join(out_dir, "eval.csv")
    if ev["success"] > best_success(path):  # the policy of the best periodic evaluation so far, in <out>/best
        save_policy_run(
            os.path.join(out_dir, "best"),
            cfg,
            ts.actor_params,
            ts.obs_stats,
            ts.critic_params,
            ts.target_params,
            dict(iteration=it + 1, eval_success=ev["success"]),
        )
    append_csv_row(path, erow)
    tb_scalars(tb, "eval", erow, it + 1, flush=True)
    log(
        f"  {prefix}eval @ {it + 1}: success {ev['success']:.3f} clean {ev['clean']:.3f} traversed {ev['traversed']:.3f} "
        f"collision {ev['collision']:.3f} floor {ev['floor']:.3f} out {ev['out_of_bounds']:.3f} "
        f"stalled {ev['stalled']:.3f} d_goal {ev['median_d_goal_end']:.2f} m return {ev['mean_return']:.0f} "
        f"({cfg.run.eval_envs} episodes)"
    )
    return new_roll, float(sev["clean"] if sev is not None else ev["clean"])
