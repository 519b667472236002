#!/usr/bin/env bash
# A multi-host rehearsal on one Linux machine: the learner and two actors in
# their own network namespaces, each with its own address on a bridge, train
# a short run over real TCP with mutual TLS and a token. Mid-run one actor's
# link is cut (`ip link set ... down`) and restored; the run must go on with
# the other actor, take the cut one back, and finish. A third namespace pulls
# a checkpoint over TLS and checks it against the learner's file. Every
# namespace made here is removed on exit, failure included.
#
#   deploy/local-cluster.sh [path/to/eeac]       # as root; needs ip(8) and openssl
#
# Addresses: 10.211.0.1 learner (on the bridge), .11 and .12 actors, .13 the
# client. Prints a line per stage; exits non-zero on the first failure.
set -euo pipefail
eeac=$(realpath "${1:-$(command -v eeac)}")
tag="e$$"
ns_learner="${tag}-learner" ns_a0="${tag}-actor0" ns_a1="${tag}-actor1" ns_client="${tag}-client"
work=$(mktemp -d)
pids=()

cleanup() {
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
    for ns in "$ns_learner" "$ns_a0" "$ns_a1" "$ns_client"; do ip netns del "$ns" 2>/dev/null || true; done
    rm -rf "$work"
}
trap cleanup EXIT
say() { printf '== %s\n' "$*"; }
fail() { printf 'local-cluster: %s\n' "$*" >&2; for f in "$work"/*.err; do echo "--- $f" >&2; tail -n 20 "$f" >&2; done; exit 1; }

say "namespaces and links"
for ns in "$ns_learner" "$ns_a0" "$ns_a1" "$ns_client"; do
    ip netns add "$ns"
    ip -n "$ns" link set lo up
done
ip -n "$ns_learner" link add br0 type bridge
ip -n "$ns_learner" addr add 10.211.0.1/24 dev br0
ip -n "$ns_learner" link set br0 up
i=11
for ns in "$ns_a0" "$ns_a1" "$ns_client"; do
    ip link add "${tag}v$i" type veth peer name "${tag}p$i"
    ip link set "${tag}v$i" netns "$ns_learner"
    ip -n "$ns_learner" link set "${tag}v$i" master br0 up
    ip link set "${tag}p$i" netns "$ns"
    ip -n "$ns" link set "${tag}p$i" name eth0
    ip -n "$ns" addr add "10.211.0.$i/24" dev eth0
    ip -n "$ns" link set eth0 up
    i=$((i + 1))
done

say "certificates (a CA, the learner's for 10.211.0.1, a client's) and a token"
cd "$work"
ec="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
openssl req -x509 $ec -days 1 -subj /CN=eeac-rehearsal-ca -keyout ca.key -out ca.crt 2>/dev/null
openssl req $ec -subj /CN=eeac-learner -keyout learner.key -out learner.csr 2>/dev/null
printf 'subjectAltName=IP:10.211.0.1\nextendedKeyUsage=serverAuth\n' > learner.ext
openssl x509 -req -in learner.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 1 -extfile learner.ext -out learner.crt 2>/dev/null
openssl req $ec -subj /CN=eeac-actor -keyout client.key -out client.csr 2>/dev/null
printf 'extendedKeyUsage=clientAuth\n' > client.ext
openssl x509 -req -in client.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 1 -extfile client.ext -out client.crt 2>/dev/null
export EEAC_AUTH_TOKEN
EEAC_AUTH_TOKEN=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')
# 1000 steps per update (2 actors x 2 envs x 250 steps); a missing actor is
# left out of a sync update after 2 s.
cat > run.toml <<'TOML'
[ppo]
num_steps = 250
reward_scale = 0.1
[task]
ep_episode_s = 0.25
[run]
actors = 2
envs_per_actor = 2
total_steps = 300000
checkpoint_every_steps = 20000
straggler_deadline_s = 2.0
TOML
url=https://10.211.0.1:50051
tls=(--tls-ca ca.crt --tls-cert client.crt --tls-key client.key)

say "learner in $ns_learner, actors in $ns_a0 and $ns_a1"
ip netns exec "$ns_learner" "$eeac" learner --listen 0.0.0.0:50051 --config run.toml --out run --no-shm --quiet \
    --linger-s 60 --tls-cert learner.crt --tls-key learner.key --tls-ca ca.crt > learner.out 2> learner.err &
learner=$!
pids+=("$learner")
for _ in $(seq 100); do grep -q '^listening on' learner.out && break; sleep 0.1; done
grep -q '^listening on' learner.out || fail "the learner did not start"
for id in 0 1; do
    ns_var="ns_a$id"
    ip netns exec "${!ns_var}" "$eeac" actor --learner "$url" --transport grpc --id "$id" --quiet "${tls[@]}" \
        > /dev/null 2> "actor$id.err" &
    pids+=("$!")
done
actor0=${pids[1]} actor1=${pids[2]}

status() { ip netns exec "$ns_client" "$eeac" status --learner "$url" --json "${tls[@]}" 2> status.err; }
field() { python3 -c "import json,sys; s=json.load(sys.stdin); print($1)"; }
wait_until() { # wait_until SECONDS PYTHON-EXPRESSION-ON-s
    local deadline=$((SECONDS + $1))
    while [ "$SECONDS" -lt "$deadline" ]; do
        if out=$(status) && [ "$(printf '%s' "$out" | field "$2")" = True ]; then return 0; fi
        sleep 0.2
    done
    return 1
}

wait_until 60 "s['env_steps'] >= 5000" || fail "no training progress over TLS"
say "training: $(status | field "s['env_steps']") steps; cutting actor 0's link"
ip -n "$ns_a0" link set eth0 down
cut_steps=$(status | field "s['env_steps']")
a0_steps=$(status | field "[a['steps'] for a in s['actors'] if a['id'] == 0][0]")
wait_until 30 "s['env_steps'] >= $cut_steps + 3000" || fail "the run stalled without actor 0"
say "the run went on with actor 1 alone to $(status | field "s['env_steps']") steps; restoring the link"
ip -n "$ns_a0" link set eth0 up
wait_until 60 "[a['steps'] for a in s['actors'] if a['id'] == 0][0] > $a0_steps" \
    || fail "actor 0 did not come back after its link was restored"
say "actor 0 is back: $(status | field "[a['steps'] for a in s['actors'] if a['id'] == 0][0]") steps sent"

say "pulling the newest checkpoint from $ns_client"
ip netns exec "$ns_client" "$eeac" checkpoints pull --learner "$url" --step latest -o pulled.safetensors "${tls[@]}" \
    2> pull.err || fail "the pull failed"
step=$(sed -n 's/^step \([0-9]*\):.*/\1/p' pull.err)
cmp pulled.safetensors "run/checkpoints/step-$(printf '%09d' "$step").safetensors" \
    || fail "the pulled checkpoint differs from the learner's file"

say "waiting for the run to finish"
wait "$actor0" || fail "actor 0 failed"
wait "$actor1" || fail "actor 1 failed"
wait_until 60 "s['phase'] == 'finished'" || fail "the learner did not finish"
# While actor 0 was away updates had 500 steps, so the run ends on the first
# update boundary at or past 300000.
final=$(ls run/checkpoints | sed -n 's/^step-0*\([0-9][0-9]*\)\.safetensors$/\1/p' | sort -n | tail -n 1)
[ "${final:-0}" -ge 300000 ] || fail "no final checkpoint (newest: ${final:-none})"
say "the learner lingers (--linger-s): pulling the final checkpoint from $ns_client"
ip netns exec "$ns_client" "$eeac" checkpoints pull --learner "$url" --step latest -o final.safetensors "${tls[@]}" \
    2> pull.err || fail "the pull of the final checkpoint failed"
[ "$(sed -n 's/^step \([0-9]*\):.*/\1/p' pull.err)" = "$final" ] || fail "the pull did not get step $final"
cmp final.safetensors "run/checkpoints/step-$(printf '%09d' "$final").safetensors" \
    || fail "the pulled final checkpoint differs from the learner's file"
kill -INT "$learner"
wait "$learner" || fail "the learner failed"
pids=()
say "local cluster rehearsal passed: $final steps over TLS across namespaces, a cut link survived, steps $step and $final pulled"
