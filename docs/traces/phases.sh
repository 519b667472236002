#!/usr/bin/env bash
# Splits the MAE of 8 s `hold` episodes into the first 0.5 s after each
# target change and the rest of each hold, for trained runs and the PID.
#   docs/traces/phases.sh OUT_DIR RUN_DIR...
# Episodes: the first of each of the seeds 3 000 001 .. 3 000 010, actuator
# noise off. The PID runs in the first run's configuration. Needs `eeac`
# on PATH (or EEAC=path/to/eeac) and python3.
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
python3 - "$out" "$#" << 'EOF'
import csv, statistics, sys
out, runs = sys.argv[1], int(sys.argv[2])
changes = [0.0, 1.3, 4.1, 6.2]  # task.hold_change_times_s, and the start
def phases(path):
    first, rest, n = [0.0, 0], [0.0, 0], 0
    for row in csv.DictReader(open(path)):
        t = float(row["t_s"])
        e = sum(abs(float(row[f"target_{a}_rad_s"]) - float(row[f"omega_{a}_rad_s"])) for a in ("roll", "pitch", "yaw")) / 3
        part = first if min(t - c for c in changes if c <= t) <= 0.5 else rest
        part[0] += e
        part[1] += 1
        n += 1
    return first[0] / first[1], rest[0] / rest[1], (first[0] + rest[0]) / n
def show(name, prefix):
    p = [phases(f"{out}/{prefix}-{k}.csv") for k in range(1, 11)]
    print(f"{name}: first 0.5 s {statistics.mean(x[0] for x in p):.3f}, rest {statistics.mean(x[1] for x in p):.3f}, "
          f"episode {statistics.mean(x[2] for x in p):.3f} rad/s")
show("PID", "pid")
for r in range(1, runs + 1):
    show(f"run {r}", f"run{r}")
EOF
