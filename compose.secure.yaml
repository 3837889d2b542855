# The secure deployment (docs/deploy.md, "Secure topology"): roles on the bus. Laid over compose.yaml:
#   docker compose -f compose.yaml -f compose.secure.yaml up -d        # or COMPOSE_FILE=compose.yaml:compose.secure.yaml
# A one-shot `certs` service makes, on first start, a CA, one mutual-TLS certificate per role
# (router, tracker, mapper, worker, api, feeder, viewer, supervisor; the role is the certificate's common name)
# and the API token in the `secrets` volume; later starts keep them. The router then listens on
# TLS only and enforces the per-role access control, deny by default (docs/protocol.md, "Roles on
# the bus"); every service joins as its role. A profile cannot change the settings of the other
# services, hence a second file instead of `--profile secure`.
# Tools on the host join through the published router port with a copy of the volume's files:
#   docker compose -f compose.yaml -f compose.secure.yaml run --rm --no-deps -T certs \
#       tar -C /etc/hetslam/secrets -c . | tar -C ./secrets -x
#   hetslam feed DATASET --connect tls/127.0.0.1:7447 --secrets ./secrets

x-secrets: &secrets-volume
  - secrets:/etc/hetslam/secrets:ro

services:
  certs:
    build:
      context: .
      dockerfile: services/tracker/Dockerfile
      args:
        BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
    image: hetslam/tracker:${HETSLAM_TAG:-latest}
    init: true
    restart: "no"
    # root for the one write into the fresh volume (it is root's), then handed to the services' user
    user: root
    entrypoint: ["sh", "-c"]
    command:
      - hetslam secrets /etc/hetslam/secrets --ca-dir /etc/hetslam/ca --router-name router --router-name localhost
        --router-name 127.0.0.1 && chown -R 10001:10001 /etc/hetslam/secrets
    # the CA's key in a volume of its own that no service mounts: a service's files cannot sign certificates
    volumes:
      - secrets:/etc/hetslam/secrets
      - ca:/etc/hetslam/ca
    healthcheck:
      disable: true

  router:
    depends_on:
      certs:
        condition: service_completed_successfully
    environment:
      HETSLAM_ROUTER_LISTEN: tls/0.0.0.0:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes: *secrets-volume

  api:
    environment:
      HETSLAM_API_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
      HETSLAM_API_TOKEN_FILE: /etc/hetslam/secrets/api-token  # the bearer token every route but /health needs
    volumes:
      - store:/data
      - secrets:/etc/hetslam/secrets:ro

  accel-worker:
    environment:
      HETSLAM_WORKER_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes: *secrets-volume

  accel-worker-gpu:
    environment:
      HETSLAM_WORKER_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes: *secrets-volume

  accel-worker-fpga:
    environment:
      HETSLAM_WORKER_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes:
      - "${HETSLAM_FPGA_DIR:-./fpga}:/opt/fpga:ro"
      - secrets:/etc/hetslam/secrets:ro

  tracker:
    environment:
      HETSLAM_TRACKER_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes: *secrets-volume

  mapper:
    environment:
      HETSLAM_MAPPER_CONNECT: tls/router:7447
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes:
      - store:/data
      - secrets:/etc/hetslam/secrets:ro

  feed:
    environment:
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes:
      - "${HETSLAM_DATASET:-./dataset}:/dataset:ro"
      - secrets:/etc/hetslam/secrets:ro
    command: ["sh", "-c", "exec hetslam feed /dataset --connect tls/router:7447 --run \"$$HETSLAM_RUN\""]

  viewer:
    environment:
      HETSLAM_SECRETS: /etc/hetslam/secrets
    volumes:
      - store:/data:ro
      - secrets:/etc/hetslam/secrets:ro
    command: ["sh", "-c", "exec hetslam view \"$$HETSLAM_RUN\" --connect tls/router:7447 --db /data/hetslam-runs.db --web --bind 0.0.0.0 --web-port 9090 --grpc-port 9876"]

volumes:
  # the secure deployment's CA, per-role certificates and keys, API token (`down -v` deletes them)
  secrets: {}
  ca: {}
