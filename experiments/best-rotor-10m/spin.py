#!/usr/bin/env python3
"""Where a controller's motor change and energy go inside 1 s `ep` episodes.

    experiments/best-rotor-10m/spin.py --run RUN_DIR --seeds 11 12 13 14 15 16

Flies the run's newest checkpoint and the PID (actuator noise off) on one
`ep` episode of each seed with `eeac eval --trace`, and prints per episode
and controller: the mean rotor speed, the rotor travel (sum over steps of
the mean |change| over motors, RPM) in the first 0.2 s and after it, the
share of the episode's sum of w^3 (proportional to the shaft energy) spent
in the first 0.2 s, and the MAE. The eeac binary is $EEAC (default `eeac`).
"""
import argparse, csv, math, os, subprocess, tempfile

ap = argparse.ArgumentParser()
ap.add_argument("--run", required=True)
ap.add_argument("--seeds", type=int, nargs="+", required=True)
ap.add_argument("--split-s", type=float, default=0.2)
args = ap.parse_args()
eeac = os.environ.get("EEAC", "eeac")


def trace(extra, seed, path):
    subprocess.run([eeac, "eval", *extra, "--suite", "ep", "--episodes", "1", "--seed", str(seed),
                    "--actuator-noise", "off", "--trace", path], check=True, capture_output=True)
    return list(csv.DictReader(open(path)))


def summary(rows):
    rpm = lambda r, i: float(r[f"rotor{i}_rad_s"]) * 60 / (2 * math.pi)
    early = late = 0.0
    for k in range(1, len(rows)):
        travel = sum(abs(rpm(rows[k], i) - rpm(rows[k - 1], i)) for i in range(1, 5)) / 4
        if float(rows[k]["t_s"]) <= args.split_s:
            early += travel
        else:
            late += travel
    cube = lambda r: sum(float(r[f"rotor{i}_rad_s"]) ** 3 for i in range(1, 5))
    total = sum(cube(r) for r in rows)
    first = sum(cube(r) for r in rows if float(r["t_s"]) <= args.split_s)
    mean_rpm = sum(rpm(r, i) for r in rows for i in range(1, 5)) / (4 * len(rows))
    mae = sum(abs(float(r[f"target_{a}_rad_s"]) - float(r[f"omega_{a}_rad_s"]))
              for r in rows for a in ("roll", "pitch", "yaw")) / (3 * len(rows))
    return mean_rpm, early, late, first / total, mae


print(f"| seed | controller | mean speed (RPM) | travel before {args.split_s} s | after | energy share before | MAE |")
print("|---|---|---|---|---|---|---|")
with tempfile.TemporaryDirectory() as tmp:
    for seed in args.seeds:
        for name, extra in [("policy", ["--controller", "latest", "--run", args.run]), ("PID", ["--controller", "pid"])]:
            m, e, l, share, mae = summary(trace(extra, seed, os.path.join(tmp, "t.csv")))
            print(f"| {seed} | {name} | {m:.0f} | {e:.0f} | {l:.0f} | {share:.0%} | {mae:.3f} |")
