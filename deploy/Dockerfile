# The eeac image: the release `eeac` binary on Debian slim, as a non-root
# user, with `eeac` as the entry point. Build from the repository root
# (BuildKit, for the cache mounts of the build stage):
#
#   docker build -f deploy/Dockerfile -t eeac:0.1.0 .
#
# Where no registry can be reached, deploy/local-image.sh makes the base
# image with debootstrap and builds the `prebuilt` target on it from a
# binary built outside (RUNTIME_BASE names that base). The stages are in
# this order because Docker's legacy builder builds every stage before its
# target: `prebuilt` comes before the toolchain stage, which it does not
# need, and `runtime`, the default target, comes last.
# deploy/rehearse-image.sh runs this file's build command and its runtime
# checks outside a container, where no container runtime works.

# The release and variant of Debian the image runs on; its name also tells
# deploy/local-image.sh which release to debootstrap.
ARG RUNTIME_BASE=docker.io/library/debian:bookworm-slim

# --- runtime base: glibc (the binary links it) and a shell for the restart
# wrapper; nothing else.
FROM ${RUNTIME_BASE} AS runtime-base
# A fixed uid/gid, so volume permissions (Kubernetes fsGroup, Compose named
# volumes) can name it.
RUN groupadd --gid 10001 eeac \
    && useradd --uid 10001 --gid 10001 --no-create-home --home-dir /runs --shell /usr/sbin/nologin eeac \
    && mkdir -p /runs /etc/eeac \
    && chown 10001:10001 /runs
COPY deploy/eeac-restartable /usr/local/bin/eeac-restartable
USER 10001:10001
WORKDIR /runs
# gRPC service, plaintext health-only port (probes), Prometheus metrics.
EXPOSE 50051 50052 9464
ENTRYPOINT ["eeac"]
CMD ["--help"]

# --- prebuilt: the runtime base with a binary from the build context's
# top level (`eeac`), built outside on the same Debian release.
FROM runtime-base AS prebuilt
COPY eeac /usr/local/bin/eeac

# --- build stage: the same toolchain line as the workspace (rust-version
# in Cargo.toml); protoc comes from the protoc-bin-vendored crate, fonts are
# embedded, so no system package is needed.
FROM docker.io/library/rust:1-bookworm AS build
WORKDIR /src
COPY . .
# The cargo registry and the target directory are cached between builds
# (BuildKit); the binary is copied out of the cache mount.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin eeac \
    && install -m 0755 target/release/eeac /usr/local/bin/eeac

# --- runtime: the runtime base with the binary of the build stage.
FROM runtime-base AS runtime
COPY --from=build /usr/local/bin/eeac /usr/local/bin/eeac
