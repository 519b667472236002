#!/usr/bin/env bash
# Chaos soak of the actor–learner service (not run in CI).
#
# Rounds of one 5 M-step run each (a learner process, two shm actors and one
# gRPC actor) until CHAOS_SECONDS have passed. During a run, at random times,
# a random process (an actor of either plane, or the learner) is killed with
# `kill -9` and restarted: an actor with its own id, the learner with
# `--resume`. After each run it checks that
#   - the run finished (the learner exited 0 at or past the run's steps);
#   - every file in checkpoints/ verifies (`eeac checkpoints verify`);
#   - steps and policy versions never went backwards: within each learner
#     life they rise, every resume starts from the newest checkpoint on disk
#     when the learner was killed, and resume points never decrease;
#   - no shared-memory segment or iceoryx2 file is left behind.
# and prints the kills survived and the work lost per learner kill (steps
# trained since the last checkpoint).
#
# As root it runs in a private mount namespace with its own tmpfs on
# /dev/shm and /tmp/iceoryx2 (where iceoryx2 0.10 keeps its segments and its
# node/service files), so every file there belongs to this soak and other
# runs on the box neither disturb nor hide anything. Without root it compares
# file lists before and after instead (other processes' files can then show).
#
# Usage: tests/chaos.sh            (from the repository root)
# Environment: CHAOS_SECONDS (600), CHAOS_STEPS (5000000), CHAOS_SEED
# (random), CHAOS_DIR (a new temporary directory), EEAC (the binary; default
# target/release/eeac under CARGO_TARGET_DIR, built when missing),
# CHAOS_KILL_MIN_S / CHAOS_KILL_MAX_S (2 / 8: the pause between kills).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)

if [[ -z "${CHAOS_INNER:-}" && $(id -u) -eq 0 ]] && command -v unshare > /dev/null; then
    exec unshare --mount --propagation private env CHAOS_INNER=1 bash "$0" "$@"
fi
isolated=0
if [[ -n "${CHAOS_INNER:-}" ]]; then
    mount -t tmpfs -o size=512m,mode=1777 chaos-shm /dev/shm
    mkdir -p /tmp/iceoryx2
    mount -t tmpfs -o mode=1777 chaos-iox2 /tmp/iceoryx2
    isolated=1
fi

seconds=${CHAOS_SECONDS:-600}
steps=${CHAOS_STEPS:-5000000}
seed=${CHAOS_SEED:-$RANDOM}
kill_min=${CHAOS_KILL_MIN_S:-2}
kill_max=${CHAOS_KILL_MAX_S:-8}
RANDOM=$seed
dir=${CHAOS_DIR:-$(mktemp -d /tmp/eeac-chaos.XXXXXX)}
mkdir -p "$dir"
eeac=${EEAC:-${CARGO_TARGET_DIR:-$repo/target}/release/eeac}
if [[ ! -x "$eeac" ]]; then
    (cd "$repo" && cargo build --release -p eeac)
fi

log() { echo "[chaos $(date -u +%H:%M:%S)] $*" | tee -a "$dir/chaos.log" >&2; }
fail() {
    log "FAIL: $*"
    exit 1
}

# Every file but iceoryx2's machine-wide node counter (`iox2_*_node.<version>.global_mgmt`,
# 16 bytes, created once per iceoryx2 version and kept on purpose: it belongs
# to no node or service, and every iceoryx2 process on the box shares it).
shm_files() { find /dev/shm /tmp/iceoryx2 -mindepth 1 ! -type d ! -name 'iox2_*_node.*.global_mgmt' 2> /dev/null | sort; }
shm_files > "$dir/shm-before.txt"

# Small environments: 3 actors x 2 envs x 250 steps = 1500 steps per update,
# a checkpoint every 100 k steps (the paper's interval), stragglers left out
# after 3 s so a killed actor costs little time.
cat > "$dir/chaos.toml" << 'EOF'
[ppo]
num_steps = 250
[run]
actors = 3
envs_per_actor = 2
checkpoint_every_steps = 100000
straggler_deadline_s = 3.0
EOF

declare -A pid
round=0
total_kills=0
total_learner_kills=0
all_lost=()
started=$(date +%s)

newest_checkpoint() {
    local f
    f=$(find "$1/checkpoints" -name 'step-*.safetensors' 2> /dev/null | sort | tail -n 1)
    if [[ -z "$f" ]]; then echo 0; else basename "$f" | sed 's/^step-0*\([0-9]\)/\1/; s/\.safetensors$//'; fi
}
progress_lines() { if [[ -f "$1/progress.csv" ]]; then wc -l < "$1/progress.csv"; else echo 0; fi; }
last_step() { if [[ -f "$1/progress.csv" ]]; then tail -n 1 "$1/progress.csv" | cut -d, -f1; else echo 0; fi; }

start_learner() { # run life
    local run=$1 life=$2 args=(learner --out "$run" --listen "127.0.0.1:$port" --quiet)
    if ((life == 0)); then
        args+=(--config "$dir/chaos.toml" --steps "$steps" --seed "$seed")
    else
        args+=(--resume)
    fi
    "$eeac" "${args[@]}" > "$run/logs/learner-$life.out" 2> "$run/logs/learner-$life.err" &
    pid[learner]=$!
}
start_actor() { # run slot
    local run=$1 slot=$2 plane=grpc
    ((slot < 2)) && plane=shm
    "$eeac" actor --learner "http://127.0.0.1:$port" --transport "$plane" --id "$slot" --quiet \
        >> "$run/logs/actor-$slot.log" 2>&1 &
    pid[a$slot]=$!
}
alive() { kill -0 "$1" 2> /dev/null; }

while :; do
    round=$((round + 1))
    run="$dir/round-$round"
    mkdir -p "$run/logs"
    port=$((20000 + RANDOM % 20000))
    while (echo > "/dev/tcp/127.0.0.1/$port") 2> /dev/null; do port=$((20000 + RANDOM % 20000)); done
    log "round $round: $steps steps, seed $seed, port $port, in $run"
    life=0
    kills=0
    learner_kills=0
    self_exits=0
    lost=()
    : > "$run/lives.txt" # per learner kill: progress lines, newest checkpoint, last step
    start_learner "$run" 0
    sleep 1
    for s in 0 1 2; do start_actor "$run" "$s"; done
    next_kill=$(($(date +%s) + kill_min + RANDOM % (kill_max - kill_min + 1)))
    last_progress=$(date +%s)
    last_lines=0
    while alive "${pid[learner]}"; do
        sleep 0.5
        now=$(date +%s)
        lines=$(progress_lines "$run")
        if ((lines != last_lines)); then last_lines=$lines last_progress=$now; fi
        if ((now - last_progress > 180)); then
            fail "round $round: no progress for 180 s (see $run/logs)"
        fi
        # An actor that stopped without being killed is restarted and counted.
        for s in 0 1 2; do
            if ! alive "${pid[a$s]}" && alive "${pid[learner]}"; then
                wait "${pid[a$s]}" || true
                self_exits=$((self_exits + 1))
                log "actor $s exited by itself: $(tail -n 1 "$run/logs/actor-$s.log")"
                start_actor "$run" "$s"
            fi
        done
        if ((now >= next_kill)); then
            victim=$((RANDOM % 4)) # 0, 1: shm actors, 2: gRPC actor, 3: the learner
            # Before the first checkpoint there is nothing to resume from.
            if ((victim == 3)) && [[ $(newest_checkpoint "$run") == 0 ]]; then victim=$((RANDOM % 3)); fi
            if ((victim == 3)); then
                kill -9 "${pid[learner]}" 2> /dev/null || break # it finished meanwhile
                wait "${pid[learner]}" 2> /dev/null || true
                ckpt=$(newest_checkpoint "$run")
                at=$(last_step "$run")
                echo "$(progress_lines "$run") $ckpt $at" >> "$run/lives.txt"
                lost+=($((at > ckpt ? at - ckpt : 0)))
                learner_kills=$((learner_kills + 1))
                log "kill -9 learner at step $at (newest checkpoint $ckpt, $((at > ckpt ? at - ckpt : 0)) steps to redo)"
                sleep "0.$((RANDOM % 10))"
                life=$((life + 1))
                start_learner "$run" "$life"
            else
                kill -9 "${pid[a$victim]}" 2> /dev/null || true
                wait "${pid[a$victim]}" 2> /dev/null || true
                log "kill -9 actor $victim ($( ((victim < 2)) && echo shm || echo grpc)) at step $(last_step "$run")"
                sleep "0.$((RANDOM % 10))"
                start_actor "$run" "$victim"
            fi
            kills=$((kills + 1))
            next_kill=$(($(date +%s) + kill_min + RANDOM % (kill_max - kill_min + 1)))
        fi
    done
    set +e
    wait "${pid[learner]}"
    rc=$?
    set -e
    ((rc == 0)) || fail "round $round: the learner exited with $rc: $(tail -n 3 "$run/logs/learner-$life.err")"
    # The actors stop by themselves once the learner says training is over.
    for s in 0 1 2; do
        for _ in $(seq 60); do alive "${pid[a$s]}" || break; sleep 0.5; done
        if alive "${pid[a$s]}"; then
            kill -9 "${pid[a$s]}"
            fail "round $round: actor $s still running 30 s after the run finished"
        fi
        wait "${pid[a$s]}" 2> /dev/null || true
    done
    sleep 2

    # Checks.
    final=$(last_step "$run")
    ((final >= steps)) || fail "round $round: the run stopped at step $final of $steps"
    "$eeac" checkpoints verify "$run/checkpoints" > "$run/verify.txt" 2>&1 \
        || fail "round $round: checkpoints do not verify: $(grep -v '^ok' "$run/verify.txt" | head -n 5)"
    python3 - "$run" << 'EOF' || fail "round $round: steps or versions went backwards (above)"
import csv, re, sys
from pathlib import Path
run = Path(sys.argv[1])
rows = [(int(r[0]), int(r[1])) for r in list(csv.reader(open(run / "progress.csv")))[1:]]
version = {}
for line in open(run / "verify.txt"):
    m = re.match(r"ok\s+\S+\s+step (\d+) version (\d+)", line)
    if m:
        version[int(m[1])] = int(m[2])
steps = sorted(version)
assert all(version[a] < version[b] for a, b in zip(steps, steps[1:])), "checkpoint versions do not rise with steps"
kills = [tuple(map(int, l.split())) for l in open(run / "lives.txt")]
resumes = []
for err in sorted((run / "logs").glob("learner-*.err"), key=lambda p: int(p.stem.split("-")[1]))[1:]:
    m = re.search(r"\(step (\d+)\)", err.read_text())
    resumes.append(int(m[1]) if m else None)
bounds = [0] + [k[0] - 1 for k in kills] + [len(rows)]
bad = 0
prev_resume = 0
for life in range(len(bounds) - 1):
    seg = rows[bounds[life]:bounds[life + 1]]
    for (s0, v0), (s1, v1) in zip(seg, seg[1:]):
        if not (s1 > s0 and v1 > v0):
            print(f"life {life}: step/version {s0}/{v0} then {s1}/{v1}"); bad += 1
    if life == 0:
        continue
    resume, (_, newest, _) = resumes[life - 1], kills[life - 1]
    if resume is None:
        print(f"life {life}: no resume line"); bad += 1; continue
    if resume != newest:
        print(f"life {life}: resumed at {resume}, newest checkpoint on disk was {newest}"); bad += 1
    if resume < prev_resume:
        print(f"life {life}: resumed at {resume} after an earlier resume at {prev_resume}"); bad += 1
    prev_resume = resume
    if seg and not (seg[0][0] > resume and seg[0][1] > version.get(resume, -1)):
        print(f"life {life}: first row {seg[0]} does not follow checkpoint {resume} (version {version.get(resume)})"); bad += 1
sys.exit(1 if bad else 0)
EOF
    shm_files > "$run/shm-after.txt"
    left=$(comm -13 "$dir/shm-before.txt" "$run/shm-after.txt")
    if [[ -n "$left" ]]; then
        echo "$left" > "$run/shm-left.txt"
        fail "round $round: $(echo "$left" | wc -l) shared-memory/iceoryx2 files left behind (isolated=$isolated): $(echo "$left" | head -n 5 | tr '\n' ' ')"
    fi
    n_ckpt=$(grep -c '^ok' "$run/verify.txt")
    log "round $round passed: $kills kills ($learner_kills of the learner), $self_exits actor self-exits," \
        "$n_ckpt checkpoints verified, work lost per learner kill: ${lost[*]:-none} steps"
    total_kills=$((total_kills + kills))
    total_learner_kills=$((total_learner_kills + learner_kills))
    all_lost+=("${lost[@]}")
    (($(date +%s) - started >= seconds)) && break
done

elapsed=$(($(date +%s) - started))
summary=$(printf '%s\n' "${all_lost[@]}" | awk 'NF { n++; s += $1; if ($1 > m) m = $1 }
    END { if (n) printf "mean %.0f, max %d steps over %d learner kills", s / n, m, n; else print "no learner kills" }')
log "PASS: $round rounds in $elapsed s, $total_kills kills survived ($total_learner_kills of the learner); work lost: $summary"
