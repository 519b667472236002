#!/usr/bin/env python3
"""Tabulates experiments/best-heldout/eval.py's rows in Markdown: per
controller and actuator noise, each suite's MAE and the `ep` suite's shaft
energy and motor change, mean ± sample std over training seeds, with the
ratio of the mean to a PID reference's on the same episodes.

    experiments/best-heldout/table.py results.csv [--ref PID] [--names a,b,...]
"""
import argparse, csv, statistics as st
from collections import defaultdict

ap = argparse.ArgumentParser()
ap.add_argument("csv")
ap.add_argument("--ref", default="PID")
ap.add_argument("--names", help="comma-separated controllers to show, in this order (default: all)")
args = ap.parse_args()
rows = list(csv.DictReader(open(args.csv)))
by = defaultdict(lambda: defaultdict(dict))
order = []
for r in rows:
    if r["name"] not in order:
        order.append(r["name"])
    by[r["name"]][r["seed"]][(r["suite"], r["noise"])] = r
if args.names:
    order = args.names.split(",")
ref = next(iter(by[args.ref].values()))
cols = [("ep", "mae", "`ep` MAE (rad/s)", 3), ("step", "mae", "`step` MAE (rad/s)", 3),
        ("hold", "mae", "`hold` MAE (rad/s)", 3), ("ep", "energy", "`ep` shaft energy (J)", 1),
        ("ep", "dmotor", "`ep` motor change (RPM/step)", 2)]
for noise in ("off", "on"):
    print(f"\nActuator noise {noise}:\n")
    print("| controller | seeds | " + " | ".join(c[2] for c in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for name in order:
        seeds = by[name]
        cells = []
        for suite, metric, _, digits in cols:
            v = [float(d[(suite, noise)][metric]) for d in seeds.values()]
            cell = f"{st.mean(v):.{digits}f}"
            if len(v) > 1:
                cell += f" ± {st.stdev(v):.{digits}f}"
            if name != args.ref:
                cell += f" ({st.mean(v) / float(ref[(suite, noise)][metric]):.2f}×)"
            cells.append(cell)
        print(f"| {name} | {len(seeds)} | " + " | ".join(cells) + " |")
