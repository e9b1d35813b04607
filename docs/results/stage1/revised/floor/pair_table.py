"""The side-by-side tables of this folder's CPU pairs, from each run's curriculum.csv and eval.csv.

    python docs/results/stage1/revised/floor/pair_table.py UNCHANGED_DIR ABSORBING_DIR

One row per periodic evaluation: success / clean on the training roll range, and the floor share of the full
distribution's episodes, with the stall share where it exceeds 0.3 and the roll range's widening.
"""

import csv
import sys


def rows(run):
    def read(name):
        with open(f"{run}/{name}") as f:
            return {r["iteration"]: r for r in csv.DictReader(f)}

    return read("curriculum.csv"), read("eval.csv")


def cell(curriculum, evals, it):
    if it not in curriculum:
        return "-"
    r = curriculum[it]
    s = f"{float(r['success']):.2f} / {float(r['clean']):.2f} / {float(evals[it]['floor']):.2f}"
    if float(r["stalled"]) > 0.3:
        s += f" (stalled {float(r['stalled']):.2f})"
    if float(r["roll_deg"]) > 0:
        s += f" on ±{float(r['roll_deg']):.0f}°"
    if float(r["next_roll_deg"]) > float(r["roll_deg"]):
        s += f", widened to ±{float(r['next_roll_deg']):.0f}°"
    return s


def main(argv):
    if len(argv) != 2:
        sys.exit("usage: pair_table.py UNCHANGED_DIR ABSORBING_DIR")
    (cb, eb), (ca, ea) = rows(argv[0]), rows(argv[1])
    for it in sorted(set(cb) | set(ca), key=int):
        print(f"| {int(it):,} | {cell(cb, eb, it)} | {cell(ca, ea, it)} |")


if __name__ == "__main__":
    main(sys.argv[1:])
