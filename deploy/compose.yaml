# A learner and a scalable actor service on one host (README "Run on a
# cluster" / Compose):
#
#   cp deploy/eeac.env.example deploy/eeac.env   # then set the token
#   EEAC_ACTORS=2 docker compose -f deploy/compose.yaml up --build --scale actor=2
#
# EEAC_ACTORS (from the shell, default 2) is how many actors the learner
# waits for: keep it equal to --scale actor=N. The actors take the lowest free ids. Checkpoints
# land on the named volume `runs`; the run's configuration is
# deploy/k8s/run.toml, the same file the Kubernetes manifests use. The
# services talk plaintext gRPC on Compose's private network, with the token.
name: eeac
# Both services build (or reuse) the same image, so that `up --build` never
# tries to pull eeac:0.1.0 from a registry for the actors.
x-build: &build
  context: ..
  dockerfile: deploy/Dockerfile
services:
  learner:
    build: *build
    image: eeac:0.1.0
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
      - --no-shm
    entrypoint: []
    env_file:
      - eeac.env
    volumes:
      - runs:/runs
      - ./k8s/run.toml:/etc/eeac/run.toml:ro
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9464:9464"
    # The learner exits 0 when training is over: restart only a failure (or
    # a stop, which eeac-restartable reports as 143).
    restart: on-failure
    stop_grace_period: 60s
    healthcheck:
      test: ["CMD", "eeac", "health", "--learner", "http://127.0.0.1:50052"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 10s
  actor:
    build: *build
    image: eeac:0.1.0
    command:
      - eeac-restartable
      - actor
      - --learner=http://learner:50051
      - --transport=grpc
    entrypoint: []
    env_file:
      - eeac.env
    depends_on:
      learner:
        condition: service_healthy
    restart: on-failure
    stop_grace_period: 30s
volumes:
  runs:
