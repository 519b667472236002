#!/usr/bin/env bash
# Builds the eeac image without a container registry: the Debian release
# that deploy/Dockerfile names is made locally with debootstrap and
# imported as a base image, then the Dockerfile's `prebuilt` target is built
# on it from an eeac binary built on this host (which must run the same
# Debian release, or an older glibc).
#
#   deploy/local-image.sh path/to/eeac [IMAGE]     # as root; IMAGE defaults to eeac:0.1.0
#
# The base image is tagged eeac-base:RELEASE and kept: a second run reuses
# it (remove it with `docker rmi eeac-base:RELEASE` to make it again). The
# package mirror is the one this machine's apt already uses, read from
# /etc/apt/sources.list and /etc/apt/sources.list.d/ (EEAC_DEBIAN_MIRROR
# overrides it). Prints a line per step.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
binary=$(realpath "${1:?usage: deploy/local-image.sh path/to/eeac [IMAGE]}")
image=${2:-eeac:0.1.0}
say() { printf '== %s\n' "$*"; }
fail() { printf 'local-image: %s\n' "$*" >&2; exit 1; }
[ -x "$binary" ] || fail "$binary is not an executable"
docker version --format '{{.Server.Version}}' > /dev/null 2>&1 || fail "no Docker engine answers"

# The release: the word before "-slim" in the Dockerfile's RUNTIME_BASE.
release=$(sed -n 's/^ARG RUNTIME_BASE=.*debian:\([a-z]*\)-slim$/\1/p' "$here/Dockerfile")
[ -n "$release" ] || fail "deploy/Dockerfile names no Debian release in ARG RUNTIME_BASE"
base="eeac-base:$release"

# The first mirror that apt uses for `deb` packages of $release's main
# component: deb822 stanzas (*.sources) and one-line entries (*.list).
apt_mirror() {
    local f
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        awk -v rel="$release" '
            BEGIN { RS = ""; FS = "\n" }
            {
                types = ""; uris = ""; suites = ""; comps = ""
                for (i = 1; i <= NF; i++) {
                    line = $i
                    if (line ~ /^#/) continue
                    if (sub(/^Types:[ \t]*/, "", line)) types = " " line " "
                    else if (sub(/^URIs:[ \t]*/, "", line)) uris = line
                    else if (sub(/^Suites:[ \t]*/, "", line)) suites = " " line " "
                    else if (sub(/^Components:[ \t]*/, "", line)) comps = " " line " "
                }
                if (types ~ / deb / && suites ~ (" " rel " ") && comps ~ / main /) {
                    split(uris, u, /[ \t]+/); print u[1]; exit
                }
            }' "$f"
    done
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        # deb [options] URI SUITE COMPONENT...
        sed -e 's/#.*//' -e 's/\[[^]]*\]//' "$f" | awk -v rel="$release" '
            $1 == "deb" && $3 == rel { for (i = 4; i <= NF; i++) if ($i == "main") { print $2; exit } }'
    done
}

if docker image inspect "$base" > /dev/null 2>&1; then
    say "base image $base: reused ($(docker image inspect -f '{{.Created}}' "$base"))"
else
    command -v debootstrap > /dev/null || fail "debootstrap is not installed (Debian package debootstrap)"
    mirror=${EEAC_DEBIAN_MIRROR:-$(apt_mirror | head -n 1)}
    [ -n "$mirror" ] || fail "no apt source for Debian $release main in /etc/apt: set EEAC_DEBIAN_MIRROR"
    root=$(mktemp -d)
    trap 'rm -rf "$root"' EXIT
    say "base image $base: debootstrap --variant=minbase $release from the apt mirror of this machine"
    started=$SECONDS
    debootstrap --variant=minbase "$release" "$root" "$mirror" > "$root.log" 2>&1 \
        || { tail -n 20 "$root.log" >&2; rm -f "$root.log"; fail "debootstrap failed"; }
    rm -f "$root.log"
    # What a slim image leaves out: package caches and lists, documentation.
    rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* \
        "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/usr/share/locale/*
    tar -C "$root" --numeric-owner -c . | docker import --message "debootstrap $release minbase" - "$base" > /dev/null
    rm -rf "$root"
    trap - EXIT
    say "base image $base: made in $((SECONDS - started)) s ($(docker image inspect -f '{{.Size}}' "$base") bytes)"
fi

# A build context of just the two files the prebuilt target copies.
context=$(mktemp -d)
trap 'rm -rf "$context"' EXIT
mkdir "$context/deploy"
cp "$here/eeac-restartable" "$context/deploy/"
cp "$binary" "$context/eeac"
# Debug information is of no use in the image and makes the context large.
if command -v strip > /dev/null; then strip --strip-debug "$context/eeac" 2> /dev/null || true; fi
say "image $image: the prebuilt target on $base"
docker build --quiet -f "$here/Dockerfile" --target prebuilt --build-arg "RUNTIME_BASE=$base" -t "$image" "$context" \
    > "$context/build.log" 2>&1 || { cat "$context/build.log" >&2; fail "docker build failed"; }
say "image $image: $(docker image inspect -f '{{.Id}}' "$image"), $(docker run --rm "$image" --version)"
