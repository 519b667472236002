#!/usr/bin/env bash
# Splits the MAE of 8 s `hold` episodes into the first 0.5 s after each
# target change and the rest of each hold, for trained runs and the PID; for
# a run with the error integral, splits the rest of the holds by whether an
# axis's integral sits at its clamp.
#   experiments/traces/phases.sh OUT_DIR RUN_DIR...
# Episodes: the first of each of the seeds 3 000 001 .. 3 000 010, actuator
# noise off. The PID runs in the first run's configuration. Needs `eeac`
# on PATH (or EEAC=path/to/eeac) and python3 (3.11 or later, for tomllib).
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 OUT_DIR RUN_DIR..." >&2; exit 2; }
eeac=${EEAC:-eeac}
out=$1
shift
mkdir -p "$out"
for k in $(seq 1 10); do
    seed=$((3000000 + k))
    "$eeac" eval --controller pid --config "$1/config.toml" --suite hold --episodes 1 --seed "$seed" \
        --actuator-noise off --trace "$out/pid-$k.csv" > /dev/null
    r=0
    for run in "$@"; do
        r=$((r + 1))
        "$eeac" eval --controller latest --run "$run" --suite hold --episodes 1 --seed "$seed" \
            --actuator-noise off --trace "$out/run$r-$k.csv" > /dev/null
    done
done
python3 - "$out" "$@" << 'EOF'
import csv, statistics, sys, tomllib
out, run_dirs = sys.argv[1], sys.argv[2:]
changes = [0.0, 1.3, 4.1, 6.2]  # task.hold_change_times_s, and the start
AXES = ("roll", "pitch", "yaw")
def phases(path, limit):
    """MAE of the first 0.5 s after each change, of the rest of the holds and
    of the episode; and, in the rest of the holds, the share of axis-steps
    whose error integral sits at its clamp with their mean error, the mean
    error of the other axis-steps, and the share of steps with a motor's
    applied duty below 0.02."""
    first, rest, n = [0.0, 0], [0.0, 0], 0
    at_clamp, free, low = [0.0, 0], [0.0, 0], 0
    for row in csv.DictReader(open(path)):
        t = float(row["t_s"])
        errors = [abs(float(row[f"target_{a}_rad_s"]) - float(row[f"omega_{a}_rad_s"])) for a in AXES]
        e = sum(errors) / 3
        in_first = min(t - c for c in changes if c <= t) <= 0.5
        part = first if in_first else rest
        part[0] += e
        part[1] += 1
        n += 1
        if not in_first:
            low += min(float(row[f"applied{i}"]) for i in range(1, 5)) < 0.02
            for k, err in enumerate(errors):
                side = at_clamp if limit and abs(float(row[f"obs{7 + k}"])) >= 0.999 * limit else free
                side[0] += err
                side[1] += 1
    axis_steps = at_clamp[1] + free[1]
    return (first[0] / first[1], rest[0] / rest[1], (first[0] + rest[0]) / n, at_clamp[1] / axis_steps,
            at_clamp[0] / max(at_clamp[1], 1), free[0] / max(free[1], 1), low / rest[1])
def show(name, prefix, limit):
    p = [phases(f"{out}/{prefix}-{k}.csv", limit) for k in range(1, 11)]
    m = [statistics.mean(x[i] for x in p) for i in range(7)]
    line = f"{name}: first 0.5 s {m[0]:.3f}, rest {m[1]:.3f}, episode {m[2]:.3f} rad/s"
    if limit:
        line += (f"; rest of the holds: integral at its clamp in {m[3]:.0%} of axis-steps (error {m[4]:.3f}), "
                 f"elsewhere {m[5]:.3f} rad/s")
    print(line + f"; a motor below 2 % duty in {m[6]:.0%} of the rest")
def integral_limit(run_dir):
    # The integral is obs[7:10] when it is on (common/src/observation.rs).
    obs = tomllib.load(open(f"{run_dir}/config.toml", "rb")).get("obs", {})
    return obs.get("integral_limit_rad") if obs.get("error_integral") else None
show("PID", "pid", None)
for r, run_dir in enumerate(run_dirs, 1):
    show(f"run {r} ({run_dir})", f"run{r}", integral_limit(run_dir))
EOF
