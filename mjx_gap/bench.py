"""Throughput benchmarks: prints one table and writes JSON.

    python -m mjx_gap.bench [--sizes 256 1024 4096 16384] [--json bench.json] [--quick]

Control steps per second of the MJX full model (N = 10, with and without collision detection), the
pure-JAX full model and the surrogate; mask rendering (two 84 x 150 views); the actor-gradient cost through
the surrogate against through the full pure-JAX model with substeps (h = 64); one QPG iteration; compile
times and peak device memory where the backend reports it. ``--only collisions``: the environment's batched step
without collision detection, with every world's contacts, and with the broad phase, at 0, 5 and 20% of the worlds
in the gate plane (``--collision-steps`` per scan, the three timed in turn ``--rounds`` times, medians).
``--only seeds [--seeds 1 3]``: one QPG iteration of several
seeds in one program (``train_seeds``) against one seed. ``--only export``: one policy step's latency, exported
to ONNX and run by onnxruntime on the CPU (1 thread, all threads), beside the jitted JAX step.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def _peak_mb():
    try:
        s = jax.devices()[0].memory_stats()
        return s.get("peak_bytes_in_use", 0) / 2**20 if s else None
    except Exception:
        return None


def _memory_mb(compiled):
    """Device memory of one call of a compiled function by XLA's memory analysis (arguments + outputs +
    temporaries) [MiB], or None where the backend does not report it."""
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
        return total / 2**20
    except Exception:
        return None


LAST_MB = [None]


def _time(fn, *args, reps=3):
    """(seconds per call, compile seconds, output) of the jitted ``fn``; records the call's memory in LAST_MB."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    LAST_MB[0] = _memory_mb(compiled)
    out = jax.block_until_ready(compiled(*args))  # first run (allocation, transfers)
    t0 = time.perf_counter()
    for _ in range(reps):
        out = jax.block_until_ready(compiled(*args))
    return (time.perf_counter() - t0) / reps, compile_s, out


def bench_step(backend: str, n: int, steps: int, collisions=True):
    from mjx_gap.geometry import Gate
    from mjx_gap.physics import QuadState, full_step, surrogate_step
    from mjx_gap.plant import PlantParams

    p = PlantParams()
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.3, 0.0)
    s = QuadState.at_rest(jnp.array([-2.0, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), p)
    sb = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), s)
    a = jnp.broadcast_to(jnp.asarray(p.hover_action), (n, 4))
    if backend == "surrogate":
        one = lambda s_: (surrogate_step(p, s_, a[0]), jnp.array(False))  # noqa: E731
    else:
        one = lambda s_: full_step(p, s_, a[0], gate, backend=backend, collisions=collisions)  # noqa: E731

    @jax.jit
    def run(sb):
        def body(c, _):
            s_, hits = c
            s_, hit = jax.vmap(one)(s_)
            return (s_, hits + hit.sum()), None  # collisions are consumed, so never optimised away

        return jax.lax.scan(body, (sb, 0), None, length=steps)[0]

    dt, comp, _ = _time(run, sb, reps=2)
    return n * steps / dt, comp


def bench_step_gated(n: int, steps: int, near_fraction: float = 0.1, capacity: float = 0.25, backend: str = "mjx"):
    """MJX full model with the batched broad phase (``physics.batch_collisions``): ``near_fraction`` of the
    worlds hover within reach of the frame (contacts computed), the rest 2 m in front (skipped). Returns
    (control steps/s, compile s)."""
    from mjx_gap.geometry import Gate
    from mjx_gap.physics import QuadState, batch_collisions, full_step_poses
    from mjx_gap.plant import PlantParams

    p = PlantParams()
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.3, 0.0)
    gates = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), gate)
    near = jnp.arange(n) < int(near_fraction * n)
    x = jnp.where(near, -0.3, -2.0)
    pos = jnp.stack([x, jnp.linspace(-0.2, 0.2, n), jnp.full(n, 1.4)], -1)
    sb = jax.vmap(lambda q: QuadState.at_rest(q, jnp.array([1.0, 0.0, 0.0, 0.0]), p))(pos)
    a = jnp.asarray(p.hover_action)
    k = max(1, int(capacity * n))

    @jax.jit
    def run(sb):
        def body(c, _):
            s_, hits = c
            s_, pp, qq = jax.vmap(lambda x_: full_step_poses(p, x_, a, gate, backend))(s_)
            hit = batch_collisions(pp, qq, gates, k, backend, p)
            return (s_, hits + hit.sum()), None

        return jax.lax.scan(body, (sb, 0), None, length=steps)[0]

    dt, comp, _ = _time(run, sb, reps=2)
    return n * steps / dt, comp


def env_step_runner(n: int, steps: int, physics: str, near_fraction: float, capacity: float | None):
    """A jitted scan of ``steps`` calls of ``env.step_batch`` and its input, over a batch whose first
    ``near_fraction`` of worlds fly through the gate plane (within -0.3..0.1 m of it at 3 m/s, ±0.1 m off its axis,
    level: most touch the rolled frame) and the rest stand at their starts; ``capacity`` is ``collision_capacity``
    (0: every world's contacts, per world), None skips collision detection altogether. Returns (run, state)."""
    from mjx_gap.env import EnvConfig, GapEnv, VecEnv, step_batch

    cfg = EnvConfig(physics=physics, collision_capacity=capacity or 0.0)
    env = GapEnv(cfg)
    s = VecEnv(env, n).reset(jax.random.PRNGKey(0))
    rot = jax.vmap(lambda g: g.rot())(s.gate)  # (n, 3, 3)
    local = jax.random.uniform(
        jax.random.PRNGKey(1), (n, 3), minval=jnp.array([-0.3, -0.1, -0.05]), maxval=jnp.array([0.1, 0.1, 0.05])
    )
    sel = (jnp.arange(n) < int(near_fraction * n))[:, None]
    pos = jnp.where(sel, s.gate.center + jnp.einsum("nij,nj->ni", rot, local), s.quad.pos)
    vel = jnp.where(sel, 3.0 * rot[:, :, 0], s.quad.vel)
    s = s.replace(quad=s.quad.replace(pos=pos, vel=vel))
    a = jnp.broadcast_to(jnp.asarray(cfg.params.hover_action), (n, 4))

    def one(s):
        if capacity is None:
            x_sim, x_full, _, _ = jax.vmap(env.advance)(s, a)
            return jax.vmap(env.finish_step)(s, a, x_sim, x_full, jnp.zeros(n, bool))
        return step_batch(env, s, a)

    return jax.jit(lambda s: jax.lax.scan(lambda c, _: (one(c), None), s, None, length=steps)[0]), s


def time_alternating(runs: dict, arg, rounds: int = 7) -> dict:
    """{name: (median seconds per call, compile seconds)} of jitted functions of one argument, called in turn
    ``rounds`` times after compilation, so that a slow spell of the machine hits each of them alike."""
    compiled, out = {}, {}
    for name, fn in runs.items():
        t0 = time.perf_counter()
        compiled[name] = fn.lower(arg).compile()
        out[name] = [time.perf_counter() - t0]
        jax.block_until_ready(compiled[name](arg))
    times = {name: [] for name in runs}
    for _ in range(rounds):
        for name, fn in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(arg))
            times[name].append(time.perf_counter() - t0)
    return {name: (float(np.median(times[name])), out[name][0]) for name in runs}


def bench_masks(n: int, reps_steps: int = 10):
    from mjx_gap.geometry import Gate
    from mjx_gap.render import render_masks

    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.3, 0.0)
    pos = jnp.broadcast_to(jnp.array([-1.5, 0.0, 1.4]), (n, 3)) + jnp.linspace(0, 0.1, n)[:, None]
    quat = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 4))

    @jax.jit
    def run(pos):
        def body(c, i):
            m = jax.vmap(lambda p, q: render_masks(p + 0.001 * i, q, gate))(pos, quat)
            return c + m.sum(), None

        return jax.lax.scan(body, 0, jnp.arange(reps_steps))[0]

    dt, comp, _ = _time(run, pos, reps=2)
    return n * reps_steps / dt, comp


def bench_grad(n: int, h: int, backend: str):
    """Time of one actor gradient over h steps, n worlds. Both variants run the full pure-JAX model
    forward (N = 10 substeps) and the same loss; "surrogate" differentiates through the aligned surrogate
    (the method), "full" through the substeps and the inner loop (the paper's grad-cost comparison)."""
    from mjx_gap.geometry import Gate
    from mjx_gap.physics import QuadState, align, full_step, surrogate_step
    from mjx_gap.plant import PlantParams

    p = PlantParams()
    gate = Gate.rectangle(jnp.array([0.0, 0.0, 1.4]), 0.0, 0.0)
    pos0 = jnp.array([-2.0, 0.0, 1.4]) + 0.1 * jax.random.normal(jax.random.PRNGKey(0), (n, 3))
    s0 = jax.vmap(lambda x: QuadState.at_rest(x, jnp.array([1.0, 0.0, 0.0, 0.0]), p))(pos0)
    hover = jnp.asarray(p.hover_action)
    sg = jax.lax.stop_gradient

    def step(x, a):
        if backend == "surrogate":
            x_full, _ = full_step(p, sg(x), sg(a), gate, backend="jax")
            return align(surrogate_step(p, x, a), x_full)
        return full_step(p, x, a, gate, backend="jax")[0]

    def loss(theta):
        def body(s, k):
            obs = sg(jnp.concatenate([s.pos, s.vel], -1))
            a = jnp.tanh(jnp.arctanh(hover) + 0.1 * jnp.tanh(obs @ theta))
            s = jax.vmap(step)(s, a)
            return s, -jnp.sum((s.pos - gate.center) ** 2, -1)

        _, r = jax.lax.scan(body, s0, jnp.arange(h))
        return -r.mean()

    g = jax.jit(jax.grad(loss))
    dt, comp, _ = _time(g, jnp.zeros((6, 4)), reps=2)
    return dt, comp


def bench_iteration(n: int, physics: str, collision_capacity: float = 0.0, seeds: int = 1):
    """One QPG iteration (SPEC's config, h = 64): (seconds per iteration, compile seconds). ``seeds`` > 1: that many
    runs in one program (``train_seeds``: the iteration vmapped over a seed axis, the collision broad phase folded
    over it), timed together."""
    import dataclasses

    from mjx_gap.algos.qpg.train import make_seeds_trainer, make_trainer, stack_runs
    from mjx_gap.config import QPGConfig
    from mjx_gap.env import EnvConfig

    env = EnvConfig(physics=physics, collision_capacity=collision_capacity)
    cfg = dataclasses.replace(QPGConfig(), env=env, num_envs=n)
    if seeds == 1:
        init, it = make_trainer(cfg)
        ts = init(jax.random.PRNGKey(0))
    else:
        init, it = make_seeds_trainer(cfg)
        ts = stack_runs([init(jax.random.PRNGKey(k)) for k in range(seeds)])
    t0 = time.perf_counter()
    compiled = it.lower(ts, None).compile()
    comp = time.perf_counter() - t0
    LAST_MB[0] = _memory_mb(compiled)
    ts, m = compiled(ts, None)
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for _ in range(2):
        ts, m = compiled(ts, None)
    jax.block_until_ready(m)
    return (time.perf_counter() - t0) / 2, comp


def bench_visual_iteration(n: int, h: int, physics: str, time_it: bool = True):
    """One stage-2 QPG iteration (visual actor on two-camera masks rendered inside the rollout, privileged critic):
    (seconds per iteration, or NaN with ``time_it=False``: compile only, for the memory of a size this machine
    cannot run in reasonable time; compile seconds). Records XLA's memory analysis in LAST_MB."""

    from mjx_gap.algos.qpg.train import make_trainer
    from mjx_gap.config import make_config
    from mjx_gap.env import EnvConfig

    env = EnvConfig(physics=physics, visual=True, cameras="two")
    cfg = make_config(env=env, actor="visual", num_envs=n, horizon=h)
    init, it = make_trainer(cfg)
    ts = jax.eval_shape(init, jax.random.PRNGKey(0)) if not time_it else init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    compiled = it.lower(ts).compile()
    comp = time.perf_counter() - t0
    LAST_MB[0] = _memory_mb(compiled)
    if not time_it:
        return float("nan"), comp
    ts, m = compiled(ts)
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    ts, m = compiled(ts)
    jax.block_until_ready(m)
    return time.perf_counter() - t0, comp


def bench_iteration_split(n: int, physics: str):
    """One QPG iteration split into its parts (seconds each): rollout (forward only), rollout + actor
    backward, critic update (epochs x minibatches). Returns (dict of times, dict of compile times)."""
    import dataclasses

    from mjx_gap.algos.qpg.train import trainer_parts
    from mjx_gap.config import QPGConfig
    from mjx_gap.env import EnvConfig

    cfg = dataclasses.replace(QPGConfig(), env=EnvConfig(physics=physics), num_envs=n)
    parts = trainer_parts(cfg)
    ts = jax.jit(parts["init"])(jax.random.PRNGKey(0))
    eps = jax.random.normal(jax.random.PRNGKey(1), (cfg.horizon, n, 4))
    fwd = jax.jit(parts["rollout_loss"])
    bwd = jax.jit(jax.value_and_grad(parts["rollout_loss"], has_aux=True))
    (_, (_, traj)) = fwd(ts.actor_params, ts, eps)
    crit = jax.jit(parts["critic_update"])
    times, comps = {}, {}
    for name, fn, args in (
        ("rollout (forward)", fwd, (ts.actor_params, ts, eps)),
        ("rollout + actor backward", bwd, (ts.actor_params, ts, eps)),
        ("critic update", crit, (ts, traj, jax.random.PRNGKey(2))),
    ):
        times[name], comps[name], _ = _time(fn, *args, reps=2)
    return times, comps


def bench_export_latency(reps: int = 200):
    """Per-step latency [ms] of one world's policy step: the visual actor (random weights, SPEC §10's sizes) and the
    committed expert, exported to ONNX and run by onnxruntime on the CPU with 1 thread and with all threads, beside
    the same step jitted in JAX. Returns [(name, ms)]."""
    import onnxruntime as ort

    from mjx_gap.config import make_config
    from mjx_gap.env import PRIVILEGED_DIM, EnvConfig
    from mjx_gap.export import expert_model, visual_model
    from mjx_gap.networks import RunningStats
    from mjx_gap.policy import ActorSpec, load_policy, make_policy

    cfg = make_config(actor="visual", env=EnvConfig(visual=True))
    spec = ActorSpec(cfg)
    vp = spec.init(jax.random.PRNGKey(0))
    vis = make_policy(cfg, vp, RunningStats.create(PRIVILEGED_DIM))
    rng = np.random.default_rng(0)
    feeds = dict(
        mask=(rng.random((1, *spec.mask_shape)) < 0.01).astype(np.float32),
        lowdim=rng.normal(size=(1, 12)).astype(np.float32),
        carry=np.zeros((1, spec.carry_dim), np.float32),
    )
    ecfg, eap, est, _, _ = load_policy("pretrained/expert")
    exp = make_policy(ecfg, eap, est)
    obs = rng.normal(size=(1, PRIVILEGED_DIM)).astype(np.float32)
    cases = (
        (
            "visual actor",
            visual_model(spec.net, vp, tuple(spec.mask_shape)),
            feeds,
            vis,
            ({"mask": feeds["mask"][0], "lowdim": feeds["lowdim"][0]}, feeds["carry"][0]),
        ),
        ("expert", expert_model(eap, est), dict(obs=obs), exp, ({"privileged": obs[0]}, np.zeros(0, np.float32))),
    )

    def ms(fn):
        fn()
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        return 1e3 * (time.perf_counter() - t0) / reps

    out = []
    for name, model, feed, policy, (o, c) in cases:
        for threads in (1, 0):
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
            label = "1 thread" if threads == 1 else "all threads"
            out.append((f"{name} step, onnxruntime CPU, {label}", ms(lambda s=sess, f=feed: s.run(None, f))))
        step = jax.jit(lambda ob, ca, p=policy: p.apply(p.params, ob, ca))
        out.append(
            (
                f"{name} step, JAX jit ({jax.default_backend()})",
                ms(lambda st=step, ob=o, ca=c: jax.block_until_ready(st(ob, ca))),
            )
        )
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed scan")
    ap.add_argument("--grad-envs", type=int, default=1024)
    ap.add_argument("--iter-envs", type=int, default=1024)
    ap.add_argument("--quick", action="store_true", help="small sizes (CPU)")
    ap.add_argument("--near-fraction", type=float, default=0.1, help="worlds near the gate in the gated row")
    ap.add_argument("--collision-steps", type=int, default=200, help="control steps per timed scan, collision rows")
    ap.add_argument("--rounds", type=int, default=7, help="alternating timed calls per collision row (median)")
    ap.add_argument("--near-fractions", type=float, nargs="+", default=[0.0, 0.05, 0.2], help="collision rows")
    ap.add_argument("--collision-physics", nargs="+", choices=("jax", "mjx"), default=["jax", "mjx"])
    ap.add_argument("--capacity", type=float, default=0.25, help="collision_capacity of the gated rows")
    ap.add_argument(
        "--only", choices=("all", "steps", "collisions", "iterations", "visual", "seeds", "export"), default="all"
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 3], help="seed counts of the seeds rows")
    ap.add_argument("--visual-horizon", type=int, default=64, help="h of the stage-2 iteration row")
    ap.add_argument("--compile-only", action="store_true", help="stage-2 row: memory analysis without running it")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    gpu = jax.default_backend() != "cpu"
    sizes = a.sizes or ([256, 1024, 4096, 16384] if gpu and not a.quick else [64, 256])
    if a.quick:
        a.grad_envs, a.iter_envs = min(a.grad_envs, 64), min(a.iter_envs, 64)
    dev = jax.devices()[0]
    info = dict(
        device=str(getattr(dev, "device_kind", dev.platform)),
        backend=jax.default_backend(),
        jax=jax.__version__,
        python=platform.python_version(),
        date=time.strftime("%Y-%m-%d"),
    )
    import mujoco

    info["mujoco"] = mujoco.__version__
    rows = []

    def add(what, n, value, unit, compile_s):
        mb = LAST_MB[0]
        rows.append(
            dict(what=what, envs=n, value=value, unit=unit, compile_s=compile_s, memory_mb=mb, peak_mb=_peak_mb())
        )
        mem = f"{mb:>10.1f}" if mb is not None else f"{'-':>10}"
        print(f"{what:<46}{n:>7}{value:>14.4g} {unit:<16}{compile_s:>8.1f}s{mem}", flush=True)

    print(f"device: {info['device']} ({info['backend']}), jax {info['jax']}, mujoco {info['mujoco']}")
    print(f"{'what':<46}{'envs':>7}{'value':>14} {'unit':<16}{'compile':>9}{'MiB':>10}")
    for n in sizes if a.only in ("all", "steps") else ():
        for name, backend, col in (
            ("MJX full model (N=10)", "mjx", True),
            ("MJX full model, no collision", "mjx", False),
            ("pure-JAX full model (N=10)", "jax", True),
            ("surrogate", "surrogate", True),
        ):
            v, c = bench_step(backend, n, a.steps, col)
            add(name, n, v, "ctrl steps/s", c)
        v, c = bench_step_gated(n, a.steps, a.near_fraction, a.capacity)
        add(f"MJX, gated collisions ({a.near_fraction:.0%} near, cap {a.capacity:.0%})", n, v, "ctrl steps/s", c)
        v, c = bench_masks(n)
        add("mask rendering (2 x 84x150)", n, v, "env-frames/s", c)
    for physics in a.collision_physics if a.only in ("all", "collisions") else ():
        for n in sizes:
            for near in a.near_fractions:
                arms = {"no collision": None, "every world": 0.0, f"gated, cap {a.capacity:.0%}": a.capacity}
                runs, states = {}, []
                for label, cap in arms.items():
                    runs[label], st = env_step_runner(n, a.collision_steps, physics, near, cap)
                    states.append(st)
                timed = time_alternating(runs, states[0], a.rounds)
                for label, (dt, c) in timed.items():
                    add(
                        f"env step {physics}, {near:.0%} at the gate, {label}",
                        n,
                        n * a.collision_steps / dt,
                        "ctrl steps/s",
                        c,
                    )
    if a.only in ("all", "iterations", "visual"):
        dt, c = bench_visual_iteration(a.iter_envs, a.visual_horizon, "mjx", time_it=not a.compile_only)
        add(f"stage-2 QPG iteration (h={a.visual_horizon}, mjx, 2 cameras)", a.iter_envs, dt, "s / iteration", c)
    for backend in ("surrogate", "full") if a.only in ("all", "iterations") else ():
        dt, c = bench_grad(a.grad_envs, 64, backend)
        add(f"actor gradient h=64 through {backend}", a.grad_envs, dt, "s / gradient", c)
    for physics in ("mjx", "jax") if a.only in ("all", "iterations") else ():
        dt, c = bench_iteration(a.iter_envs, physics)
        add(f"QPG iteration (h=64, physics={physics})", a.iter_envs, dt, "s / iteration", c)
        if physics == "mjx":
            dt, c = bench_iteration(a.iter_envs, physics, a.capacity)
            add(f"QPG iteration (h=64, mjx, gated cap {a.capacity:.0%})", a.iter_envs, dt, "s / iteration", c)
        times, comps = bench_iteration_split(a.iter_envs, physics)
        for name, t in times.items():
            add(f"  {name} ({physics})", a.iter_envs, t, "s", comps[name])
    for physics in ("mjx", "jax") if a.only in ("all", "seeds") else ():
        for k in a.seeds:
            dt, c = bench_iteration(a.iter_envs, physics, a.capacity, seeds=k)
            add(
                f"QPG iteration, {k} seed(s) in one program ({physics}, cap {a.capacity:.0%})",
                a.iter_envs,
                dt,
                "s / iteration",
                c,
            )
    for name, t in bench_export_latency() if a.only == "export" else ():
        add(name, 1, t, "ms / step", 0.0)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(info=info, rows=rows), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
