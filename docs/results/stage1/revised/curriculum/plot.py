"""Periodic evaluations (512 pure-JAX episodes of the full reset distribution) of QPG from random initialisation, with
and without the automatic roll curriculum:
    python docs/results/stage1/revised/curriculum/plot.py   # writes curves.png beside this file"""

import csv
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SCRATCH = [  # (folder, label): from random initialisation
    ("b2", "w_clear 0, seed 2"),
    ("w0", "w_clear 0, margin width 4, seed 0"),
    ("w2", "w_clear 0, margin width 4, seed 2"),
    ("rc2", "w_clear 0, roll curriculum, seed 2"),
    ("rc3", "w_clear 0, roll curriculum, seed 3"),
    ("c100", "w_clear 100, roll curriculum, seed 0"),
    ("c300", "w_clear 300, roll curriculum, seed 0"),
]
CONTINUED = [  # (folder, label): from the last policy of a w_clear-0 arm
    ("r2h", "rc2 -> w_clear 300, no curriculum"),
    ("r2m", "rc2 -> w_clear 100, no curriculum"),
    ("w0h", "w0 -> w_clear 300, margin width 4"),
    ("w2h", "w2 -> w_clear 300, margin width 4"),
    ("r3h", "rc3 -> w_clear 300, roll curriculum"),
    ("r3m", "rc3 -> w_clear 100, roll curriculum"),
    ("c300", "c300 (from scratch)"),
]


def rows(folder):
    with open(os.path.join(HERE, folder, "eval.csv")) as f:
        return list(csv.DictReader(f))


def curriculum(folder):
    with open(os.path.join(HERE, folder, "curriculum.csv")) as f:
        return list(csv.DictReader(f))


fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
for folder, label in SCRATCH:
    r = rows(folder)
    style = "-" if "curriculum" in label else "--"
    axes[0].plot([int(x["iteration"]) for x in r], [float(x["traversed"]) for x in r], style, marker=".", label=label)
axes[0].set_title("from scratch: traversed (full distribution)", fontsize=9)
for folder in ("rc2", "rc3", "c100", "c300", "r3m", "r3h"):
    r = curriculum(folder)
    axes[1].plot([int(x["iteration"]) for x in r], [float(x["success"]) for x in r], marker=".", label=folder)
    for x in r[1:]:
        if x["roll_deg"] != r[0]["roll_deg"]:
            axes[1].annotate(f"{float(x['roll_deg']):.0f}°", (int(x["iteration"]), float(x["success"])), fontsize=6)
axes[1].set_title("curriculum arms: success on the training roll range (0° unless marked)", fontsize=9)
for folder, label in CONTINUED:
    r = rows(folder)
    axes[2].plot([int(x["iteration"]) for x in r], [float(x["success"]) for x in r], marker=".", label=label)
axes[2].set_title("w_clear > 0: success (full distribution)", fontsize=9)
for ax in axes:
    ax.set_xlabel("iteration")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=6.5)
axes[2].set_ylim(-0.005, 0.2)
fig.tight_layout()
fig.savefig(os.path.join(HERE, "curves.png"), dpi=100)
