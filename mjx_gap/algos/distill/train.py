"""Distil the privileged expert into the visual actor (DAgger), into a stage-2 run directory.

The teacher is a stage-1 run (``load_policy``); the student is the visual CNN+GRU actor of ``student_cfg``
(``train.visual``'s config: cameras, features, the teacher's critic sizes). Each round flies ``episodes`` whole
episodes in ``GapEnv`` with the visual observation, from SPEC's resets (``flight_env``); at every step the executed
action is the teacher's (probability ``beta ** round``: round 0 is the teacher alone) or the student's, plus
Gaussian noise ``noise``, and the label is the teacher's deterministic action on the privileged observation. The
fit sees windows of ``window`` steps, starting at multiples of ``window``, unrolled from the student's recurrent
state at the window's first step (recorded in flight, then recomputed with the current student every
``refresh_every`` updates: ``window_carries``): loss = mean over valid steps of ‖tanh μ_student − a_teacher‖². Masks
are not stored: the fit renders them again from the recorded position, attitude and gate
(``render.render_masks``, the same function the environment uses), so a round of 256 episodes × 500 steps costs a
few megabytes.

After each round the fit is scored on ``val_episodes`` held-out flights of the teacher alone (the same ones every
round, flown again so that their recorded recurrent states are the current student's): the held-out loss beside the
fit's loss tells over-fitting (too few flights) from compounding error (the student's own states, which only the
later rounds' flights cover). Then the student flies ``eval_episodes`` of the train suite alone (deterministic) and the run directory
is written: policy.msgpack (the student actor; the teacher's critic, target critic and normaliser, so that
``train.visual --critic-from TEACHER --set init_from=RUN`` fine-tunes it with QPG and the warm-started critic),
config.json (the student's QPGConfig and this config), distill.json (per-round history), and for the resume
flights/round_R.msgpack (that round's records and Adam's state after its fit, in one file written after the
others). A run that stops between rounds (or is asked for more ``rounds`` than it has) resumes after the last round
written and continues exactly as the uninterrupted run would (each round draws its windows from its own generator);
if the flight files are missing (a run directory brought back without them), it flies the earlier rounds again under their keys with the current student (round 0, the teacher's alone, gives
the same steps; the recurrent states, and the student's steps of later rounds, are new) and Adam starts afresh, and
says so: the data keeps its size, the run is no longer bit-identical to an uninterrupted one.

With ``aux_weight`` the fit also asks a linear readout of the student's recurrent state to predict the teacher's
normalised privileged observation at every step (``fit_loss``): a target for the masks' encoder and the memory that
holds the gate and the velocity, which the imitation loss alone may skip when the previous action in the input
predicts the label (docs/results/stage2, nineteenth session).

Shapes: n episodes per round, T = episode_steps padded up to a multiple of W = window, B windows per update.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap.algos.qpg.train import (
    ActorSpec,
    QPGConfig,
    _atomic_write,
    config_to_dict,
    evaluate,
    load_policy,
    make_policy,
    save_policy_run,
)
from mjx_gap.env import EnvConfig, GapEnv, full_distribution, step_frozen
from mjx_gap.networks import encode_masks
from mjx_gap.render import render_masks


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    teacher: str = "pretrained/expert_track"
    """Stage-1 run directory whose (privileged) actor labels the actions."""
    rounds: int = 4
    """DAgger rounds; round r lets the teacher act with probability beta ** r."""
    episodes: int = 256
    """Episodes flown per round (all rounds' flights are kept for the fit)."""
    updates: int = 1000
    """Adam updates after each round."""
    batch: int = 32
    """Windows per update."""
    window: int = 32
    """Steps per window: the GRU is unrolled over them from the recorded recurrent state."""
    lr: float = 3e-4
    grad_clip: float = 1.0
    beta: float = 0.5
    noise: float = 0.05
    """Std of the Gaussian noise added to every executed action (clipped to [-1, 1]); 0: none."""
    eval_episodes: int = 256
    val_episodes: int = 64
    """Held-out teacher flights for the per-round held-out loss (0: none)."""
    chunk: int = 256
    """Episodes flown at once."""
    spec_starts: bool = True
    """Fly from SPEC §5's reset distribution (``full_distribution``), where the student is evaluated, rather than
    from the training config's curriculum starts (near-gate / past-gate states for QPG), which the teacher, a clone
    fitted from SPEC's starts, flies less well."""
    refresh_every: int = 100
    """Recompute every recorded window's starting recurrent state with the current student before the first update
    of each round and every ``refresh_every`` updates after (0: never, the states stay those of the student that
    flew). Without it the fit learns from the states of earlier students (round 0's: the untrained one) and the
    trained student, which flies from its own, does far worse than its fit loss says (DESIGN, "Stage 2 by
    distillation")."""
    aux_weight: float = 0.0
    """Weight of an auxiliary loss beside the imitation loss: a linear readout of the student's recurrent state
    predicts, at every step, the teacher's normalised privileged observation (velocity, attitude, gate corners and
    goal in the body frame, previous action: what the teacher acts on, and what the student's own inputs give only
    through the masks and their sequence). The readout is fitted with the student and is not part of its policy;
    the logged and held-out losses stay the imitation loss. 0: none (the fit of earlier sessions)."""
    init_from: str = ""
    """Start the student from the actor of this run directory (a distillation, or any run with the student's visual
    actor): a longer fit of an earlier student under new settings. Empty: a fresh initialisation."""
    seed: int = 0

    def __post_init__(self):
        for name in ("rounds", "episodes", "updates", "batch", "window", "eval_episodes", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"DistillConfig.{name} must be at least 1, not {getattr(self, name)}")
        for name in ("val_episodes", "refresh_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"DistillConfig.{name} must be at least 0, not {getattr(self, name)}")
        if not 0.0 <= self.beta <= 1.0 or self.noise < 0.0 or self.lr <= 0.0 or self.aux_weight < 0.0:
            raise ValueError(f"DistillConfig: beta in [0, 1], noise >= 0, lr > 0 and aux_weight >= 0 (got {self.beta}, "
                             f"{self.noise}, {self.lr}, {self.aux_weight})")  # fmt: skip


def padded_steps(episode_steps: int, window: int) -> int:
    """T: the episode length rounded up to whole windows."""
    return -(-episode_steps // window) * window


def flight_env(cfg: DistillConfig, student_cfg: QPGConfig) -> EnvConfig:
    """The environment the rounds fly in: the student's, with SPEC's resets when ``cfg.spec_starts``."""
    return full_distribution(student_cfg.env) if cfg.spec_starts else student_cfg.env


def eval_env(student_cfg: QPGConfig) -> EnvConfig:
    """Where each round's student is scored: SPEC's train suite (the full reset distribution), never the training
    curriculum's near-gate and past-gate starts that the student's config inherits from the teacher's."""
    return full_distribution(student_cfg.env)


@functools.lru_cache(maxsize=8)
def _collector(student_cfg: QPGConfig, teacher_cfg: QPGConfig, env_cfg: EnvConfig, n: int, window: int,
               noise: float, privileged: bool = False):  # fmt: skip
    """Jitted ``fly(teacher_params, student_params, key, beta)`` of n whole episodes in ``env_cfg`` (``flight_env``):
    (records, gates, success). Records are (n, T, ...): pos (3), quat (4), lowdim (12), label (4), valid, and with
    ``privileged`` the privileged observation (29, raw) for ``aux_weight``; carry (n, T / window, 256), the
    student's recurrent state at each window's first step."""
    env = GapEnv(env_cfg)
    steps, t_pad = student_cfg.env.episode_steps, padded_steps(student_cfg.env.episode_steps, window)
    teacher_apply = make_policy(teacher_cfg, None, None).apply
    spec = ActorSpec(student_cfg)

    @jax.jit
    def fly(teacher_params, student_params, key, beta):
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(c, k):
            s, h, ok = c
            label, _ = jax.vmap(lambda o: teacher_apply(teacher_params, o, jnp.zeros((0,))))(s.obs)
            mu, _, h_next = jax.vmap(lambda o, hc: spec.apply(student_params, o, None, hc))(s.obs, h)
            k_mix, k_eps = jax.random.split(k)
            teach = jax.random.uniform(k_mix, (n, 1)) < beta
            a = jnp.where(teach, label, jnp.tanh(mu)) + noise * jax.random.normal(k_eps, (n, 4))
            nxt = step_frozen(env, s, jnp.clip(a, -1.0, 1.0))
            rec = dict(pos=s.quad.pos, quat=s.quad.quat, lowdim=s.obs["lowdim"], label=label, valid=~s.done, carry=h)
            if privileged:
                rec["privileged"] = s.obs["privileged"]
            ok = ok | (nxt.done & ~s.done & nxt.metrics["success"])
            return (nxt, h_next, ok), rec

        init = (s0, jnp.zeros((n, spec.carry_dim)), jnp.zeros(n, bool))
        (_, _, ok), rec = jax.lax.scan(body, init, jax.random.split(k_run, steps))
        rec = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec)  # (n, steps, ...)
        pad = lambda x: jnp.pad(x, [(0, 0), (0, t_pad - steps)] + [(0, 0)] * (x.ndim - 2))  # noqa: E731
        rec = {k: pad(v) for k, v in rec.items()}
        rec["carry"] = rec["carry"][:, ::window]
        return rec, s0.gate, ok

    return fly


def window_outputs(spec: ActorSpec, rig, params, batch: dict):
    """The student over B windows: μ (B, W, 4) and its recurrent state after each step (B, W, 256). batch holds pos
    (B, W, 3), quat (B, W, 4), lowdim (B, W, 12) and carry (B, 256) and gate (a Gate stacked over B); the masks are
    rendered from pos, quat and gate, and the GRU runs over the W steps from carry."""
    masks = jax.vmap(lambda g, p, q: jax.vmap(lambda pp, qq: render_masks(pp, qq, g, rig))(p, q))(
        batch["gate"], batch["pos"], batch["quat"]
    )  # (B, W, 84, width)
    feats = encode_masks(spec.net, params, masks)  # (B, W, features): the CNN once over all B·W masks

    def step(h, x):
        f, low = x
        mu, _, h = spec.apply_features(params, low, h, f)
        return h, (mu, h)

    _, out = jax.lax.scan(step, batch["carry"], (jnp.swapaxes(feats, 0, 1), jnp.swapaxes(batch["lowdim"], 0, 1)))
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), out)


def _valid_mean(err, valid):
    """Mean of err (B, W) over the steps where valid (B, W)."""
    valid = valid.astype(jnp.float32)
    return jnp.sum(err * valid) / jnp.maximum(jnp.sum(valid), 1.0)


def window_loss(spec: ActorSpec, rig, params, batch: dict):
    """Mean over valid steps of ‖tanh μ − label‖² over B windows (``window_outputs``; batch also holds label
    (B, W, 4) and valid (B, W))."""
    return _imitation(window_outputs(spec, rig, params, batch)[0], batch)


def _imitation(mu, batch: dict):
    return _valid_mean(jnp.sum((jnp.tanh(mu) - batch["label"]) ** 2, -1), batch["valid"])


def aux_readout_init(dim: int, carry_dim: int) -> dict:
    """The auxiliary readout (``DistillConfig.aux_weight``): a linear map from the recurrent state, zero at start."""
    return dict(w=jnp.zeros((carry_dim, dim)), b=jnp.zeros(dim))


def fit_loss(spec: ActorSpec, rig, fit_params: dict, batch: dict, stats, aux_weight: float):
    """The fit's objective over B windows and its parts: imitation (``window_loss``) + aux_weight × auxiliary, the
    latter the mean over valid steps and the 29 values of (readout(h) − normalised privileged observation)²
    (``stats``: the teacher's normaliser; batch["privileged"] (B, W, 29)). fit_params: dict(actor=..., aux=...)."""
    mu, h = window_outputs(spec, rig, fit_params["actor"], batch)
    imitation = _imitation(mu, batch)
    pred = h @ fit_params["aux"]["w"] + fit_params["aux"]["b"]  # (B, W, 29)
    aux = _valid_mean(jnp.mean((pred - stats.normalize(batch["privileged"])) ** 2, -1), batch["valid"])
    return imitation + aux_weight * aux, (imitation, aux)


def window_carries(spec: ActorSpec, rig, params, records: dict, gates, window: int):
    """The student's recurrent state at the first step of every window, (n, T / window, 256), of the recorded
    episodes ``records`` (pos, quat, lowdim: (n, T, ...)) in front of ``gates``: the student (``params``) run over
    each whole episode from the zero state, its masks rendered again from the recorded poses. With the params that
    flew them, the recorded ``carry``."""

    def step(h, x):
        pos, quat, low = x  # (n, 3), (n, 4), (n, 12)
        masks = jax.vmap(lambda g, p, q: render_masks(p, q, g, rig))(gates, pos, quat)
        _, _, h_next = spec.apply_features(params, low, h, encode_masks(spec.net, params, masks))
        return h_next, h

    xs = tuple(jnp.swapaxes(records[k], 0, 1) for k in ("pos", "quat", "lowdim"))
    _, hs = jax.lax.scan(step, jnp.zeros((records["pos"].shape[0], spec.carry_dim)), xs)
    return jnp.swapaxes(hs, 0, 1)[:, ::window]


def mean_window_loss(loss_fn, data: dict, gates, window: int, batch: int) -> float:
    """The mean over valid steps of ``loss_fn`` (``window_loss`` of fixed params) over every window of ``data`` with
    a labelled step, ``batch`` windows at a time (the last batch padded with windows marked invalid: one shape, one
    compilation), each batch weighted by its valid steps: the loss of one batch holding them all."""
    starts = np.argwhere(np.asarray(data["valid"][:, ::window]))
    total, steps = 0.0, 0.0
    for i in range(0, starts.shape[0], batch):
        pick = starts[i : i + batch]
        n = pick.shape[0]
        pick = np.concatenate([pick, np.repeat(pick[-1:], batch - n, 0)])
        w = take_windows(data, gates, jnp.asarray(pick[:, 0]), jnp.asarray(pick[:, 1]), window)
        w["valid"] = w["valid"] & (jnp.arange(batch) < n)[:, None]
        v = float(jnp.sum(w["valid"]))
        total, steps = total + float(loss_fn(w)) * v, steps + v
    return total / max(steps, 1.0)


def take_windows(data: dict, gates, episode, start, window: int) -> dict:
    """The windows (episode[i], steps start[i] * window ...) of the stacked records ``data`` (n, T, ...)."""
    steps = start[:, None] * window + jnp.arange(window)[None]  # (B, W)
    keys = ("pos", "quat", "lowdim", "label", "valid") + (("privileged",) if "privileged" in data else ())
    out = {k: data[k][episode[:, None], steps] for k in keys}
    out["carry"] = data["carry"][episode, start]
    out["gate"] = jax.tree.map(lambda x: x[episode], gates)
    return out


def _stack(parts):
    return jax.tree.map(lambda *x: jnp.concatenate(x), *parts)


def distill(cfg: DistillConfig, student_cfg: QPGConfig, out_dir: str, log=print, stop_after: int | None = None):
    """DAgger rounds (see the module docstring); returns (student actor params, history). Writes ``out_dir``
    after every round; resumes after the last round found there (same configs). ``stop_after``: return once that
    many rounds are written (the rest is left for a resume)."""
    if student_cfg.actor != "visual" or not student_cfg.env.visual:
        raise ValueError("distill: the student config must be a visual one (actor='visual', env.visual=True)")
    teacher_cfg, t_actor, t_stats, t_critic, t_target = load_policy(cfg.teacher)
    if teacher_cfg.actor == "visual":
        raise ValueError(f"distill: {cfg.teacher} holds a {teacher_cfg.actor!r} actor; the teacher must be a stage-1 "
                         "(privileged) run")  # fmt: skip
    spec, rig = ActorSpec(student_cfg), student_cfg.env.rig
    key = jax.random.PRNGKey(cfg.seed)
    params = spec.init(jax.random.fold_in(key, 0))
    if cfg.init_from:
        params = _initial_student(cfg.init_from, student_cfg, params)
        log(f"student initialised from {cfg.init_from}")
    use_aux = cfg.aux_weight > 0
    # what the fit optimises: the student, and with aux_weight its readout (kept in the flight files, not the policy)
    fit_of = lambda p, readout: dict(actor=p, aux=readout) if use_aux else p  # noqa: E731
    readout = aux_readout_init(t_stats.mean.shape[-1], spec.carry_dim) if use_aux else None
    opt = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.lr))
    opt_state = opt.init(fit_of(params, readout))
    history, first = [], 0
    meta_path = os.path.join(out_dir, "distill.json")
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            saved = json.load(f)
        same = lambda d: json.loads(json.dumps(d))  # noqa: E731  (tuples read back as lists)
        if not _resumable(saved["config"], same(dataclasses.asdict(cfg))) or saved["student"] != same(
            config_to_dict(student_cfg)
        ):
            raise ValueError(f"{out_dir} holds a distillation with other settings; use another --out")
        params = _load_student(out_dir, params)
        history, first = saved["history"], len(saved["history"])

    @jax.jit
    def update(fit_params, opt_state, data, gates, episode, start):
        batch = take_windows(data, gates, episode, start, cfg.window)
        if use_aux:
            objective = lambda p: fit_loss(spec, rig, p, batch, t_stats, cfg.aux_weight)  # noqa: E731
            (_, (loss, aux)), grads = jax.value_and_grad(objective, has_aux=True)(fit_params)
        else:
            loss, grads = jax.value_and_grad(lambda p: window_loss(spec, rig, p, batch))(fit_params)
            aux = jnp.zeros(())
        upd, opt_state = opt.update(grads, opt_state, fit_params)
        return optax.apply_updates(fit_params, upd), opt_state, loss, aux

    chunk = min(cfg.chunk, cfg.episodes)
    carries = jax.jit(lambda p, rec, g: window_carries(spec, rig, p, rec, g, cfg.window))

    def refreshed(params, data, gates, upto: int):
        """``data`` with the windows' starting states of its first ``upto`` episodes recomputed by ``params``,
        ``chunk`` episodes at a time."""
        part = lambda tree, i: jax.tree.map(lambda x: x[i : i + chunk], tree)  # noqa: E731
        carry = [carries(params, part(data, i), part(gates, i)) for i in range(0, upto, chunk)]
        return dict(data, carry=jnp.concatenate([*carry, data["carry"][upto:]]))

    n_chunks = lambda episodes: -(-episodes // chunk)  # noqa: E731  (chunks of ``chunk`` that fly ``episodes``)
    fly = _collector(student_cfg, teacher_cfg, flight_env(cfg, student_cfg), chunk, cfg.window, cfg.noise, use_aux)
    held_out = jax.jit(lambda p, b: window_loss(spec, rig, p, b))

    def val_loss(params):
        """Held-out loss: the teacher's own flights (beta 1: the same every round), outside every round's keys."""
        parts = [fly((t_actor, t_stats), params, jax.random.fold_in(key, 10**6 + c), 1.0)
                 for c in range(n_chunks(cfg.val_episodes))]  # fmt: skip
        data, gates = _stack([p[0] for p in parts]), _stack([p[1] for p in parts])
        return mean_window_loss(functools.partial(held_out, params), data, gates, cfg.window, cfg.batch)

    def fly_round(r, params):
        """Round r's flights, chunk by chunk: ([records], [gates], [success]) under the round's own keys."""
        out = [fly((t_actor, t_stats), params, jax.random.fold_in(key, 1000 * (r + 1) + c), cfg.beta**r)
               for c in range(n_chunks(cfg.episodes))]  # fmt: skip
        return tuple(list(x) for x in zip(*out))

    records, gate_parts = [], []
    last = cfg.rounds if stop_after is None else min(cfg.rounds, stop_after)
    if first and first < last:  # (with no round left to fly, nothing is loaded or flown again)
        kept = _load_flights(out_dir, first, fly, (t_actor, t_stats), params, key, _fit_state(opt_state, readout))
        if kept is None:
            t0 = time.time()
            for r in range(first):
                rec, gates, _ = fly_round(r, params)
                records += rec
                gate_parts += gates
            log(f"resumed from {out_dir} after round {first} without its flight files: rounds 0-{first - 1} flown "
                f"again under their keys with the current student ({time.time() - t0:.0f} s; round 0's steps as before, "
                "the recurrent states and the later rounds' steps new), Adam's state afresh"
                + (", the auxiliary readout afresh" if use_aux else ""))  # fmt: skip
        else:
            records, gate_parts, state = kept
            opt_state, readout = state["opt_state"], state.get("aux")
            log(f"resumed from {out_dir} after round {first}, with its flights and optimiser state")
    elif first:
        log(f"resumed from {out_dir} after round {first}: no round left to fly")
    for r in range(first, last):
        t0, beta = time.time(), cfg.beta**r
        n_before = len(records)
        rec, gates, oks = fly_round(r, params)
        records += rec
        gate_parts += gates
        this_round = dict(records=_stack(records[n_before:]), gates=_stack(gate_parts[n_before:]))
        data, gates = _stack(records), _stack(gate_parts)
        starts = np.argwhere(np.asarray(data["valid"][:, :: cfg.window]))  # (episode, window) pairs with data
        flown = float(jnp.concatenate(oks).mean())
        log(f"round {r}: {len(oks) * chunk} episodes flown (teacher acts with p = {beta:.3f}), success {flown:.3f}; "
            f"{int(np.asarray(data['valid']).sum())} labelled steps in all ({time.time() - t0:.0f} s)")  # fmt: skip
        losses, aux_losses, t1, rng = [], [], time.time(), np.random.default_rng([cfg.seed, r])
        fit_params = fit_of(params, readout)
        for i in range(cfg.updates):
            if cfg.refresh_every and i % cfg.refresh_every == 0:  # (at i = 0 this round's own are already fresh)
                data = refreshed(params, data, gates, n_before * chunk if i == 0 else data["pos"].shape[0])
            pick = starts[rng.integers(0, starts.shape[0], cfg.batch)]
            fit_params, opt_state, loss, aux = update(fit_params, opt_state, data, gates, jnp.asarray(pick[:, 0]),
                                                      jnp.asarray(pick[:, 1]))  # fmt: skip
            params, readout = (fit_params["actor"], fit_params["aux"]) if use_aux else (fit_params, None)
            losses.append(float(loss))
            aux_losses.append(float(aux))
            if (i + 1) % max(1, cfg.updates // 5) == 0 or i + 1 == cfg.updates:
                eta = (time.time() - t1) / (i + 1) * (cfg.updates - i - 1) / 60
                extra = f", auxiliary {np.mean(aux_losses[-50:]):.4f}" if use_aux else ""
                log(f"  update {i + 1:6d}/{cfg.updates}: loss {np.mean(losses[-50:]):.4f}{extra}  ETA {eta:.1f} min")
        if not np.all(np.isfinite(losses + aux_losses)):
            raise FloatingPointError(f"distillation diverged in round {r} (non-finite loss); try a lower lr")
        fit = float(np.mean(losses[-50:]))
        val = val_loss(params) if cfg.val_episodes else None
        if cfg.val_episodes:
            log(f"round {r}: fit loss {fit:.4f}, held-out loss {val:.4f} ({n_chunks(cfg.val_episodes) * chunk} "
                "teacher flights)")  # fmt: skip
        res = evaluate(eval_env(student_cfg), make_policy(student_cfg, params, t_stats), jax.random.fold_in(key, 7 + r),
                       cfg.eval_episodes, batch=min(cfg.chunk, cfg.eval_episodes))  # fmt: skip
        history.append(dict(round=r, beta=beta, flights_success=flown, loss=fit, val_loss=val,
                            success=res["success"], collision=res["collision"], seconds=round(time.time() - t0, 1)))  # fmt: skip
        if use_aux:
            history[-1]["aux_loss"] = float(np.mean(aux_losses[-50:]))
        log(f"round {r}: the student alone: success {res['success']:.3f}, collision {res['collision']:.3f} "
            f"({cfg.eval_episodes} episodes, physics={student_cfg.env.physics})")  # fmt: skip
        save_run(out_dir, cfg, student_cfg, params, t_stats, t_critic, t_target, history)
        _save_flights(out_dir, r, dict(this_round, **_fit_state(opt_state, readout)))  # last: without it, lossy
    return params, history


def _initial_student(run_dir: str, student_cfg: QPGConfig, params):
    """The actor of ``run_dir`` as the student's starting weights; it must be the same network as ``params``."""
    init_cfg, actor, _, _, _ = load_policy(run_dir)
    shapes = lambda t: jax.tree.map(jnp.shape, t)  # noqa: E731
    if init_cfg.actor != "visual" or init_cfg.env.cameras != student_cfg.env.cameras or shapes(actor) != shapes(params):
        raise ValueError(f"init_from={run_dir}: its actor ({init_cfg.actor}, cameras={init_cfg.env.cameras}) is not "
                         f"the student's network (visual, cameras={student_cfg.env.cameras}, the same layer sizes)")  # fmt: skip
    return actor


def _resumable(saved: dict, cfg: dict) -> bool:
    """Whether a run written with DistillConfig ``saved`` continues under ``cfg`` (both as dicts): every setting but
    ``rounds`` the same. ``rounds`` only says where to stop (a round's keys, window draws and mixing depend on its
    index alone), so a larger one extends a finished run exactly as if it had been asked for from the start. A
    setting that ``saved`` lacks (written before it existed) counts as its default."""
    saved = {**dataclasses.asdict(DistillConfig()), **saved}
    return {k: v for k, v in saved.items() if k != "rounds"} == {k: v for k, v in cfg.items() if k != "rounds"}


def _fit_state(opt_state, readout) -> dict:
    """What a round's flight file keeps of the fit besides its records: Adam's state, and the auxiliary readout."""
    return dict(opt_state=opt_state) if readout is None else dict(opt_state=opt_state, aux=readout)


def _flights_path(out_dir: str, r: int) -> str:
    return os.path.join(out_dir, "flights", f"round_{r}.msgpack")


def _save_flights(out_dir: str, r: int, flights: dict):
    os.makedirs(os.path.join(out_dir, "flights"), exist_ok=True)
    _atomic_write(_flights_path(out_dir, r), flax.serialization.to_bytes(jax.device_get(flights)))


def _load_flights(out_dir: str, rounds: int, fly, teacher, params, key, state: dict):
    """([records], [gates], the fit's state after the last of them) of rounds 0 .. rounds - 1 from ``out_dir``, or
    None if a round's file is missing. Templates: the collector's output shapes (one chunk; a round's file holds all
    of its chunks) and ``state`` (``_fit_state``)."""
    paths = [_flights_path(out_dir, r) for r in range(rounds)]
    if not all(map(os.path.exists, paths)):
        return None
    rec, gates, _ = jax.eval_shape(fly, teacher, params, key, 1.0)
    template = dict(records=rec, gates=gates, **state)
    records, gate_parts = [], []
    for path in paths:
        with open(path, "rb") as f:
            d = flax.serialization.from_state_dict(template, flax.serialization.msgpack_restore(f.read()))
        records.append(jax.tree.map(jnp.asarray, d["records"]))
        gate_parts.append(jax.tree.map(jnp.asarray, d["gates"]))
    return records, gate_parts, {k: jax.tree.map(jnp.asarray, d[k]) for k in state}


def _load_student(out_dir: str, template):
    with open(os.path.join(out_dir, "policy.msgpack"), "rb") as f:
        raw = flax.serialization.msgpack_restore(f.read())
    return flax.serialization.from_state_dict(template, raw["actor_params"])


def save_run(out_dir: str, cfg: DistillConfig, student_cfg: QPGConfig, params, stats, critic, target, history):
    """Write a stage-2 run directory (policy.msgpack, config.json, distill.json), each atomically."""
    save_policy_run(out_dir, student_cfg, params, stats, critic, target, dict(distillation=dataclasses.asdict(cfg)))
    out = dict(config=dataclasses.asdict(cfg), student=config_to_dict(student_cfg), history=history)
    _atomic_write(os.path.join(out_dir, "distill.json"), json.dumps(out, indent=2).encode())
