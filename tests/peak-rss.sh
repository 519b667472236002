#!/usr/bin/env bash
# Peak resident memory of a training run's processes, sampled while it runs.
#
#   tests/peak-rss.sh [STEPS] [OUT.csv]     # EEAC=path/to/eeac (default: target/release/eeac)
#
# Runs `eeac train --steps STEPS` (the embedded default configuration: a
# learner and two shm actors, each a process of its own, under the `eeac
# train` supervisor) and every 5 s appends each process's VmRSS and VmHWM
# (peak) from /proc to OUT.csv (default: peak-rss.csv). At the end it prints
# the peak of each role, and the peak reached in the first 10 s next to the
# final one, so growth with the run's length shows. Not run in CI: a 10 M-step
# run takes minutes.
set -euo pipefail
steps=${1:-10000000}
out=${2:-peak-rss.csv}
eeac=${EEAC:-target/release/eeac}
run=$(mktemp -d)
trap 'rm -rf "$run"' EXIT
"$eeac" train --steps "$steps" --out "$run/run" --quiet >"$run/train.log" 2>&1 &
top=$!
echo "t_s,pid,role,rss_kib,hwm_kib" >"$out"
t0=$(date +%s)
sample() {
    local now=$(($(date +%s) - t0)) p role
    for p in $top $(pgrep -P $top || true); do
        [ -r /proc/$p/status ] || continue
        # The supervisor is `eeac train`; its children are `eeac learner|actor`.
        role=supervisor
        [ "$p" != "$top" ] && role=$(tr '\0' ' ' </proc/$p/cmdline | awk '{print $2}')
        awk -v t="$now" -v p="$p" -v r="$role" '/^VmRSS/{rss=$2} /^VmHWM/{hwm=$2} END{if (hwm) print t "," p "," r "," rss "," hwm}' /proc/$p/status >>"$out"
    done
}
while kill -0 $top 2>/dev/null; do
    sample
    sleep 5
done
wait $top || { echo "training failed:"; cat "$run/train.log"; exit 1; }
awk -F, 'NR > 1 {
    if (!($3 in peak) || $5 > peak[$3]) peak[$3] = $5
    if ($1 <= 10 && (!($3 in early) || $5 > early[$3])) early[$3] = $5
}
END {
    printf "%-10s %14s %14s\n", "process", "peak (MiB)", "by 10 s (MiB)"
    for (r in peak) printf "%-10s %14.1f %14.1f\n", r, peak[r] / 1024, early[r] / 1024
}' "$out"
