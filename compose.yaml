# hetslam as services. docs/deploy.md is the guide; in short:
#   docker compose up -d                                   # router, API, tracker, mapper, 1 CPU worker
#   docker compose up -d --scale accel-worker=4            # more OpenCL-on-CPU workers
#   docker compose --profile gpu up -d accel-worker-gpu    # on a host with an NVIDIA GPU
#   docker compose --profile fpga up -d accel-worker-fpga  # on a host with an FPGA board
#   HETSLAM_DATASET=/data/kitti07 HETSLAM_RUN=kitti07 docker compose --profile feed run --rm feed
# Variables read here (all optional): BASE_IMAGE, HETSLAM_TAG, HETSLAM_API_PUBLISH,
# HETSLAM_ROUTER_PUBLISH, HETSLAM_LOG_LEVEL, HETSLAM_CPU_BACKENDS, HETSLAM_GPU_COUNT,
# HETSLAM_FPGA_DEVICE, HETSLAM_FPGA_DIR, HETSLAM_FPGA_BINARY, HETSLAM_DATASET, HETSLAM_RUN,
# HETSLAM_SETTINGS (camera settings of the tracker and mapper).
name: hetslam

x-build-args: &build-args
  # an official Python image on a normal machine; docker/base-image.sh makes one where no registry can be reached
  BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}

# What every hetslam container shares. init: Python as PID 1 does not act on SIGTERM, so without an
# init `docker compose down` waits for the 10 s kill timeout. ipc: every service joins
# the router's IPC namespace, so Zenoh's shared-memory transport works between containers.
x-service: &service
  init: true
  restart: unless-stopped
  ipc: "service:router"
  depends_on:
    router:
      condition: service_healthy
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "3" }

services:
  router:
    build:
      context: .
      dockerfile: services/zenoh-router/Dockerfile
      args: *build-args
    image: hetslam/router:${HETSLAM_TAG:-latest}
    init: true
    restart: unless-stopped
    ipc: shareable
    shm_size: 256m
    environment:
      HETSLAM_ROUTER_LOG_LEVEL: ${HETSLAM_LOG_LEVEL:-INFO}
    # published so that tools and workers outside compose (other hosts: see docs/deploy.md, TLS)
    # can join; loopback only unless HETSLAM_ROUTER_PUBLISH says otherwise
    ports:
      - "${HETSLAM_ROUTER_PUBLISH:-127.0.0.1:7447}:7447"
    logging:
      driver: json-file
      options: { max-size: "10m", max-file: "3" }

  api:
    <<: *service
    build:
      context: .
      dockerfile: services/api/Dockerfile
      args: *build-args
    image: hetslam/api:${HETSLAM_TAG:-latest}
    environment:
      HETSLAM_API_CONNECT: tcp/router:7447
      HETSLAM_API_DB: /data/hetslam-runs.db
      HETSLAM_API_LOG_LEVEL: ${HETSLAM_LOG_LEVEL:-INFO}
    ports:
      - "${HETSLAM_API_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - store:/data

  # OpenCL on the CPU (PoCL) and numpy. Stateless and scalable: --scale accel-worker=N.
  accel-worker:
    <<: *service
    build:
      context: .
      dockerfile: services/accel-worker/Dockerfile
      args: *build-args
    image: hetslam/accel-worker:${HETSLAM_TAG:-latest}
    environment: &worker-env
      HETSLAM_WORKER_CONNECT: tcp/router:7447
      HETSLAM_WORKER_BACKENDS: ${HETSLAM_CPU_BACKENDS:-opencl,numpy}
      HETSLAM_WORKER_LOG_LEVEL: ${HETSLAM_LOG_LEVEL:-INFO}

  # CUDA and OpenCL on NVIDIA GPUs. Needs the NVIDIA driver and NVIDIA Container Toolkit on the host.
  # One worker serves every GPU it is given (one device token each); for one worker per GPU, copy
  # this service per GPU with device_ids: ["0"], ["1"], ... instead of count.
  accel-worker-gpu:
    <<: *service
    profiles: [gpu]
    build:
      context: .
      dockerfile: services/accel-worker/Dockerfile
      args:
        <<: *build-args
        EXTRAS: services,cuda
        NVIDIA_OPENCL: "1"
    image: hetslam/accel-worker-gpu:${HETSLAM_TAG:-latest}
    environment:
      <<: *worker-env
      HETSLAM_WORKER_BACKENDS: cuda,opencl
      NVIDIA_DRIVER_CAPABILITIES: compute,utility
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${HETSLAM_GPU_COUNT:-all}
              capabilities: [gpu]

  # An Intel FPGA SDK for OpenCL board: its device node mapped in, the offline-compiled program
  # binary (.aocx) mounted read-only. The board vendor's OpenCL runtime (ICD) must be in the image:
  # build it FROM a BASE_IMAGE that has it (docs/deploy.md).
  accel-worker-fpga:
    <<: *service
    profiles: [fpga]
    build:
      context: .
      dockerfile: services/accel-worker/Dockerfile
      args: *build-args
    image: hetslam/accel-worker-fpga:${HETSLAM_TAG:-latest}
    environment:
      <<: *worker-env
      HETSLAM_WORKER_BACKENDS: fpga
      HETSLAM_FPGA_BINARY: /opt/fpga/${HETSLAM_FPGA_BINARY:-hetslam_fpga.aocx}
    devices:
      - "${HETSLAM_FPGA_DEVICE:-/dev/acl0}:${HETSLAM_FPGA_DEVICE:-/dev/acl0}"
    volumes:
      - "${HETSLAM_FPGA_DIR:-./fpga}:/opt/fpga:ro"

  tracker:
    <<: *service
    build:
      context: .
      dockerfile: services/tracker/Dockerfile
      args: *build-args
    image: hetslam/tracker:${HETSLAM_TAG:-latest}
    environment:
      HETSLAM_TRACKER_CONNECT: tcp/router:7447
      HETSLAM_TRACKER_SETTINGS: ${HETSLAM_SETTINGS:-KITTI04-12}
      HETSLAM_TRACKER_LOG_LEVEL: ${HETSLAM_LOG_LEVEL:-INFO}

  mapper:
    <<: *service
    build:
      context: .
      dockerfile: services/mapper/Dockerfile
      args: *build-args
    image: hetslam/mapper:${HETSLAM_TAG:-latest}
    environment:
      HETSLAM_MAPPER_CONNECT: tcp/router:7447
      HETSLAM_MAPPER_DB: /data/hetslam-runs.db
      HETSLAM_MAPPER_SETTINGS: ${HETSLAM_SETTINGS:-KITTI04-12}
      HETSLAM_MAPPER_LOG_LEVEL: ${HETSLAM_LOG_LEVEL:-INFO}
    volumes:
      - store:/data

  # Replays a dataset from the host (TUM / KITTI / EuRoC layout) as the frames of run HETSLAM_RUN,
  # each frame after the previous one's pose (`hetslam feed --rate max`), then exits.
  feed:
    <<: *service
    profiles: [feed]
    restart: "no"
    image: hetslam/tracker:${HETSLAM_TAG:-latest}
    build:
      context: .
      dockerfile: services/tracker/Dockerfile
      args: *build-args
    depends_on:
      tracker:
        condition: service_healthy
      mapper:
        condition: service_healthy
    environment:
      HETSLAM_RUN: ${HETSLAM_RUN:-dataset}
    volumes:
      - "${HETSLAM_DATASET:-./dataset}:/dataset:ro"
    healthcheck:
      disable: true
    command: ["sh", "-c", "exec hetslam feed /dataset --connect tcp/router:7447 --run \"$$HETSLAM_RUN\""]

  # rerun's web viewer of one run, live (`hetslam view RUN --connect ... --web`; loops from the store):
  #   HETSLAM_RUN=kitti07 docker compose --profile viewer up -d viewer
  #   then open http://localhost:9090/?url=rerun+http://localhost:9876/relay (docs/viewer.md)
  viewer:
    <<: *service
    profiles: [viewer]
    build:
      context: .
      dockerfile: services/api/Dockerfile
      args:
        <<: *build-args
        EXTRAS: services,viewer
    image: hetslam/viewer:${HETSLAM_TAG:-latest}
    environment:
      HETSLAM_RUN: ${HETSLAM_RUN:-dataset}
    # the page (9090) and the data it reads (9876): loopback only unless HETSLAM_VIEWER_PUBLISH_* say otherwise
    ports:
      - "${HETSLAM_VIEWER_PUBLISH_WEB:-127.0.0.1:9090}:9090"
      - "${HETSLAM_VIEWER_PUBLISH_DATA:-127.0.0.1:9876}:9876"
    volumes:
      - store:/data:ro
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9090/', timeout=4)"]
      interval: 5s
      timeout: 5s
      start_period: 20s
    command: ["sh", "-c", "exec hetslam view \"$$HETSLAM_RUN\" --connect tcp/router:7447 --db /data/hetslam-runs.db --web --bind 0.0.0.0 --web-port 9090 --grpc-port 9876"]

volumes:
  # the mapper's SQLite store (trajectories, keyframes, map points); `down` keeps it, `down -v` deletes it
  store: {}
