# A rackfocus farm on Docker Compose: one coordinator, workers scaled with
#   docker compose -f deploy/compose.yaml up -d --scale worker=4
# Run deploy/make-secrets.sh first: it writes the tokens and the TLS certificates that the
# secrets below name into deploy/secrets/ (a folder only its owner can open). Every
# container listens on 0.0.0.0, so the farm runs with tokens and TLS: the coordinator
# refuses to serve a non-loopback address without them. Walk-through: docs/deploy.md.
name: rackfocus

services:
  coordinator:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: rackfocus:local
    command:
      - coordinator
      - --listen=0.0.0.0:7878
      - --output-dir=/data/jobs
      - --state-dir=/data/state
      - --worker-token-file=/run/secrets/worker_token
      - --client-token-file=/run/secrets/client_token
      - --tls-cert=/run/secrets/coordinator_crt
      - --tls-key=/run/secrets/coordinator_key
      - --metrics-listen=0.0.0.0:9100
      - --metrics-token-file=/run/secrets/metrics_token
      - --http=0.0.0.0:8080
      - --log-format=json
    environment:
      # For the image's HEALTHCHECK (`rackfocus health`), run inside this container.
      RACKFOCUS_COORDINATOR: https://localhost:7878
      RACKFOCUS_TLS_CA: /run/secrets/ca_crt
    ports:
      - "7878:7878"
      # The live view, over TLS; the page asks for the client token.
      - "8080:8080"
      # Metrics answer only a scraper that presents the metrics token (Authorization:
      # Bearer); published on the host's loopback only.
      - "127.0.0.1:9100:9100"
    volumes:
      - farm:/data
    secrets:
      - worker_token
      - client_token
      - coordinator_crt
      - coordinator_key
      - ca_crt
      - metrics_token
    # SIGTERM checkpoints the farm's state; a restart resumes every job.
    stop_grace_period: 30s
    restart: unless-stopped

  worker:
    image: rackfocus:local
    command:
      - worker
      - --coordinator=https://coordinator:7878
      - --tls-ca=/run/secrets/ca_crt
      - --token-file=/run/secrets/worker_token
      - --metrics-listen=0.0.0.0:9100
      - --metrics-token-file=/run/secrets/metrics_token
      - --log-format=json
    depends_on:
      coordinator:
        condition: service_healthy
    # The image's check asks a coordinator; a worker has none of its own to answer.
    healthcheck:
      disable: true
    secrets:
      - worker_token
      - ca_crt
      - metrics_token
    # SIGTERM: a worker finishes and reports the units it holds, then exits.
    stop_grace_period: 2m
    restart: unless-stopped

  # One-off commands against the farm, with the client token:
  #   docker compose -f deploy/compose.yaml run --rm client submit /scenes/spheres-dof.toml -o /out/spheres.exr
  # Frames land in deploy/out (give your uid and gid so the files are yours:
  # RACKFOCUS_UID=$(id -u) RACKFOCUS_GID=$(id -g) docker compose ... run ...).
  client:
    image: rackfocus:local
    profiles: ["tools"]
    user: "${RACKFOCUS_UID:-10001}:${RACKFOCUS_GID:-10001}"
    command: ["status"]
    environment:
      RACKFOCUS_COORDINATOR: https://coordinator:7878
      RACKFOCUS_TLS_CA: /run/secrets/ca_crt
      RACKFOCUS_TOKEN_FILE: /run/secrets/client_token
    volumes:
      - ../scenes:/scenes:ro
      - ./out:/out
    working_dir: /out
    healthcheck:
      disable: true
    secrets:
      - client_token
      - ca_crt

secrets:
  worker_token:
    file: ./secrets/worker-token
  client_token:
    file: ./secrets/client-token
  coordinator_crt:
    file: ./secrets/coordinator.crt
  coordinator_key:
    file: ./secrets/coordinator.key
  ca_crt:
    file: ./secrets/ca.crt
  metrics_token:
    file: ./secrets/metrics-token

volumes:
  farm: {}
