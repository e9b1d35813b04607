"""Fraction of evaluation episodes that traverse the gate against iterations, QPG from random initialisation
(periodic evaluations, 512 pure-JAX episodes each):
    python docs/results/stage1/revised/scratch/plot.py   # writes traversed.png beside this file"""

import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ARMS = [  # (folder, label)
    ("../c0_call3", "w_clear 0, seed 0 (H200, 4 runs on the card)"),
    ("pcold0", "w_clear 0, seed 0 (H100, rerun)"),
    ("p0s1", "w_clear 0, seed 1"),
    ("p0s2", "w_clear 0, seed 2"),
    ("p0s3", "w_clear 0, seed 3"),
    ("pwarm0", "w_clear 0, seed 0, critic warm-started"),
    ("pwarm", "w_clear 300, seed 0, critic warm-started"),
]

fig, ax = plt.subplots(figsize=(7, 4))
for folder, label in ARMS:
    with open(os.path.join(HERE, folder, "eval.csv")) as f:
        rows = list(csv.DictReader(f))
    its = [int(r["iteration"]) for r in rows]
    ax.plot(its, [float(r["traversed"]) for r in rows], "--" if "warm" in label else "-", marker=".", label=label)
ax.set_xlim(0, 3000)
ax.set_xlabel("iteration")
ax.set_ylabel("traversed (periodic evaluation)")
ax.legend(fontsize=7)
fig.tight_layout()
fig.savefig(os.path.join(HERE, "traversed.png"), dpi=110)
