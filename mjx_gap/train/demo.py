"""The README's main command: train the CPU preset, evaluate it with MJX physics, write videos and curves.

    python -m train.demo [--out runs/demo] [--iterations N] [--episodes N]

Runs on CPU when there is no GPU. Prints where every file is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/demo")
    ap.add_argument("--iterations", type=int, default=None, help="override the CPU preset's iterations")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes (MJX physics)")
    ap.add_argument("--pretrained", default="pretrained/expert", help="committed expert to film too")
    a = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (offscreen video)
    import jax
    from tqdm import tqdm

    from mjx_gap.algos.qpg.train import PRESETS, train
    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import make_policy
    from mjx_gap.viz import curves, rollout

    t0 = time.time()
    cfg = PRESETS["cpu"]
    if a.iterations:
        cfg = dataclasses.replace(cfg, iterations=a.iterations)
    run = os.path.join(a.out, "expert_cpu")
    print(
        f"[1/4] training the CPU preset ({cfg.iterations} iterations, {cfg.num_envs} envs, physics={cfg.env.physics}) -> {run}"
    )
    bar = tqdm(total=cfg.iterations, unit="it", dynamic_ncols=True)

    def log(msg):
        if msg.startswith("["):
            it = int(msg[1:].split("/")[0])
            bar.n = it
            bar.set_postfix_str(msg.split("]", 1)[1].split("  ")[0].strip()[:60])
            bar.refresh()
        else:
            bar.write(msg)

    ts = train(cfg, run, log=log)
    bar.n = int(ts.iteration)
    bar.close()
    files = {"checkpoint": os.path.join(run, "policy.msgpack"), "metrics": os.path.join(run, "metrics.csv")}

    print(f"[2/4] evaluating {a.episodes} episodes with MJX physics")
    from mjx_gap.env import full_distribution, limit_gate_roll

    policy = make_policy(cfg, ts.actor_params, ts.obs_stats)
    full = dataclasses.replace(full_distribution(cfg.env), physics="mjx")
    suites = {"train": full}  # SPEC's full reset distribution
    if cfg.env.gate_roll_max < math.radians(90.0) - 1e-6:  # also the roll range it was trained on
        suites[f"train_roll{math.degrees(cfg.env.gate_roll_max):g}"] = limit_gate_roll(full, cfg.env.gate_roll_max)
    ev = {
        name: evaluate(e, policy, jax.random.PRNGKey(0), a.episodes, batch=min(a.episodes, 100))
        for name, e in suites.items()
    }
    files["evaluation"] = os.path.join(a.out, "eval_cpu.json")
    with open(files["evaluation"], "w") as f:
        json.dump(ev, f, indent=2)
    for name, r in ev.items():
        print(
            f"      {name:<14} success {r['success']:.3f}  clean {r['clean']:.3f}  collision {r['collision']:.3f}  "
            f"traversed {r['traversed']:.3f}  stalled {r['stalled']:.3f}"
        )

    print("[3/4] curves")
    if os.path.exists(os.path.join(run, "eval.csv")):
        files["curves"] = curves.plot([run], os.path.join(a.out, "curves_cpu.png"), title="CPU preset")
    files["return_curve"] = _return_curve(os.path.join(run, "metrics.csv"), os.path.join(a.out, "return_cpu.png"))

    print("[4/4] videos (offscreen MuJoCo)")
    targets = [("fresh", run)]
    if os.path.exists(os.path.join(a.pretrained, "policy.msgpack")):
        targets.insert(0, ("pretrained", a.pretrained))
    else:
        print(f"      no pretrained expert at {a.pretrained}: filming the fresh run only")
    for name, ckpt in targets:
        path = os.path.join(a.out, f"rollout_{name}.mp4")
        # the fresh run on the gate-roll range it was trained on; the pretrained expert on gates rolled up to ±45°, the
        # part of SPEC's distribution it passes (0.72-0.83 success by roll bin over 1,000 MJX episodes; steeper: < 0.2)
        roll = ["--roll-from-config"] if name == "fresh" else ["--gate-roll-max-deg", "45"]
        rollout.main(["--checkpoint", ckpt, "--out", path, "--still", path.replace(".mp4", ".png"), *roll])
        files[f"video_{name}"] = path
    print(f"\ndone in {(time.time() - t0) / 60:.1f} min. Files:")
    for k, v in files.items():
        print(f"  {k:<14} {v}")
    return 0


def _return_curve(metrics_csv: str, out: str) -> str:
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    with open(metrics_csv) as f:
        rows = list(csv.DictReader(f))
    it = np.array([float(r["iteration"]) for r in rows])
    rew = np.array([float(r["reward"]) for r in rows])
    k = max(1, len(rew) // 20)
    smooth = np.convolve(rew, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(it, rew, alpha=0.3, label="mean reward per step")
    ax.plot(it[k - 1 :], smooth, label=f"moving average ({k})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("reward per step")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    sys.exit(main())
