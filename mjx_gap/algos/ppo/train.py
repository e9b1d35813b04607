"""PPO trainer: same environment, observation, networks and normaliser as QPG; no gradient through the
simulator (actions are sampled, stop-gradiented and scored by likelihood ratios)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjx_gap.algos.ppo.losses import gae, ppo_loss, tanh_gaussian_logprob
from mjx_gap.env import PRIVILEGED_DIM, EnvConfig, GapEnv, VecEnv, full_distribution
from mjx_gap.networks import Actor, Critic, RunningStats


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    env: EnvConfig = EnvConfig()
    num_envs: int = 1024
    horizon: int = 64
    """Rollout length per iteration."""
    iterations: int = 25000
    gamma: float = 0.99
    lam: float = 0.95
    lr: float = 3e-4
    epochs: int = 4
    minibatches: int = 4
    clip: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    reward_scale: float = 0.1
    log_std_init: float = -1.0
    """PPO needs exploration noise (QPG does not); SHAC's −1."""
    hidden: tuple[int, ...] = (256, 256, 256)
    grad_clip: float = 1.0
    seed: int = 0


@struct.dataclass
class PPOState:
    actor_params: dict
    critic_params: dict
    opt: optax.OptState
    obs_stats: RunningStats
    env_state: object
    key: jax.Array
    iteration: jax.Array


def _actor(cfg: PPOConfig) -> Actor:
    """The expert actor with its thrust bias at hover (SPEC §6)."""
    hover = cfg.env.params.hover_action
    return Actor(cfg.hidden, (float(np.arctanh(hover[0])), 0.0, 0.0, 0.0), cfg.log_std_init)


@functools.lru_cache(maxsize=4)
def _policy_apply(cfg: PPOConfig):
    """Deterministic policy ``apply(params, obs, carry)``, one function per config (evaluation compiles once)."""
    actor = _actor(cfg)

    def apply(params, obs, carry):
        actor_params, stats = params
        return jnp.tanh(actor.apply(actor_params, stats.normalize(obs["privileged"]))[0]), carry

    return apply


@functools.lru_cache(maxsize=4)
def make_ppo(cfg: PPOConfig):
    """(init(key) -> PPOState, iteration(PPOState) -> (PPOState, metrics)), both jitted."""
    venv = VecEnv(GapEnv(cfg.env), cfg.num_envs)
    actor = _actor(cfg)
    critic = Critic(cfg.hidden)
    updates = cfg.iterations * cfg.epochs * cfg.minibatches
    opt = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(optax.linear_schedule(cfg.lr, 0.0, updates)))
    h, e = cfg.horizon, cfg.num_envs

    def init(key):
        ka, kc, ke, key = jax.random.split(key, 4)
        dummy = jnp.zeros((PRIVILEGED_DIM,))
        params = (actor.init(ka, dummy), critic.init(kc, dummy))
        env_state = venv.reset(ke, desync=True)  # every batch mixes all episode phases (see VecEnv.reset)
        stats = RunningStats.create(PRIVILEGED_DIM).update(env_state.obs["privileged"])
        return PPOState(params[0], params[1], opt.init(params), stats, env_state, key, jnp.zeros((), jnp.int32))

    def iteration(st: PPOState):
        key, k_roll, k_mb = jax.random.split(st.key, 3)
        norm = st.obs_stats.normalize

        def body(env_state, k):
            obs = env_state.obs["privileged"]
            mu, log_std = actor.apply(st.actor_params, norm(obs))
            x = mu + jax.random.normal(k, mu.shape) * jnp.exp(log_std)
            nxt, stepped = venv.step(env_state, jnp.tanh(x))
            v = critic.apply(st.critic_params, norm(obs))
            nv = jnp.where(stepped.terminated, 0.0, critic.apply(st.critic_params, norm(stepped.obs["privileged"])))
            out = dict(
                obs=obs,
                x=x,
                logp=tanh_gaussian_logprob(x, mu, log_std),
                r=stepped.reward * cfg.reward_scale,
                v=v,
                nv=nv,
                done=stepped.done,
                raw=stepped.reward,
                success=stepped.metrics["success"] & stepped.done,
                ended=stepped.done,
            )
            return nxt, out

        env_state, traj = jax.lax.scan(body, st.env_state, jax.random.split(k_roll, h))
        traj = jax.lax.stop_gradient(traj)
        adv, ret = gae(traj["r"], traj["v"], traj["nv"], traj["done"], cfg.gamma, cfg.lam)
        flat = {k: traj[k].reshape((h * e,) + traj[k].shape[2:]) for k in ("obs", "x", "logp", "v")}
        flat["adv"], flat["ret"] = adv.reshape(-1), ret.reshape(-1)

        def loss_fn(params, mb):
            mu, log_std = actor.apply(params[0], norm(mb["obs"]))
            logp = tanh_gaussian_logprob(mb["x"], mu, log_std)
            a = (mb["adv"] - mb["adv"].mean()) / (mb["adv"].std() + 1e-8)
            ent = jnp.sum(log_std)
            return ppo_loss(
                logp,
                mb["logp"],
                a,
                critic.apply(params[1], norm(mb["obs"])),
                mb["ret"],
                cfg.clip,
                cfg.vf_coef,
                ent,
                cfg.ent_coef,
            )

        def epoch(carry, k):
            params, o = carry
            perm = jax.random.permutation(k, h * e).reshape(cfg.minibatches, -1)

            def mb_step(carry, idx):
                params, o = carry
                (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(params, jax.tree.map(lambda x: x[idx], flat))
                u, o = opt.update(g, o, params)
                return (optax.apply_updates(params, u), o), loss

            (params, o), losses = jax.lax.scan(mb_step, (params, o), perm)
            return (params, o), losses.mean()

        params = (st.actor_params, st.critic_params)
        (params, o), losses = jax.lax.scan(epoch, (params, st.opt), jax.random.split(k_mb, cfg.epochs))
        n_done = jnp.maximum(traj["ended"].sum(), 1)
        metrics = dict(
            loss=losses[-1],
            reward=traj["raw"].mean(),
            train_success=traj["success"].sum() / n_done,
            episodes=traj["ended"].sum(),
        )
        new = PPOState(params[0], params[1], o, st.obs_stats.update(traj["obs"]), env_state, key, st.iteration + 1)
        return new, metrics

    return jax.jit(init), jax.jit(iteration)


def load_ppo_policy(run_dir: str):
    """(PPOConfig, deterministic Policy) of a PPO run directory: from its policy.msgpack (actor, critic,
    normaliser), or, for runs written before that file existed, from the full checkpoint.msgpack."""
    import json
    import os

    import flax.serialization

    from mjx_gap.policy import Policy

    cfg_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(cfg_path):
        raise FileNotFoundError(f"no config.json in {run_dir!r}: not a run directory")
    with open(cfg_path) as f:
        meta = json.load(f)
    if meta.get("algo") != "ppo":
        raise ValueError(f'{run_dir!r} is not a PPO run (config.json has no "algo": "ppo")')
    cfg = ppo_config_from_dict(meta["config"])
    dummy = jnp.zeros((PRIVILEGED_DIM,))
    template = dict(
        actor_params=_actor(cfg).init(jax.random.PRNGKey(0), dummy),
        critic_params=Critic(cfg.hidden).init(jax.random.PRNGKey(0), dummy),
        obs_stats=RunningStats.create(PRIVILEGED_DIM),
        iteration=jnp.zeros((), jnp.int32),
    )
    path, ckpt = os.path.join(run_dir, "policy.msgpack"), os.path.join(run_dir, "checkpoint.msgpack")
    if os.path.exists(path):
        with open(path, "rb") as f:
            p = flax.serialization.from_bytes(template, f.read())
    elif os.path.exists(ckpt):
        with open(ckpt, "rb") as f:
            raw = flax.serialization.msgpack_restore(f.read())
        p = flax.serialization.from_state_dict(template, {k: raw[k] for k in template})
    else:
        raise FileNotFoundError(f"no policy.msgpack or checkpoint.msgpack in {run_dir!r}")
    return cfg, Policy(_policy_apply(cfg), (p["actor_params"], p["obs_stats"]), 0)


def ppo_config_from_dict(d: dict) -> PPOConfig:
    from mjx_gap.rundir import env_config_from_dict

    d = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return PPOConfig(env=env_config_from_dict(d.pop("env")), **d)


def train_ppo(
    cfg: PPOConfig,
    out_dir: str,
    eval_every: int = 100,
    eval_envs: int = 256,
    max_minutes: float = 0.0,
    checkpoint_every: int = 100,
    resume: bool = True,
    stop_at: int = 0,
    log=print,
) -> PPOState:
    """Host loop: metrics.csv and eval.csv in the same format as QPG's (for viz.curves), progress lines,
    config.json and checkpoint.msgpack (the whole PPOState: re-running with the same ``out_dir`` resumes
    exactly; a different config is refused). ``stop_at``: stop (and checkpoint) after that iteration."""
    import json
    import os
    import time

    import flax.serialization

    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import Policy
    from mjx_gap.rundir import append_csv_row, atomic_write, config_to_dict

    os.makedirs(out_dir, exist_ok=True)
    ckpt, cfg_path = os.path.join(out_dir, "checkpoint.msgpack"), os.path.join(out_dir, "config.json")
    resuming = resume and os.path.exists(ckpt)
    if resuming:
        with open(cfg_path) as f:
            saved = ppo_config_from_dict(json.load(f)["config"])
        if saved != cfg:
            raise ValueError(f"{out_dir} holds a PPO run with another config; use another --out or --no-resume")
    init, iteration = make_ppo(cfg)
    st = init(jax.random.PRNGKey(cfg.seed))
    if resuming:
        with open(ckpt, "rb") as f:
            st = flax.serialization.from_bytes(st, f.read())
        log(f"resumed PPO from {ckpt} at iteration {int(st.iteration)}")
    else:
        for name in ("metrics.csv", "eval.csv"):
            if os.path.exists(os.path.join(out_dir, name)):
                os.remove(os.path.join(out_dir, name))

    def save():
        host = jax.device_get(st)
        atomic_write(ckpt, flax.serialization.to_bytes(host))
        policy = dict(
            actor_params=host.actor_params,
            critic_params=host.critic_params,
            obs_stats=host.obs_stats,
            iteration=host.iteration,
        )
        atomic_write(os.path.join(out_dir, "policy.msgpack"), flax.serialization.to_bytes(policy))
        meta = {"algo": "ppo", "config": config_to_dict(cfg), "train_seconds": train_s}
        atomic_write(cfg_path, json.dumps(meta, indent=2).encode())

    t0 = time.time()
    start = int(st.iteration)
    # wall-clock minutes of the iterations (evaluations and compilation left out, as QPG counts them); carried over a resume
    train_s = 0.0
    if resuming:
        with open(cfg_path) as f:
            train_s = float(json.load(f).get("train_seconds", 0.0))
    t_last = t0
    for it in range(start, cfg.iterations):
        st, m = iteration(st)
        m = {k: float(v) for k, v in jax.device_get(m).items()}
        now = time.time()
        if it > start:  # the first iteration of a process includes compilation
            train_s += now - t_last
        t_last = now
        append_csv_row(os.path.join(out_dir, "metrics.csv"), dict(iteration=it + 1, minutes=train_s / 60, **m))
        if (it + 1) % 10 == 0:
            eta = (time.time() - t0) / (it + 1 - start) * (cfg.iterations - it - 1)
            log(
                f"[{it + 1}/{cfg.iterations}] PPO reward {m['reward']:+.2f} loss {m['loss']:.3f}  ETA {eta / 60:.1f} min"
            )
        over = (max_minutes > 0 and (time.time() - t0) / 60 > max_minutes) or (stop_at > 0 and it + 1 >= stop_at)
        if eval_every and ((it + 1) % eval_every == 0 or it + 1 == cfg.iterations or over):
            policy = Policy(_policy_apply(cfg), (st.actor_params, st.obs_stats), 0)
            # on SPEC's full reset distribution, as QPG evaluates (the training one may start drones past the gate)
            ev = evaluate(
                full_distribution(cfg.env), policy, jax.random.PRNGKey(10_000 + it), eval_envs, batch=eval_envs
            )
            erow = dict(
                iteration=it + 1, minutes=train_s / 60, **{k: v for k, v in ev.items() if not isinstance(v, dict)}
            )
            append_csv_row(os.path.join(out_dir, "eval.csv"), erow)
            log(f"  eval @ {it + 1}: success {ev['success']:.3f} traversed {ev['traversed']:.3f}")
            t_last = time.time()
        if (checkpoint_every and (it + 1) % checkpoint_every == 0) or it + 1 == cfg.iterations or over:
            save()
        if over:
            log(f"stopping at iteration {it + 1} (resume with the same command)")
            break
    return st
