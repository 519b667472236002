# A learner and a scalable actor service on one host (docs/guide/cluster.md
# walks through it). With the image built (deploy/Dockerfile, or
# deploy/local-image.sh where no registry can be reached) and the token in
# deploy/eeac.env:
#
#   EEAC_ACTORS=3 docker compose -p eeac -f deploy/compose.yaml up -d --no-build --scale actor=3
#
# (`docker-compose` instead of `docker compose` where Compose is the
# standalone tool.) EEAC_ACTORS (default 2) is how many actors the learner
# waits for: keep it equal to --scale actor=N. The actors take the lowest
# free ids. Checkpoints land on the named volume `runs`; the run's
# configuration is deploy/k8s/run.toml, the same file the Kubernetes
# manifests use. The services talk plaintext gRPC on Compose's private
# network, with the token; compose.tls.yaml, added with a second -f, makes
# it mutual TLS.
#
# Settings from the shell, each with its default:
#   EEAC_IMAGE=eeac:0.1.0             the image both services run
#   EEAC_ENV_FILE=eeac.env            the file holding EEAC_AUTH_TOKEN
#   EEAC_RUN_TOML=./k8s/run.toml      the run's configuration
#   EEAC_GRPC_PORT=50051              the host port (loopback) of the gRPC service
#   EEAC_METRICS_PORT=9464            the host port (loopback) of /metrics
#   EEAC_LINGER_S=600                 how long a finished learner keeps serving
#   EEAC_LEARNER_CPUS=0               the learner's CPU limit (0: none)
#   EEAC_ACTOR_CPUS=0                 each actor's CPU limit (0: none)
#
# The containers run as uid 10001 with a read-only root file system, every
# capability dropped and no privilege escalation; /tmp is a tmpfs.
# Both services build (or reuse) the same image, so that `up --build` never
# tries to pull the image from a registry for the actors.
x-build: &build
  context: ..
  dockerfile: deploy/Dockerfile
x-hardening: &hardening
  read_only: true
  cap_drop:
    - ALL
  security_opt:
    - no-new-privileges:true
  tmpfs:
    - /tmp
services:
  learner:
    build: *build
    image: ${EEAC_IMAGE:-eeac:0.1.0}
    <<: *hardening
    command:
      - eeac-restartable
      - learner
      - --listen=0.0.0.0:50051
      - --health-listen=0.0.0.0:50052
      - --metrics-listen=0.0.0.0:9464
      - --out=/runs/run
      - --config=/etc/eeac/run.toml
      - --actors=${EEAC_ACTORS:-2}
      - --resume-if-any
      - --linger-s=${EEAC_LINGER_S:-600}
      - --no-shm
    entrypoint: []
    env_file:
      - ${EEAC_ENV_FILE:-eeac.env}
    volumes:
      - runs:/runs
      - ${EEAC_RUN_TOML:-./k8s/run.toml}:/etc/eeac/run.toml:ro
    ports:
      - "127.0.0.1:${EEAC_GRPC_PORT:-50051}:50051"
      - "127.0.0.1:${EEAC_METRICS_PORT:-9464}:9464"
    # A CPU limit (0: none).
    cpus: ${EEAC_LEARNER_CPUS:-0}
    # The learner exits 0 when training is over: restart only a failure (or
    # a stop, which eeac-restartable reports as 143).
    restart: on-failure
    stop_grace_period: 60s
    healthcheck:
      test: ["CMD", "eeac", "health", "--learner", "http://127.0.0.1:50052"]
      interval: 2s
      timeout: 5s
      retries: 3
      start_period: 10s
  actor:
    build: *build
    image: ${EEAC_IMAGE:-eeac:0.1.0}
    <<: *hardening
    command:
      - eeac-restartable
      - actor
      - --learner=http://learner:50051
      - --transport=grpc
    entrypoint: []
    env_file:
      - ${EEAC_ENV_FILE:-eeac.env}
    # A CPU limit per actor (0: none), e.g. to leave cores to the learner.
    cpus: ${EEAC_ACTOR_CPUS:-0}
    depends_on:
      learner:
        condition: service_healthy
    restart: on-failure
    stop_grace_period: 30s
volumes:
  runs:
