"""Soak test (not in CI): training resumed several times and evaluations back to back in one process, reporting
non-finite values, recompilations after the first round, and memory growth.

    python scripts/soak.py --out runs/soak [--resumes 3] [--evals 10] [--episodes 512] [--quick]

Without --quick it trains the `qpg` preset (1,024 environments: a GPU); --quick shrinks it for a CPU. Each resume
trains ``--chunk`` more iterations from the last checkpoint, as a resumed command would; then ``--evals``
evaluations of the result (MJX physics, ``--episodes`` each, the same program every time). Reported: backend
compilations per round (after the first round of each kind there should be none), device memory in use and its peak
(GPU) or the process's peak resident memory (CPU) in MiB after each round, and any non-finite metric or parameter.
Exits 1 if it finds a non-finite value or a recompilation.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import sys

import jax
import jax.monitoring
import numpy as np

COMPILES = [0]


def _on_duration(event: str, *_args, **_kw):
    if event == "/jax/core/compile/backend_compile_duration":
        COMPILES[0] += 1


def memory_mib() -> tuple[float, float]:
    """(in use, peak) device memory (GPU), else this process's peak resident memory twice [MiB]. Between rounds a
    QPG run holds only its state and weights (a few MiB at 1,024 environments); the peak holds an iteration's
    temporaries."""
    stats = jax.devices()[0].memory_stats() if jax.default_backend() != "cpu" else None
    if stats and "bytes_in_use" in stats:
        return stats["bytes_in_use"] / 2**20, stats.get("peak_bytes_in_use", 0) / 2**20
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10  # kB on Linux
    return rss, rss


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="run directory (made afresh)")
    ap.add_argument("--resumes", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=50, help="iterations per resume")
    ap.add_argument("--evals", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=512, help="episodes per evaluation")
    ap.add_argument("--quick", action="store_true", help="small sizes for a CPU (16 episodes per evaluation)")
    a = ap.parse_args(argv)
    if min(a.resumes, a.chunk, a.evals, a.episodes) < 1:
        ap.error("--resumes, --chunk, --evals and --episodes must be positive")
    from mjx_gap.algos.qpg.train import PRESETS, train
    from mjx_gap.config import replace
    from mjx_gap.env import full_distribution
    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import load_policy, make_policy

    cfg = replace(PRESETS["qpg"], iterations=a.resumes * a.chunk, eval_every=0, tensorboard=False)
    episodes = a.episodes
    if a.quick:
        env = dataclasses.replace(cfg.env, episode_steps=60, goal_hold_steps=10)
        cfg = replace(cfg, env=env, num_envs=16, horizon=8, hidden=(32, 32), critic_epochs=1)
        episodes = 16
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    bad, report = [], []
    start = memory_mib()
    print(f"device {jax.devices()[0]}, memory {start[0]:.1f} MiB in use at the start", flush=True)
    for r in range(a.resumes):
        before = COMPILES[0]
        ts = train(cfg, a.out, resume=r > 0, log=lambda *_: None, stop_at=(r + 1) * a.chunk)
        leaves = jax.tree.leaves((ts.actor_params, ts.critic_params))
        if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
            bad.append(f"resume {r}: non-finite parameters")
        report.append((f"train round {r + 1} (to iteration {int(ts.iteration)})", COMPILES[0] - before, *memory_mib()))
    _, ap_, stats, _, _ = load_policy(a.out)
    env_cfg = dataclasses.replace(full_distribution(cfg.env), physics="mjx")
    policy = make_policy(cfg, ap_, stats)
    for e in range(a.evals):
        before = COMPILES[0]
        ev = evaluate(env_cfg, policy, jax.random.PRNGKey(e), episodes, batch=episodes)
        if not all(np.isfinite(v) for v in (ev["success"], ev["mean_return"], ev["mean_speed"])):
            bad.append(f"evaluation {e}: non-finite metrics")
        report.append((f"evaluation {e + 1} (success {ev['success']:.3f})", COMPILES[0] - before, *memory_mib()))
    print(f"{'round':<44}{'compilations':>13}{'in use MiB':>12}{'peak MiB':>10}")
    for name, compiles, mem, peak in report:
        print(f"{name:<44}{compiles:>13}{mem:>12.1f}{peak:>10.0f}")
    # the first training round and the first evaluation compile; a resumed process would compile again, but these
    # rounds share one process, so any later compilation is a recompilation
    recompiled = [n for i, (n, c, *_) in enumerate(report) if c and i not in (0, a.resumes)]
    if recompiled:
        bad.append(f"recompiled in: {', '.join(recompiled)}")
    print(
        f"memory in use {start[0]:.1f} -> {report[-1][2]:.1f} MiB (peak {report[-1][3]:.0f} MiB); "
        + ("; ".join(bad) if bad else "no problem found")
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
