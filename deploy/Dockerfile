# The eeac image: the release `eeac` binary on Debian slim, as a non-root
# user, with `eeac` as the entry point. Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t eeac:0.1.0 .
#
# deploy/rehearse-image.sh runs this file's build command and its runtime
# checks outside a container, where no container runtime works.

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

# --- runtime stage: glibc (the binary links it) and a shell for the
# restart wrapper; nothing else.
FROM docker.io/library/debian:bookworm-slim AS runtime
# A fixed uid/gid, so volume permissions (Kubernetes fsGroup, Compose named
# volumes) can name it.
RUN groupadd --gid 10001 eeac \
    && useradd --uid 10001 --gid 10001 --no-create-home --home-dir /runs --shell /usr/sbin/nologin eeac \
    && mkdir -p /runs /etc/eeac \
    && chown 10001:10001 /runs
COPY --from=build /usr/local/bin/eeac /usr/local/bin/eeac
COPY deploy/eeac-restartable /usr/local/bin/eeac-restartable
USER 10001:10001
WORKDIR /runs
# gRPC service, plaintext health-only port (probes), Prometheus metrics.
EXPOSE 50051 50052 9464
ENTRYPOINT ["eeac"]
CMD ["--help"]
