"""Behaviour cloning of the privileged actor on demonstrations (``demos.collect``), into a QPG run directory.

The actor (the network of ``init_from``'s config, started from its weights) is fitted by Adam to the demonstrated
actions: loss = mean over valid steps of ‖tanh μ(normalise(o)) − a‖². With ``refit_normaliser`` the observation
normaliser is first re-estimated on the demonstrations (whose attitudes reach the gates' rolls; an expert's running
statistics can have been gathered mostly at hover, where they clip a steep roll) and given a large count, so that a
later QPG fine-tune's running update leaves it practically fixed. The critic, target critic and config are copied
from ``init_from`` unchanged: after a refit the critic sees other normalised inputs, so fine-tune with a
value-gradient warm-up (``train.expert --init-from BC_RUN --set value_grad_warmup=100``).

The output folder is a QPG run directory (config.json, policy.msgpack): ``train.evaluate``, ``viz.rollout`` and
``train.expert --init-from`` accept it; ``bc.json`` beside it holds this config and the fit's history.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap.config import replace
from mjx_gap.env import PRIVILEGED_DIM
from mjx_gap.networks import RunningStats, widen_mlp
from mjx_gap.policy import ActorSpec, load_policy, networks
from mjx_gap.rundir import atomic_write, load_config, save_policy_run


@dataclasses.dataclass(frozen=True)
class BCConfig:
    init_from: str = "pretrained/expert_first"
    """QPG run directory whose networks (sizes and weights), critic and config the clone starts from."""
    updates: int = 3000
    """Adam updates (cosine decay of the learning rate to 5 % over them)."""
    batch_size: int = 4096
    """Demonstration steps per update (sampled uniformly among the valid steps)."""
    lr: float = 1e-3
    refit_normaliser: bool = True
    normaliser_count: float = 1e8
    """Count given to a refitted normaliser (how many observations it stands for in later running updates)."""
    val_fraction: float = 0.1
    """Share of the demonstrations (whole plans) held out for the validation loss."""
    hidden: tuple[int, ...] = ()
    """Layer sizes of the clone (and of its critic); () keeps ``init_from``'s. Other sizes start both networks
    afresh (seeded by ``seed``) instead of from ``init_from``'s weights, unless ``widen``."""
    widen: bool = False
    """With ``hidden`` a whole multiple of ``init_from``'s sizes (same depth): start both networks from
    ``init_from``'s, widened to the same functions (``networks.widen_mlp``, copies told apart by ``widen_noise``)."""
    widen_noise: float = 0.01
    seed: int = 0

    def __post_init__(self):
        if self.widen and not self.hidden:
            raise ValueError("widen needs the new layer sizes (hidden)")
        if self.updates < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError("updates, batch_size and lr must be positive")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")


def demo_arrays(demos: dict, only_feasible: bool = True):
    """(obs (N, 29), action (N, 4), plan index (N,)) of the valid steps of the (feasible) demonstrations."""
    obs, act, valid = demos["obs"], demos["action"], demos["valid"]
    if obs.ndim != 3 or obs.shape[-1] != PRIVILEGED_DIM or act.shape != obs.shape[:2] + (4,):
        raise ValueError(
            f"demos: obs must be (B, S, {PRIVILEGED_DIM}) and action (B, S, 4); got {obs.shape}, {act.shape}"
        )
    keep = valid & (demos["feasible"][:, None] if only_feasible else True)
    if not keep.any():
        raise ValueError("no valid demonstration step (no feasible plan?)")
    plan = np.broadcast_to(np.arange(obs.shape[0])[:, None], keep.shape)
    return obs[keep].astype(np.float32), act[keep].astype(np.float32), plan[keep]


def fitted_stats(obs, count: float) -> RunningStats:
    """A normaliser with the mean and variance of obs (N, 29) and the given count."""
    obs = jnp.asarray(obs)
    return RunningStats(obs.mean(0), obs.var(0), jnp.asarray(count, jnp.float32))


def bc_loss(actor: ActorSpec, params, stats: RunningStats, obs, act):
    """Mean squared error between the deterministic action tanh μ and the demonstrated one; obs (N, 29), act (N, 4)."""
    mu, _, _ = actor.apply(params, {"privileged": obs}, stats, None)
    return jnp.mean(jnp.sum((jnp.tanh(mu) - act) ** 2, -1))


def fit(cfg: BCConfig, demos: dict, log=print):
    """Clone the demonstrations. Returns (qpg config, actor params, normaliser, critic, target, history), history a
    list of dicts (update, train loss, validation loss) every 10 % of the updates."""
    qcfg = load_config(cfg.init_from)
    if qcfg.net.actor != "mlp":
        raise ValueError(
            f"{cfg.init_from}: behaviour cloning is for the privileged (mlp) actor, not {qcfg.net.actor!r}"
        )
    _, actor_params, stats, critic, target = load_policy(cfg.init_from)
    if cfg.hidden and tuple(cfg.hidden) != tuple(qcfg.net.hidden):
        qcfg = replace(qcfg, hidden=tuple(cfg.hidden))
        k_a, k_c = jax.random.split(jax.random.PRNGKey(cfg.seed))
        if cfg.widen:
            wide = lambda p, k: widen_mlp(p, cfg.hidden, k, cfg.widen_noise)  # noqa: E731
            actor_params = {"params": {**actor_params["params"], "MLP_0": wide(actor_params["params"]["MLP_0"], k_a)}}
            critic = {"params": {"MLP_0": wide(critic["params"]["MLP_0"], k_c)}}
            target = {"params": {"MLP_0": wide(target["params"]["MLP_0"], k_c)}}
        else:
            net, critic_net = networks(qcfg)
            actor_params = net.init(k_a)
            critic = target = critic_net.init(k_c, jnp.zeros((PRIVILEGED_DIM,)))
    obs, act, plan = demo_arrays(demos)
    rng = np.random.default_rng(cfg.seed)
    plans = np.unique(plan)
    held = rng.permutation(plans)[: int(round(cfg.val_fraction * len(plans)))]
    is_val = np.isin(plan, held)
    tr_obs, tr_act = jnp.asarray(obs[~is_val]), jnp.asarray(act[~is_val])
    va_obs, va_act = jnp.asarray(obs[is_val]), jnp.asarray(act[is_val])
    if cfg.refit_normaliser:
        stats = fitted_stats(obs, cfg.normaliser_count)
    actor = ActorSpec(qcfg)
    opt = optax.adam(optax.cosine_decay_schedule(cfg.lr, cfg.updates, 0.05))
    loss = lambda p, o, a: bc_loss(actor, p, stats, o, a)  # noqa: E731

    @jax.jit
    def update(p, s, key, x, y):  # the data are arguments, not constants folded into the compiled function
        i = jax.random.randint(key, (cfg.batch_size,), 0, x.shape[0])
        val, g = jax.value_and_grad(loss)(p, x[i], y[i])
        u, s = opt.update(g, s)
        return optax.apply_updates(p, u), s, val

    evaluate = jax.jit(loss)
    params, state, key = actor_params, opt.init(actor_params), jax.random.PRNGKey(cfg.seed)
    history, every = [], max(1, cfg.updates // 10)
    if log:
        log(
            f"behaviour cloning: {int(tr_obs.shape[0])} training steps from {len(plans) - len(held)} plans, "
            f"{int(va_obs.shape[0])} validation steps from {len(held)} plans; {cfg.updates} updates"
        )
    t1 = None  # the clock starts after the first update, which compiles
    for i in range(cfg.updates):
        key, k = jax.random.split(key)
        params, state, tr = update(params, state, k, tr_obs, tr_act)
        if i == 0:
            tr.block_until_ready()
            t1 = time.time()
        if (i + 1) % every == 0 or i == 0:
            va = float(evaluate(params, va_obs, va_act)) if va_obs.shape[0] else float("nan")
            row = dict(update=i + 1, train_loss=float(tr), val_loss=va)
            history.append(row)
            if log:
                eta = f"  ETA {(time.time() - t1) / i * (cfg.updates - i - 1) / 60:.1f} min" if i > 0 else ""
                log(f"  update {i + 1:6d}/{cfg.updates}: train {row['train_loss']:.4f}  validation {va:.4f}{eta}")
    if not all(np.isfinite(r["train_loss"]) for r in history):
        raise FloatingPointError("behaviour cloning diverged (non-finite loss); try a lower lr")
    return qcfg, params, stats, critic, target, history


def save_run(out_dir: str, cfg: BCConfig, qcfg, actor_params, stats, critic, target, history, summary: dict):
    """Write a QPG run directory (policy.msgpack, config.json) and bc.json, each atomically."""
    save_policy_run(out_dir, qcfg, actor_params, stats, critic, target, dict(behaviour_cloning=dataclasses.asdict(cfg)))
    bc = dict(config=dataclasses.asdict(cfg), history=history, demos=summary)
    atomic_write(os.path.join(out_dir, "bc.json"), json.dumps(bc, indent=2).encode())


def dagger_tracked(
    cfg: BCConfig,
    env_cfg,
    teachers,
    gates,
    starts,
    goals,
    key,
    out_dir: str,
    rounds: int = 2,
    rollouts: int = 8,
    sigma: float = 0.1,
    dagger_sigma: float = 0.05,
    beta: float = 0.0,
    radius: float = float("inf"),
    chunk: int = 1024,
    dagger_from: str | None = None,
    log=print,
):
    """Behaviour cloning with the plans' LQR teachers (``tracking``; stacked (B,) with their problems).

    Round 0 (DART): every teacher flies ``rollouts`` whole episodes with action noise ``sigma``, labelling each state
    it visits; the clone is fitted to the labels. Rounds 1 … ``rounds`` (DAgger): the latest clone flies
    ``rollouts // 2`` (at least 1) episodes from every plan's start with noise ``dagger_sigma``, the teachers label
    the states it reaches (a step is the teacher's with probability ``beta``; only states within ``radius`` of the
    teacher's reference are labelled: ``demos.fly_tracked``, ``chunk`` flights at a time), and a clone is fitted
    afresh to all labels so far. Each round's clone is written to ``out_dir/round{r}`` (a QPG run directory) and the
    last one to ``out_dir`` itself; the returned history holds
    per round the fit's losses and how the clone flew from the plans' starts (deterministic, with ``env_cfg``'s
    physics): success, clean and collision rates. ``dagger_from`` (a privileged run directory, for example an earlier
    clone) adds a DAgger round flown by that policy to round 0's labels, so a single fit (``rounds=0``) already sees
    the states an existing clone reaches."""
    from mjx_gap.algos.bc import demos as dm

    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    keys = jax.random.split(key, 2 * rounds + 2)
    data = [dm.fly_tracked(env_cfg, teachers, gates, starts, goals, keys[0], rollouts, sigma, chunk=chunk)]
    history = []
    if log:
        log(
            f"DART: {data[0]['obs'].shape[0]} teacher flights (noise {sigma}), teacher success "
            f"{data[0]['success'].mean():.3f}"
        )
    if dagger_from is not None:
        k_from = jax.random.fold_in(key, 1)  # apart from the rounds' keys, so rounds=0 runs stay as they were
        data.append(
            dm.fly_tracked(
                env_cfg,
                teachers,
                gates,
                starts,
                goals,
                k_from,
                max(1, rollouts // 2),
                dagger_sigma,
                policy=dagger_from,
                beta=beta,
                radius=radius,
                chunk=chunk,
            )
        )
        if log:
            log(
                f"DAgger flights of {dagger_from}: {data[-1]['obs'].shape[0]}, labelled steps "
                f"{data[-1]['valid'].mean():.3f}, its success {data[-1]['success'].mean():.3f}"
            )
    for r in range(rounds + 1):
        demos = dm.merge(data)
        rcfg = dataclasses.replace(cfg, seed=cfg.seed + r)
        out = fit(rcfg, demos, log=log)
        run = os.path.join(out_dir, f"round{r}")
        save_run(run, rcfg, *out, summary=dict(round=r, flights=int(demos["obs"].shape[0])))
        own = dm.fly_tracked(env_cfg, teachers, gates, starts, goals, keys[2 * r + 1], 1, 0.0, policy=run, chunk=chunk)
        row = dict(
            round=r,
            flights=int(demos["obs"].shape[0]),
            train_loss=out[-1][-1]["train_loss"],
            val_loss=out[-1][-1]["val_loss"],
            success=float(own["success"].mean()),
            clean=float(own["clean"].mean()),
            collision=float(own["collision"].mean()),
        )
        history.append(row)
        if log:
            log(
                f"round {r}: {row['flights']} flights, fit {row['train_loss']:.4f} / {row['val_loss']:.4f}; the clone "
                f"from the plans' starts: success {row['success']:.3f}, clean {row['clean']:.3f}, collision "
                f"{row['collision']:.3f}"
            )
        if r < rounds:
            data.append(
                dm.fly_tracked(
                    env_cfg,
                    teachers,
                    gates,
                    starts,
                    goals,
                    keys[2 * r + 2],
                    max(1, rollouts // 2),
                    dagger_sigma,
                    policy=run,
                    beta=beta,
                    radius=radius,
                    chunk=chunk,
                )
            )
    save_run(out_dir, rcfg, *out, summary=dict(rounds=rounds, history=history))
    return out, history
