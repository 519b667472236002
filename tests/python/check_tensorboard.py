"""Checks a run directory's TensorBoard event files against its progress.csv.

usage: check_tensorboard.py RUN_DIR

Reads RUN_DIR/tb/ with TensorBoard's own event reader
(`tensorboard.backend.event_processing.event_accumulator`) and checks that
its scalar tags are exactly progress.csv's columns other than global_step
(those with at least one value), that each tag has one point per row at step
global_step, and that every value equals the CSV's to float32 precision.
Exits non-zero, saying what differs, otherwise.
"""

import csv
import os
import sys

import numpy as np
from tensorboard.backend.event_processing import event_accumulator


def main() -> int:
    run = sys.argv[1]
    with open(os.path.join(run, "progress.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    columns = [c for c in rows[0] if c != "global_step" and any(r[c] != "" for r in rows)]
    acc = event_accumulator.EventAccumulator(os.path.join(run, "tb"), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    tags = acc.Tags()["scalars"]
    if sorted(tags) != sorted(columns):
        print(f"tags differ from progress.csv: only in tb {sorted(set(tags) - set(columns))}, "
              f"only in csv {sorted(set(columns) - set(tags))}")
        return 1
    worst = 0.0
    for c in columns:
        want = {int(r["global_step"]): float(r[c]) for r in rows if r[c] != ""}
        got = {e.step: e.value for e in acc.Scalars(c)}
        if sorted(got) != sorted(want):
            print(f"{c}: steps differ: tb {sorted(got)[:5]}..., csv {sorted(want)[:5]}...")
            return 1
        for step, w in want.items():
            if np.float32(w) != np.float32(got[step]) and not (np.isnan(w) and np.isnan(got[step])):
                print(f"{c} at step {step}: tb {got[step]!r}, csv {w!r}")
                return 1
            worst = max(worst, abs(got[step] - w) / max(abs(w), 1e-30))
    print(f"tensorboard: {len(tags)} scalar tags x {len(rows)} steps agree with progress.csv "
          f"(largest relative difference {worst:.2g}, float32 rounding)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
