#!/usr/bin/env bash
# Runs deploy/compose.yaml for real, and breaks it on purpose: the image
# built (deploy/local-image.sh), a learner and 3 actors up, one actor
# killed, one cut off the network for 10 s, a fourth scaled in, the learner
# stopped with `docker kill` and brought back, then crashed and restarted by
# the engine, the run finished, every checkpoint on the volume verified, the
# final one pulled through the published port, and the containers' user,
# root file system and capabilities checked. Then the mutual-TLS variant
# (compose.tls.yaml): an actor with the test's certificate trains, one
# without never registers.
#
#   deploy/compose-test.sh path/to/eeac      # as root, with a Docker engine and Compose
#
# Compose is `docker compose` where that answers, else `docker-compose`.
# Each step prints what it saw. Every container, network and volume made
# here, and the test image, are removed on exit, failure included; the base
# image (eeac-base:RELEASE) is kept for the next run. Bounded in time: each
# wait has a deadline, and the whole run stops after EEAC_TEST_TIMEOUT_S
# (default 1200) seconds. The deadlines guard against a hang; they are not a
# speed check: the run's pace is the engine's (about 4 k steps/s on one
# engine, several times that on another, the same binary).
set -euo pipefail
cd "$(dirname "$0")/.."
eeac=$(realpath "${1:?usage: deploy/compose-test.sh path/to/eeac}")
budget=${EEAC_TEST_TIMEOUT_S:-1200}
project="eeactest$$"
project_tls="eeactlstest$$"
image="eeac-test:$$"
work=$(mktemp -d)
chmod 0755 "$work"
started=$SECONDS

if docker compose version > /dev/null 2>&1; then
    dc=(docker compose)
else
    dc=(docker-compose)
fi

say() { printf '== [%3d s] %s\n' "$((SECONDS - started))" "$*"; }
dump() {
    local p
    for p in "$project" "$project_tls"; do
        for c in $(docker ps -aq --filter "label=com.docker.compose.project=$p"); do
            echo "--- $(docker inspect -f '{{.Name}} {{.State.Status}} exit {{.State.ExitCode}} restarts {{.RestartCount}}' "$c")" >&2
            docker logs --tail 15 "$c" 2>&1 | sed 's/^/    /' >&2
        done
    done
}
fail() { printf 'compose-test: FAILED: %s\n' "$*" >&2; dump; exit 1; }
cleanup() {
    local rc=$?
    trap - EXIT
    if [ -n "${watchdog:-}" ]; then
        pkill -P "$watchdog" 2> /dev/null || true
        kill "$watchdog" 2> /dev/null || true
        wait "$watchdog" 2> /dev/null || true
    fi
    # The container started without Compose first: its network endpoint
    # would keep Compose from removing the network and the volume.
    docker rm -f "eeac-test-untrusted-$$" > /dev/null 2>&1 || true
    for p in "$project" "$project_tls"; do
        "${dc[@]}" -p "$p" -f deploy/compose.yaml -f deploy/compose.tls.yaml down -v --remove-orphans --timeout 5 \
            > /dev/null 2>&1 || true
    done
    # Nothing of this run may stay behind.
    for p in "$project" "$project_tls"; do
        left=$(docker ps -aq --filter "label=com.docker.compose.project=$p"; docker volume ls -q --filter "label=com.docker.compose.project=$p"; docker network ls -q --filter "label=com.docker.compose.project=$p")
        if [ -n "$left" ]; then
            printf 'compose-test: FAILED: left behind by project %s: %s\n' "$p" "$(echo $left)" >&2
            rc=1
        fi
    done
    docker rmi "$image" > /dev/null 2>&1 || true
    rm -rf "$work"
    say "cleaned up (containers, networks, volumes, image $image)"
    exit "$rc"
}
trap cleanup EXIT
# The time bound: a watchdog ends this script (and so cleans up) after
# $budget seconds.
( sleep "$budget" && echo "compose-test: FAILED: over the time bound of $budget s" >&2 && kill -TERM $$ ) &
watchdog=$!
trap 'fail "stopped"' TERM INT

free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
export EEAC_IMAGE="$image" EEAC_ENV_FILE="$work/eeac.env" EEAC_RUN_TOML="$work/run.toml" EEAC_TLS_DIR="$work/certs"
# CPU limits (a fifth of a core for the learner, whose updates set the
# pace, a tenth for each actor): the run then lasts long enough for every
# fault on a fast machine, and leaves the cores to the test on a slow one.
export EEAC_ACTORS=3 EEAC_LINGER_S=300 EEAC_LEARNER_CPUS=0.2 EEAC_ACTOR_CPUS=0.1
EEAC_GRPC_PORT=$(free_port) EEAC_METRICS_PORT=$(free_port)
export EEAC_GRPC_PORT EEAC_METRICS_PORT
export EEAC_AUTH_TOKEN
EEAC_AUTH_TOKEN=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')
printf 'EEAC_AUTH_TOKEN=%s\n' "$EEAC_AUTH_TOKEN" > "$EEAC_ENV_FILE"
chmod 0644 "$EEAC_ENV_FILE"
# A short run: 1500 steps per update with 3 actors of 2 environments, a
# checkpoint every 100 k steps; an actor that misses an update is left out
# of it after 2 s. Four times the default epochs per update make the
# learner, under its CPU limit, set the pace.
total_steps=${EEAC_TEST_STEPS:-1500000}
cat > "$EEAC_RUN_TOML" <<TOML
[ppo]
num_steps = 250
reward_scale = 0.1
update_epochs = 20
[task]
ep_episode_s = 0.25
[run]
envs_per_actor = 2
total_steps = $total_steps
checkpoint_every_steps = 100000
straggler_deadline_s = 2.0
TOML
chmod 0644 "$EEAC_RUN_TOML"

compose() { "${dc[@]}" -p "$project" -f deploy/compose.yaml "$@"; }
url="http://127.0.0.1:$EEAC_GRPC_PORT"
status() { "$eeac" status --learner "$url" --json 2> "$work/status.err"; }
field() { python3 -c "import json,sys; s=json.load(sys.stdin); print($1)"; }
# wait_until SECONDS PYTHON-EXPRESSION-ON-s: polls the learner's status.
wait_until() {
    local deadline=$((SECONDS + $1))
    while [ "$SECONDS" -lt "$deadline" ]; do
        if out=$(status) && [ "$(printf '%s' "$out" | field "$2")" = True ]; then return 0; fi
        sleep 0.5
    done
    return 1
}
connected="sum(1 for a in s['actors'] if a['connected'])"
actor_steps() { status | field "sum(a['steps'] for a in s['actors'] if a['host'] == '$1')"; }
is_connected() { status | field "any(a['connected'] for a in s['actors'] if a['host'] == '$1')"; }
running() { docker ps -q --no-trunc --filter "label=com.docker.compose.project=$1" --filter "label=com.docker.compose.service=$2"; }
learner_id() { docker ps -aq --filter "label=com.docker.compose.project=$project" --filter "label=com.docker.compose.service=learner"; }
healthy() { # healthy SECONDS CONTAINER
    local deadline=$((SECONDS + $1))
    while [ "$SECONDS" -lt "$deadline" ]; do
        [ "$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{end}}' "$2" 2> /dev/null)" = healthy ] && return 0
        sleep 0.5
    done
    return 1
}

say "engine $(docker version --format '{{.Server.Version}}'), compose: ${dc[*]}"
deploy/local-image.sh "$eeac" "$image" | sed 's/^/   /'

say "step 1: up with 3 actors (${dc[*]} -p $project -f deploy/compose.yaml up -d --no-build --scale actor=3)"
compose up -d --no-build --scale actor=3 > "$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "compose up failed"; }
learner=$(learner_id)
healthy 60 "$learner" || fail "the learner's health check did not turn healthy"
say "step 1: learner health check: $(docker inspect -f '{{.State.Health.Status}}' "$learner")"
wait_until 90 "$connected == 3 and s['env_steps'] > 0" || fail "eeac status did not show 3 training actors"
say "step 1: eeac status from the host: $(status | field "$connected") actors connected, phase $(status | field "s['phase']"), $(status | field "s['env_steps']") steps"

mapfile -t actors < <(running "$project" actor)
[ "${#actors[@]}" -eq 3 ] || fail "${#actors[@]} actor containers running, not 3"
killed=${actors[0]:0:12} cut=${actors[1]:0:12}
before=$(status | field "s['env_steps']")
say "step 2: docker kill actor $killed at $before steps"
docker kill "$killed" > /dev/null
wait_until 60 "$connected == 2 and s['env_steps'] >= $before + 6000" || fail "the run did not go on without the killed actor"
say "step 2: the run goes on: $(status | field "$connected") actors connected, $(status | field "s['env_steps']") steps; $killed is $(docker inspect -f '{{.State.Status}} (exit {{.State.ExitCode}})' "$killed")"

network=$(docker network ls -q --filter "label=com.docker.compose.project=$project")
say "step 3: docker network disconnect actor $cut (it had sent $(actor_steps "$cut") steps) for 10 s"
docker network disconnect "$network" "$cut"
# What was in flight when the link went lands in the first seconds.
sleep 2
cut_steps=$(actor_steps "$cut") cut_total=$(status | field "s['env_steps']")
sleep 8
during=$(actor_steps "$cut")
steps_during=$(status | field "s['env_steps']")
docker network connect "$network" "$cut"
[ "$during" = "$cut_steps" ] || fail "actor $cut sent steps while disconnected ($cut_steps, then $during)"
[ "$steps_during" -gt "$cut_total" ] || fail "the run stalled while actor $cut was cut off"
say "step 3: while cut off it sent nothing ($cut_steps steps, then $during), the run went on ($cut_total to $steps_during steps); reconnected"
deadline=$((SECONDS + 90))
until [ "$(is_connected "$cut")" = True ] && [ "$(actor_steps "$cut")" -gt "$cut_steps" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "actor $cut did not come back after its network was reconnected"
    sleep 0.5
done
say "step 3: actor $cut is counted again: $(actor_steps "$cut") steps sent, $(status | field "$connected") actors connected"

say "step 4: scale to 4 actors (up -d --no-build --scale actor=4)"
compose up -d --no-build --scale actor=4 > "$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "scaling failed"; }
wait_until 90 "$connected == 4" || fail "the run did not reach 4 connected actors"
mapfile -t actors < <(running "$project" actor)
say "step 4: $(status | field "$connected") actors connected (${#actors[@]} containers running; ids $(status | field "sorted(a['id'] for a in s['actors'] if a['connected'])"))"

# A learner kill twice: `docker kill` is a stop the engine's restart policy
# respects (the container stays down until Compose starts it again), and a
# crash (its process killed, as the kernel's OOM killer does) is restarted
# by the engine itself. Both must resume from the newest checkpoint.
resume_check() { # resume_check WHAT STEPS-BEFORE CHECKPOINT-BEFORE
    healthy 90 "$learner" || fail "the learner did not come back healthy after $1"
    local resumed
    resumed=$(docker logs "$learner" 2>&1 | sed -n 's/^resuming from .* (step \([0-9]*\))$/\1/p' | tail -n 1)
    [ -n "$resumed" ] || fail "the restarted learner did not resume after $1"
    [ "$resumed" -ge "$3" ] || fail "after $1 the learner resumed at step $resumed, before its checkpoint $3"
    [ "$resumed" -lt "$total_steps" ] || fail "the run was over before $1"
    local now
    now=$(status | field "s['env_steps']")
    [ "$now" -ge "$3" ] && [ "$now" -gt 0 ] || fail "after $1 the run restarted from $now steps"
    wait_until 90 "$connected == 4 and s['env_steps'] > $resumed" || fail "the actors did not reconnect after $1"
    say "step 5: after $1: resumed from the checkpoint at step $resumed (killed at $2 steps, newest checkpoint $3); now $(status | field "s['env_steps']") steps, $(status | field "$connected") actors reconnected"
}
wait_until 120 "s['latest_checkpoint_step'] > 0" || fail "no checkpoint before the learner kill"
snapshot=$(status)
before=$(printf '%s' "$snapshot" | field "s['env_steps']") ckpt=$(printf '%s' "$snapshot" | field "s['latest_checkpoint_step']")
say "step 5: docker kill the learner at $before steps (newest checkpoint: step $ckpt)"
docker kill "$learner" > /dev/null
sleep 3
state=$(docker inspect -f '{{.State.Status}} (exit {{.State.ExitCode}}, restarts {{.RestartCount}})' "$learner")
say "step 5: after docker kill the learner is $state; bringing it back (up -d --no-build --scale actor=4)"
compose up -d --no-build --scale actor=4 > "$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "compose up after the kill failed"; }
resume_check "docker kill" "$before" "$ckpt"

wait_until 120 "s['latest_checkpoint_step'] > $ckpt" || fail "no new checkpoint after the first resume"
snapshot=$(status)
before=$(printf '%s' "$snapshot" | field "s['env_steps']") ckpt=$(printf '%s' "$snapshot" | field "s['latest_checkpoint_step']")
restarts=$(docker inspect -f '{{.RestartCount}}' "$learner")
say "step 5: crash the learner (SIGKILL to its process) at $before steps (newest checkpoint: step $ckpt)"
kill -KILL "$(docker inspect -f '{{.State.Pid}}' "$learner")"
deadline=$((SECONDS + 60))
until [ "$(docker inspect -f '{{.RestartCount}}' "$learner")" -gt "$restarts" ]; do
    [ "$SECONDS" -lt "$deadline" ] || fail "the engine did not restart the crashed learner"
    sleep 0.5
done
say "step 5: the engine restarted it (restart policy on-failure; restarts: $(docker inspect -f '{{.RestartCount}}' "$learner"))"
resume_check "the crash" "$before" "$ckpt"

say "step 6: waiting for the run to finish ($total_steps steps)"
wait_until 600 "s['phase'] == 'finished'" || fail "the run did not finish"
final=$(status | field "s['latest_checkpoint_step']")
[ "$final" -ge "$total_steps" ] || fail "the final checkpoint is at step $final, short of $total_steps"
say "step 6: finished at step $final; the learner lingers; checkpoints on the volume:"
volume=$(docker volume ls -q --filter "label=com.docker.compose.project=$project")
on_volume() { docker run --rm --network none -v "$volume:/runs:ro" --entrypoint "$1" "$image" "${@:2}"; }
on_volume eeac checkpoints verify /runs/run/checkpoints > "$work/verify.out" 2>&1 \
    || { cat "$work/verify.out" >&2; fail "a checkpoint on the volume does not verify"; }
on_volume sh -c 'cd /runs/run/checkpoints && sha256sum *.safetensors' > "$work/digests"
verified=$(grep -c '^ok ' "$work/verify.out")
[ "$verified" -eq "$(wc -l < "$work/digests")" ] || fail "eeac checkpoints verify checked $verified of $(wc -l < "$work/digests") files"
while read -r digest file; do
    printf '   %s  %s  %s\n' "$file" "$digest" "$(grep -F "$file" "$work/verify.out" | sed 's/.*\(step [0-9]* version [0-9]*\).*/\1: ok/')"
done < "$work/digests"
say "step 6: all $verified checkpoints pass eeac checkpoints verify"

say "step 7: eeac checkpoints pull --step latest through the published port 127.0.0.1:$EEAC_GRPC_PORT"
"$eeac" checkpoints pull --learner "$url" --step latest -o "$work/final.safetensors" 2> "$work/pull.err" \
    || { cat "$work/pull.err" >&2; fail "the pull failed"; }
pulled=$(sha256sum "$work/final.safetensors" | cut -d' ' -f1)
name=$(printf 'step-%09d.safetensors' "$final")
expected=$(awk -v n="$name" '$2 == n { print $1 }' "$work/digests")
[ "$pulled" = "$expected" ] || fail "the pulled checkpoint's SHA-256 $pulled is not the volume's $expected"
say "step 7: pulled $name, SHA-256 $pulled, the same as the file on the volume ($(tr '\n' ' ' < "$work/pull.err"))"

uid=$(docker exec "$learner" id -u)
[ "$uid" = 10001 ] || fail "the learner runs as uid $uid"
if docker exec "$learner" sh -c 'echo x > /probe' 2> "$work/ro.err"; then fail "the root file system is writable"; fi
readonly_fs=$(docker inspect -f '{{.HostConfig.ReadonlyRootfs}}' "$learner")
caps=$(docker exec "$learner" sh -c 'grep -E "^Cap(Prm|Eff|Bnd):" /proc/1/status' | tr -s '\t ' ' ' | tr '\n' ' ')
case "$caps" in *"CapPrm: 0000000000000000 CapEff: 0000000000000000 CapBnd: 0000000000000000"*) ;; *) fail "capabilities left: $caps" ;; esac
nnp=$(docker exec "$learner" sh -c 'grep ^NoNewPrivs: /proc/1/status' | tr -s '\t ' ' ')
for a in $(running "$project" actor); do
    [ "$(docker exec "$a" id -u)" = 10001 ] || fail "actor ${a:0:12} does not run as uid 10001"
done
say "step 8: inside the learner: uid $uid; read-only root ($readonly_fs): $(tr -d '\n' < "$work/ro.err"); $caps; $nnp; the actors run as uid 10001 too"

compose down -v --timeout 5 > /dev/null 2>&1 || fail "compose down failed"
say "step 8: compose down -v: the learner, the actors, the network and the volume removed"

say "step 9: mutual TLS (compose.tls.yaml): certificates made here, 1 actor with a client certificate"
mkdir -p "$EEAC_TLS_DIR"
(
    cd "$EEAC_TLS_DIR"
    ec="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
    openssl req -x509 $ec -days 1 -subj /CN=eeac-test-ca -keyout ca.key -out ca.crt 2> /dev/null
    openssl req $ec -subj /CN=eeac-learner -keyout learner.key -out learner.csr 2> /dev/null
    printf 'subjectAltName=DNS:learner,DNS:localhost\nextendedKeyUsage=serverAuth\n' > learner.ext
    openssl x509 -req -in learner.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 1 -extfile learner.ext -out learner.crt 2> /dev/null
    openssl req $ec -subj /CN=eeac-actor -keyout actor.key -out actor.csr 2> /dev/null
    printf 'extendedKeyUsage=clientAuth\n' > actor.ext
    openssl x509 -req -in actor.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 1 -extfile actor.ext -out actor.crt 2> /dev/null
    # The containers run as uid 10001: let them read the keys (test files).
    chmod 0644 ./*.key ./*.crt
)
compose_tls() { "${dc[@]}" -p "$project_tls" -f deploy/compose.yaml -f deploy/compose.tls.yaml "$@"; }
EEAC_ACTORS=1 compose_tls up -d --no-build --scale actor=1 > "$work/up.log" 2>&1 || { cat "$work/up.log" >&2; fail "compose up with TLS failed"; }
tls_learner=$(docker ps -q --filter "label=com.docker.compose.project=$project_tls" --filter "label=com.docker.compose.service=learner")
healthy 60 "$tls_learner" || fail "the TLS learner's health check did not turn healthy"
tls=(--tls-ca "$EEAC_TLS_DIR/ca.crt" --tls-cert "$EEAC_TLS_DIR/actor.crt" --tls-key "$EEAC_TLS_DIR/actor.key")
url="https://localhost:$EEAC_GRPC_PORT"
status() { "$eeac" status --learner "$url" --json "${tls[@]}" 2> "$work/status.err"; }
wait_until 90 "$connected == 1 and s['env_steps'] > 0" || fail "the actor with a client certificate did not train over TLS"
say "step 9: over mutual TLS: $(status | field "$connected") actor connected, $(status | field "s['env_steps']") steps (eeac status with the client certificate)"
if "$eeac" status --learner "$url" --tls-ca "$EEAC_TLS_DIR/ca.crt" > /dev/null 2> "$work/refused.err"; then
    fail "the learner answered a client without a certificate"
fi
say "step 9: eeac status without a client certificate is refused: $(head -n 1 "$work/refused.err")"
tls_network=$(docker network ls -q --filter "label=com.docker.compose.project=$project_tls")
docker run -d --name "eeac-test-untrusted-$$" --network "$tls_network" --read-only --cap-drop ALL \
    -v "$EEAC_TLS_DIR:/etc/eeac/tls:ro" -e "EEAC_AUTH_TOKEN=$EEAC_AUTH_TOKEN" "$image" \
    actor --learner https://learner:50051 --transport grpc --tls-ca /etc/eeac/tls/ca.crt > /dev/null
sleep 10
untrusted_log=$(docker logs "eeac-test-untrusted-$$" 2>&1 | grep -m 1 -iE 'certificate|tls|session ended' || true)
[ -n "$untrusted_log" ] || fail "the actor without a certificate logged no refusal"
n=$(status | field "len(s['actors'])")
[ "$n" = 1 ] || fail "the learner counts $n actors, with one that has no certificate"
say "step 9: an actor without a client certificate never registered (the learner knows $n actor); it logged: $untrusted_log"

say "compose test passed in $((SECONDS - started)) s: steps $final, checkpoints verified and pulled, faults survived"
