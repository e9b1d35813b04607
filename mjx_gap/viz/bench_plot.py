"""Throughput against environment count from a ``python -m mjx_gap.bench --json`` file.

python -m viz.bench_plot docs/results/bench_gpu.json --out docs/results/bench_gpu.png
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict


def plot(bench_json: str, out: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not os.path.exists(bench_json):
        raise FileNotFoundError(f"no benchmark file {bench_json!r} (write one with python -m mjx_gap.bench --json)")
    with open(bench_json) as f:
        data = json.load(f)
    series = defaultdict(list)
    for row in data["rows"]:
        if row["unit"] in ("ctrl steps/s", "env-frames/s"):
            series[f"{row['what']} [{row['unit']}]"].append((row["envs"], row["value"]))
    if not series:
        raise ValueError(f"{bench_json} has no throughput rows")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, pts in series.items():
        pts.sort()
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
    info = data["info"]
    ax.set_xlabel("environments")
    ax.set_ylabel("throughput (per second)")
    ax.set_title(f"{info['device']}, jax {info['jax']}, mujoco {info['mujoco']}, {info['date']}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bench_json")
    ap.add_argument("--out", default="bench.png")
    a = ap.parse_args(argv)
    try:
        print(f"wrote {plot(a.bench_json, a.out)}")
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
