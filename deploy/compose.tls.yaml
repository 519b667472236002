# Mutual TLS between the learner and the actors of compose.yaml, added as a
# second Compose file:
#
#   EEAC_TLS_DIR=$PWD/certs docker compose -p eeac -f deploy/compose.yaml -f deploy/compose.tls.yaml up -d --no-build --scale actor=2
#
# EEAC_TLS_DIR (default ../certs, beside deploy/) holds ca.crt, the
# learner's learner.crt and learner.key (its names must include `learner`,
# the service's name on Compose's network, and `localhost` for the
# published port) and the actors' client certificate actor.crt and
# actor.key, all readable by uid 10001. The learner requires a client
# certificate from that CA, so an actor without one never registers. The
# health port stays plaintext and answers nothing but "serving". The
# commands are compose.yaml's with the TLS flags added (Compose replaces a
# command as a whole).
services:
  learner:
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
      - --tls-cert=/etc/eeac/tls/learner.crt
      - --tls-key=/etc/eeac/tls/learner.key
      - --tls-ca=/etc/eeac/tls/ca.crt
    volumes:
      - ${EEAC_TLS_DIR:-../certs}:/etc/eeac/tls:ro
  actor:
    command:
      - eeac-restartable
      - actor
      - --learner=https://learner:50051
      - --transport=grpc
      - --tls-cert=/etc/eeac/tls/actor.crt
      - --tls-key=/etc/eeac/tls/actor.key
      - --tls-ca=/etc/eeac/tls/ca.crt
    volumes:
      - ${EEAC_TLS_DIR:-../certs}:/etc/eeac/tls:ro
