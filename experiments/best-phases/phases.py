#!/usr/bin/env python3
"""Where the error and the motor change are, phase by phase, on 8 s `hold`
episodes: the first 0.5 s after each target change (the transient) and the
rest of each hold, for trained runs and the PID.

    experiments/best-phases/phases.py --out DIR NAME=RUN_DIR [NAME=RUN_DIR ...]

Episodes: the first of each of the seeds 3 000 001 .. 3 000 010, actuator
noise off (seeds no training, screen or checkpoint selection used). Each
run's newest checkpoint flies in its own configuration on the default
[task]; the PID flies the default configuration. Prints one Markdown row
per controller name: mean ± sample std over the runs that share the name
(training seeds) of each phase's MAE (rad/s), mean motor change
(RPM/step) and share of motor commands at a bound of [0, 1]. The eeac
binary is $EEAC (default `eeac`).
"""
import argparse, csv, math, os, pathlib, statistics as st, subprocess

CHANGES = [0.0, 1.3, 4.1, 6.2]  # task.hold_change_times_s, and the start
AXES = ("roll", "pitch", "yaw")
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)

ap = argparse.ArgumentParser()
ap.add_argument("--out", required=True)
ap.add_argument("runs", nargs="+")
args = ap.parse_args()
eeac = os.environ.get("EEAC", "eeac")
out = pathlib.Path(args.out)
out.mkdir(parents=True, exist_ok=True)


def trace(extra, path, seed):
    cmd = [eeac, "eval", *extra, "--suite", "hold", "--episodes", "1", "--seed", str(seed),
           "--actuator-noise", "off", "--trace", str(path)]
    subprocess.run(cmd, check=True, capture_output=True)


def phases(path):
    """(MAE, motor change, saturated share) of the transients and of the rest."""
    sums = {k: [0.0, 0.0, 0.0, 0] for k in ("first", "rest")}
    prev = None
    for row in csv.DictReader(open(path)):
        t = float(row["t_s"])
        part = sums["first" if min(t - c for c in CHANGES if c <= t) < 0.5 else "rest"]
        rotors = [float(row[f"rotor{i}_rad_s"]) for i in range(1, 5)]
        part[0] += sum(abs(float(row[f"target_{a}_rad_s"]) - float(row[f"omega_{a}_rad_s"])) for a in AXES) / 3
        if prev is not None:
            part[1] += sum(abs(w - p) for w, p in zip(rotors, prev)) / 4 * RAD_S_TO_RPM
        part[2] += sum(1 for i in range(1, 5) if float(row[f"applied{i}"]) in (0.0, 1.0)) / 4
        part[3] += 1
        prev = rotors
    return [v / s[3] for k in ("first", "rest") for s in [sums[k]] for v in s[:3]]


groups = {"PID": [["--controller", "pid"]]}
for spec in args.runs:
    name, run = spec.split("=", 1)
    groups.setdefault(name, []).append(["--controller", "latest", "--run", run, "--default-task"])
cols = ["transient MAE", "transient motor change", "transient at a bound", "hold MAE", "hold motor change",
        "hold at a bound"]
print("| controller | runs | " + " | ".join(cols) + " |")
print("|---|---|" + "---|" * len(cols))
for name, members in groups.items():
    per_run = []
    for r, extra in enumerate(members):
        eps = []
        for k in range(1, 11):
            path = out / f"{name}-{r}-{k}.csv"
            trace(extra, path, 3_000_000 + k)
            eps.append(phases(path))
            path.unlink()
        per_run.append([st.mean(e[i] for e in eps) for i in range(6)])
    cells = []
    for i in range(6):
        v = [p[i] for p in per_run]
        fmt = "{:.0%}" if i in (2, 5) else "{:.3f}" if i in (0, 3) else "{:.1f}"
        cell = fmt.format(st.mean(v))
        if len(v) > 1:
            cell += " ± " + fmt.format(st.stdev(v))
        cells.append(cell)
    print(f"| {name} | {len(members)} | " + " | ".join(cells) + " |")
