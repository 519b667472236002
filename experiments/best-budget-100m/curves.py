#!/usr/bin/env python3
"""Learning curves against the PID's line: `ep` MAE, shaft energy and motor
change of every tenth checkpoint, as a ratio to the `iris` PID's on the
same episodes, mean over 3 training seeds with the range of the seeds
shaded.

    python3 experiments/best-budget-100m/curves.py CHECKPOINTS_CSV PID_MAE PID_ENERGY PID_DMOTOR \
        [--out DIR] [--label RUN=TEXT ...] [--every N]   # needs matplotlib

CHECKPOINTS_CSV is the `checkpoints.csv` of `eeac report --run named/best-s1
... --every 10 --episodes 20 --seed 1000003 --actuator-noise off`, whose run
names end in `-s<seed>`; PID_* are the PID's values on those episodes.
Writes curves.png (and curves.svg) beside this script, or in DIR; a
--label names a run's curve in the legend (RUN without its `-s<seed>`),
and --every is the report's, for the title.
"""
import argparse, csv, os
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ap = argparse.ArgumentParser()
ap.add_argument("csv")
ap.add_argument("pid", nargs=3, type=float)
ap.add_argument("--out", default=HERE)
ap.add_argument("--label", action="append", default=[])
ap.add_argument("--every", type=int, default=10, help="the report's --every, for the title")
args = ap.parse_args()
path, pid = args.csv, args.pid
series = defaultdict(lambda: defaultdict(dict))
for r in csv.DictReader(open(path)):
    name, seed = r["run"].rsplit("-s", 1)
    series[name][int(r["step"])][seed] = [float(r["mae_rad_s"]), float(r["energy_mech_j"]),
                                          float(r["mean_motor_delta_rpm"])]
labels = {"best": "best (power 0.05, 100 M)", "power0.03-100M": "power 0.03, 100 M",
          "gymfc-ppo": "gymfc-ppo (10 M)", "eeac": "eeac (10 M)", "paper": "paper (10 M)"}
labels.update(spec.split("=", 1) for spec in args.label)
fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
for name, steps in series.items():
    xs = sorted(s for s in steps if len(steps[s]) == 3)
    for k, ax in enumerate(axes):
        vals = [[steps[s][seed][k] / pid[k] for seed in steps[s]] for s in xs]
        ax.plot([x / 1e6 for x in xs], [sum(v) / 3 for v in vals], lw=1.2, label=labels.get(name, name))
        ax.fill_between([x / 1e6 for x in xs], [min(v) for v in vals], [max(v) for v in vals], alpha=0.2)
for ax, what, top in zip(axes, ["ep MAE", "shaft energy", "motor change"], [2.0, 1.6, 2.0]):
    ax.axhline(1.0, color="black", lw=1, label="PID (iris gains, throttle 0.5)")
    ax.set_ylabel(f"{what} / PID's")
    ax.set_ylim(0.5 if what != "ep MAE" else 0.8, top)
    ax.grid(True, lw=0.3)
axes[1].axhline(0.7, color="black", lw=0.8, ls="--", label="0.7 × PID")
axes[0].legend(fontsize=8, loc="upper right")
axes[1].legend(fontsize=8, loc="upper right")
axes[2].set_xlabel("environment steps (millions)")
nth = {1: "every", 2: "every 2nd", 3: "every 3rd"}.get(args.every, f"every {args.every}th")
axes[0].set_title(f"{nth} checkpoint, 20 ep episodes of seed 1 000 003, noise off; mean and range of 3 seeds",
                  fontsize=9)
fig.tight_layout()
for ext in ("png", "svg"):
    fig.savefig(os.path.join(args.out, f"curves.{ext}"), dpi=90)
