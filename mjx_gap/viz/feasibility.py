"""The feasible plans of `mjx_gap.tools.feasibility` beside a checkpoint's own flight from the same start.

    python -m viz.feasibility RESULTS.json --roll-deg 45 80 [--expert pretrained/expert_first] [--label expert] [--physics jax] --out FIG.png

Four panels against the distance along the gate normal: roll error about the gate normal (gate minus drone, so
> 0 is under-rolled), height relative to the gate centre, speed, and the thrust command (tanh output). Solid: the
optimised open-loop plan; dashed: the checkpoint (closed loop). A dot marks where a flight ended (termination).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np


def plot(
    results_path: str,
    rolls_deg,
    out: str,
    expert: str | None = "pretrained/expert_first",
    physics: str = "jax",
    label: str = "expert",
):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_gap.env import EnvConfig, full_distribution
    from mjx_gap.tools import feasibility as fe

    with open(results_path) as f:
        res = json.load(f)
    by_roll = {float(r["roll_deg"]): r for r in res["results"]}
    missing = [r for r in rolls_deg if float(r) not in by_roll]
    if missing:
        raise ValueError(f"{results_path} has no plan for roll(s) {missing}; it has {sorted(by_roll)}")
    env_cfg = full_distribution(EnvConfig(physics=physics))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    panels = [
        ("roll_error_deg", "roll error at the gate normal [deg]"),
        ("height", "height above gate centre [m]"),
        ("speed", "speed [m/s]"),
        ("thrust", "thrust command u0"),
    ]
    for i, roll_deg in enumerate(rolls_deg):
        color = f"C{i}"
        r = by_roll[float(roll_deg)]
        flights = [("plan" + ("" if r["feasible"] else " (infeasible)"), "-", dict(actions=np.asarray(r["actions"])))]
        if expert:
            flights.append((label, "--", dict(run_dir=expert, steps=len(r["actions"]))))
        for name, style, kw in flights:
            t = fe.trace(math.radians(roll_deg), env_cfg, **kw)
            end = int(np.argmax(t["done"])) if t["done"].any() else len(t["done"]) - 1
            x = t["p_gate"][: end + 1, 0]
            series = dict(
                roll_error_deg=t["roll_error_deg"],
                height=t["z"] - fe.GATE_Z,
                speed=t["speed"],
                thrust=t["action"][:, 0],
            )
            for ax, (key, title) in zip(axes.flat, panels):
                y = series[key][: end + 1]
                ax.plot(x, y, style, color=color, label=f"{roll_deg:g}°: {name}")
                if t["done"].any() and not (name.startswith("plan") and r["feasible"]):
                    ax.plot(x[-1:], y[-1:], "o", color=color)
                ax.set_title(title, fontsize=10)
    for ax in axes.flat:
        ax.axvline(0.0, color="k", lw=0.8, alpha=0.5)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("distance along the gate normal [m] (gate plane at 0)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"open-loop plans vs {label}, nominal start ({physics} physics)", fontsize=11)
    fig.tight_layout()
    tmp = out + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, out)
    plt.close(fig)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", help="JSON written by python -m mjx_gap.tools.feasibility --out")
    ap.add_argument("--roll-deg", type=float, nargs="+", default=[45, 80])
    ap.add_argument(
        "--expert", default="pretrained/expert_first", help="checkpoint to fly beside the plans ('' for none)"
    )
    ap.add_argument("--label", default="expert", help="legend name of the --expert checkpoint's flights")
    ap.add_argument("--physics", choices=("mjx", "jax"), default="jax")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if not os.path.exists(a.results):
        ap.error(f"no such results file: {a.results!r}")
    if a.expert and not os.path.exists(os.path.join(a.expert, "policy.msgpack")):
        ap.error(f"no policy.msgpack in {a.expert!r}")
    print(plot(a.results, a.roll_deg, a.out, a.expert or None, a.physics, a.label))
    return 0


if __name__ == "__main__":
    sys.exit(main())
