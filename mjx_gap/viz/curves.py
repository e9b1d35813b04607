"""Training curves: success vs wall-clock minutes and vs iterations, several runs on one figure.

    python -m viz.curves RUN_DIR... --out curves.png [--metric success]

Runs whose directory names differ only by a trailing ``_s<seed>`` are one group: drawn as the mean
with a min-max band over seeds.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import sys
from collections import defaultdict

import numpy as np


def read_eval(run_dir: str) -> dict:
    path = os.path.join(run_dir, "eval.csv")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no eval.csv in {run_dir!r}")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} is empty")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def group_name(run_dir: str) -> str:
    return re.sub(r"_s\d+$", "", os.path.basename(os.path.normpath(run_dir)))


def plot(run_dirs, out: str, metric: str = "success", title: str | None = None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = defaultdict(list)
    for d in run_dirs:
        groups[group_name(d)].append(read_eval(d))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, runs in groups.items():
        for ax, xkey in zip(axes, ("minutes", "iteration")):
            grid = np.linspace(0, min(r[xkey][-1] for r in runs), 100) if len(runs) > 1 else runs[0][xkey]
            ys = np.stack([np.interp(grid, r[xkey], r[metric]) for r in runs])
            ax.plot(grid, ys.mean(0), label=f"{name} ({len(runs)} seed{'s' * (len(runs) > 1)})")
            if len(runs) > 1:
                ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.25)
    for ax, xl in zip(axes, ("wall-clock minutes", "iterations")):
        ax.set_xlabel(xl)
        ax.set_ylabel(metric)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default="curves.png")
    ap.add_argument("--metric", default="success")
    ap.add_argument("--title", default=None)
    a = ap.parse_args(argv)
    print(f"wrote {plot(a.runs, a.out, a.metric, a.title)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
