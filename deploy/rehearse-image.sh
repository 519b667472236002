#!/usr/bin/env bash
# Rehearses deploy/Dockerfile where no container runtime can run: the build
# stage's own cargo command (read from the Dockerfile), then the runtime
# stage's files assembled in a staging root and run there as the image's
# non-root user (its USER uid, through setpriv): `eeac --version`, a short
# training over loopback gRPC in the image's working directory, and the
# restart wrapper's exit status on SIGTERM. It also checks that the binary
# needs no shared library beyond glibc's and libgcc's, which the runtime
# stage (Debian slim) has.
#
#   deploy/rehearse-image.sh          # as root (to switch user); ~5 min cold
set -euo pipefail
cd "$(dirname "$0")/.."
dockerfile=deploy/Dockerfile

build_cmd=$(grep -o 'cargo build --release --locked --bin eeac' "$dockerfile" | head -n 1)
uid=$(sed -n 's/^USER \([0-9]*\):.*/\1/p' "$dockerfile" | tail -n 1)
if [ -z "$build_cmd" ] || [ -z "$uid" ]; then
    echo "cannot read the build command or the USER of $dockerfile" >&2
    exit 1
fi
if [ "$(id -u)" != 0 ]; then
    echo "skipped: switching to the image's uid $uid needs root" >&2
    exit 0
fi

echo "== build stage: $build_cmd"
$build_cmd
binary="${CARGO_TARGET_DIR:-target}/release/eeac"

echo "== shared libraries"
unexpected=$(ldd "$binary" | awk '{print $1}' \
    | grep -vE '^(linux-vdso\.so\.1|/lib64/ld-linux-x86-64\.so\.2|libc\.so\.6|libm\.so\.6|libgcc_s\.so\.1|libpthread\.so\.0|libdl\.so\.2|librt\.so\.1)$' || true)
if [ -n "$unexpected" ]; then
    echo "the binary needs libraries the runtime stage lacks: $unexpected" >&2
    exit 1
fi
ldd "$binary"

echo "== runtime stage, as uid $uid"
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
chmod 0755 "$stage"
install -D -m 0755 "$binary" "$stage/usr/local/bin/eeac"
install -D -m 0755 deploy/eeac-restartable "$stage/usr/local/bin/eeac-restartable"
mkdir -p "$stage/runs"
chown "$uid:$uid" "$stage/runs"
as_image_user() {
    (cd "$stage/runs" && setpriv --reuid="$uid" --regid="$uid" --clear-groups \
        env -i PATH="$stage/usr/local/bin:/usr/bin:/bin" HOME="$stage/runs" TMPDIR="$stage/runs" "$@")
}
as_image_user sh -c 'test "$(id -u)" != 0'
as_image_user eeac --version
as_image_user eeac train --transport grpc --steps 20000 --quiet --out run
test -f "$stage/runs/run/checkpoints/step-000020000.safetensors"
echo "trained 20000 steps over loopback gRPC as uid $uid"

echo "== eeac-restartable: a stopped learner exits 143"
as_image_user sh -c '
    eeac-restartable learner --listen 127.0.0.1:0 --out stopped --quiet > addr.txt &
    pid=$!
    while [ ! -s addr.txt ]; do sleep 0.1; done
    kill -TERM "$pid"
    set +e
    wait "$pid"
    status=$?
    test "$status" = 143 || { echo "exit status $status, not 143" >&2; exit 1; }
    ls stopped/checkpoints/step-*.safetensors > /dev/null
'
echo "image rehearsal passed"
