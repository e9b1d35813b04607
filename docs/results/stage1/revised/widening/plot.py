"""Periodic evaluations (512 pure-JAX episodes each) of QPG with the `qpg_roll` recipe as the roll range widens:
    python docs/results/stage1/revised/widening/plot.py   # writes curves.png beside this file
Branch arms start from s0's best policy at iteration 1,750 (±20°); their iterations are drawn from s0's start."""

import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BRANCH_AT = 1750
SCRATCH = [
    ("s0", "s0: c300 continued"),
    ("s1", "s1"),
    ("s2", "s2"),
    ("lr0", "lr0: actor lr 2.5e-4"),
    ("st0", "st0: 5° steps"),
]
BRANCH = [
    ("ctl", "ctl: qpg_roll"),
    ("st5", "st5: 5° steps, checks every 125"),
    ("lr", "lr: actor lr 2.5e-4"),
    ("stlr", "stlr: st5 + lr"),
    ("th8", "th8: threshold 0.8"),
    ("wc150", "wc150: w_clear 150"),
]


def read(folder, name):
    with open(os.path.join(HERE, folder, name)) as f:
        return list(csv.DictReader(f))


fig, axes = plt.subplots(1, 2, figsize=(13, 4.4))
axes[0].set_prop_cycle(color=plt.cm.tab20.colors[::2] + plt.cm.tab20.colors[1::2])
for arms, offset, style in ((SCRATCH, 0, "--"), (BRANCH, BRANCH_AT, "-")):
    for folder, label in arms:
        ev, cur = read(folder, "eval.csv"), read(folder, "curriculum.csv")
        (line,) = axes[0].plot(
            [int(r["iteration"]) + offset for r in ev],
            [float(r["success"]) for r in ev],
            style,
            marker=".",
            label=label,
        )
        axes[1].step(
            [int(r["iteration"]) + offset for r in cur],
            [float(r["next_roll_deg"]) for r in cur],
            style,
            where="post",
            color=line.get_color(),
            label=label,
        )
axes[0].set_title("success, full reset distribution (roll ±90°)", fontsize=9)
axes[0].set_ylim(-0.02, 1.02)
axes[1].set_title("training roll range ±deg after each curriculum check", fontsize=9)
for ax in axes:
    ax.axvline(BRANCH_AT, color="grey", lw=0.6)
    ax.set_xlabel("iteration from random initialisation")
    ax.legend(fontsize=6.5)
fig.tight_layout()
fig.savefig(os.path.join(HERE, "curves.png"), dpi=100)
