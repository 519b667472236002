#!/usr/bin/env python3
"""Held-out evaluation of trained runs next to PID references.

    experiments/best-heldout/eval.py --seed SEED --episodes N --out results.csv \
        --runs NAME=DIR [NAME=DIR ...] --pids NAME=CONFIG.toml [NAME=CONFIG.toml ...]

DIR is an `eeac sweep` point directory (its runs s1, s2, s3) or a single run
directory. Each run's newest valid checkpoint flies in its own
configuration on the default [task] (`--default-task`, as `eeac sweep`
scores every point), on `ep`, `step` and `hold`, actuator noise off and on;
each PID reference flies the same episodes with its configuration's gains
and throttle. No checkpoint is selected: the final one of each run is the
controller, so the episodes of SEED take part in no choice. Rows:
name, training seed, suite, noise, controller, MAE (rad/s), shaft energy
(J per episode), mean motor change (RPM/step). The eeac binary is $EEAC
(default `eeac`).
"""
import argparse, csv, json, os, pathlib, subprocess, sys

ap = argparse.ArgumentParser()
ap.add_argument("--seed", type=int, required=True)
ap.add_argument("--episodes", type=int, default=50)
ap.add_argument("--out", required=True)
ap.add_argument("--runs", nargs="*", default=[])
ap.add_argument("--pids", nargs="*", default=[])
args = ap.parse_args()
eeac = os.environ.get("EEAC", "eeac")


def evaluate(extra, suite, noise):
    cmd = [eeac, "eval", *extra, "--suite", suite, "--actuator-noise", noise,
           "--episodes", str(args.episodes), "--seed", str(args.seed), "--json"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    m = json.loads(out)["summary"]
    return m["mae_rad_s"], m["energy_mech_j"], m["mean_motor_delta_rpm"]


jobs = []
for spec in args.pids:
    name, config = spec.split("=", 1)
    jobs.append((name, 0, "pid", ["--controller", "pid", "--config", config]))
for spec in args.runs:
    name, d = spec.split("=", 1)
    d = pathlib.Path(d)
    runs = sorted(d.glob("s[0-9]*")) or [d]
    for run in runs:
        seed = run.name[1:] if run.name[1:].isdigit() else 0
        jobs.append((name, seed, "policy", ["--controller", "latest", "--run", str(run), "--default-task"]))

with open(args.out, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["name", "seed", "suite", "noise", "controller", "mae", "energy", "dmotor"])
    for name, seed, kind, extra in jobs:
        for suite in ["ep", "step", "hold"]:
            for noise in ["off", "on"]:
                mae, energy, dmotor = evaluate(extra, suite, noise)
                w.writerow([name, seed, suite, noise, kind, f"{mae:.6f}", f"{energy:.4f}", f"{dmotor:.4f}"])
                f.flush()
        print(f"{name} s{seed}: done", file=sys.stderr)
