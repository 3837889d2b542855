#!/usr/bin/env bash
# The system test: hetslam deployed with `docker compose` on a real Docker engine, checked the way a
# user would check it (REST on the published API port, Zenoh through the published router port).
#   make system-test            # or: docker/system-test.sh
# On a machine with no engine running (CI, as root) it installs Debian's docker.io and starts dockerd,
# builds the Compose v2 plugin from the Go module proxy and a base image with debootstrap (no registry
# is needed), each cached in $HETSLAM_CACHE; where Docker already runs, it uses that engine and the
# official python:3.11-slim base. Every step prints its wall time; a summary table ends the run.
# Environment: PYTHON (host interpreter with hetslam, default .venv/bin/python), SYSTEST_API_PORT
# (18000), SYSTEST_ROUTER_PORT (17447), SYSTEST_KEEP=1 (leave the deployment up), HETSLAM_CACHE,
# SYSTEST_PROJECT (compose project, default hetslam-systest), SYSTEST_SECURE (1, the default: the
# secure deployment, compose.yaml + compose.secure.yaml, checked from the host with a copy of its
# certificates; 0: plain TCP).
set -euo pipefail
cd "$(dirname "$0")/.."
. docker/lib.sh

PYTHON=${PYTHON:-.venv/bin/python}
[ -x "$PYTHON" ] || die "no host Python with hetslam at $PYTHON (run \`make setup\`, or set PYTHON)"
API_PORT=${SYSTEST_API_PORT:-18000}
ROUTER_PORT=${SYSTEST_ROUTER_PORT:-17447}
API=http://127.0.0.1:$API_PORT
SECURE=${SYSTEST_SECURE:-1}
if [ "$SECURE" = 1 ]; then
    export COMPOSE_FILE=compose.yaml:compose.secure.yaml
    ROUTER=tls/127.0.0.1:$ROUTER_PORT IN_ROUTER=tls/router:7447
else
    ROUTER=tcp/127.0.0.1:$ROUTER_PORT IN_ROUTER=tcp/router:7447
fi
DATASET=${SYSTEST_DATASET:-$PWD/../shared/datasets/kitti07-000-159}

# A project and tag of its own: the test never touches a developer's `hetslam` deployment or its store.
export COMPOSE_PROJECT_NAME=${SYSTEST_PROJECT:-hetslam-systest} HETSLAM_TAG=systest
export HETSLAM_API_PUBLISH=127.0.0.1:$API_PORT HETSLAM_ROUTER_PUBLISH=127.0.0.1:$ROUTER_PORT
export STEP_TIMES; STEP_TIMES=$(mktemp)
LOGS=$(mktemp -d)
T_START=$(date +%s)
ENGINE_OURS=0

compose() { docker compose "$@"; }
check() { "$PYTHON" tests/system/checks.py "$@"; }
quiet() {  # quiet LOGNAME CMD...: output to a log, shown (tail) only if CMD fails
    local logf="$LOGS/$1.log"; shift
    "$@" >"$logf" 2>&1 || { tail -40 "$logf" >&2; return 1; }
}
worker_ids() { compose ps -q accel-worker | while read -r c; do docker inspect -f '{{.Config.Hostname}}' "$c"; done | sort; }

summary() {
    local rc=$?
    trap - EXIT
    docker rm -f systest-outside-worker >/dev/null 2>&1 || true
    for pid in ${REF_PID:-} ${KILLER:-}; do kill "$pid" 2>/dev/null || true; done   # our background jobs, by PID
    if [ "${SYSTEST_KEEP:-0}" != 1 ] && docker info >/dev/null 2>&1; then
        # the profiles too: a profile's container left behind keeps its volumes (the secrets) from removal
        step "teardown: compose down -v" compose --profile viewer --profile feed down -v --remove-orphans -t 10 >/dev/null 2>&1 || true
        if [ "$ENGINE_OURS" = 1 ]; then
            # our engine's data root is a cache: drop the images this run's rebuilds left untagged
            docker image prune -f >/dev/null 2>&1 || true
            step "engine stop (by PID)" docker/engine.sh stop || true
        fi
    fi
    echo
    echo "system test steps (wall s):"
    awk -F'\t' '{ printf "  %-58s %8s  %s\n", $1, $2, $3 }' "$STEP_TIMES"
    printf '  %-58s %8s\n' "total" "$(( $(date +%s) - T_START ))"
    [ "$rc" = 0 ] && echo "system test: PASSED" || echo "system test: FAILED (exit $rc); logs in $LOGS"
    rm -f "$STEP_TIMES"
    [ -n "${HOST_SECRETS:-}" ] && rm -rf "$HOST_SECRETS"
    exit "$rc"
}
trap summary EXIT

# -- the machinery -----------------------------------------------------------------------------
step "engine start (Debian docker.io unless one runs)" docker/engine.sh start
[ "$(docker/engine.sh status)" = external ] || ENGINE_OURS=1
step "compose v2 plugin (cached build from the Go module proxy)" quiet compose-plugin docker/compose-plugin.sh
log "$(docker version --format 'engine {{.Server.Version}}, client {{.Client.Version}}'), compose $(docker compose version --short)"
BASE_IMAGE=$(step "base image (official, else debootstrap, cached)" docker/base-image.sh)
export BASE_IMAGE
log "BASE_IMAGE=$BASE_IMAGE"

config_clean() {  # no error and nothing on stderr (compose warns there about unset variables, obsolete keys)
    local err="$LOGS/config.err"
    compose config -q 2>"$err" && [ ! -s "$err" ] || { cat "$err" >&2; return 1; }
    compose --profile gpu --profile fpga --profile feed --profile viewer config -q 2>"$err" && [ ! -s "$err" ] || { cat "$err" >&2; return 1; }
}
step "compose config (default and gpu, fpga, feed, viewer profiles): clean" config_clean

# The router first: its dependency layer is the one every other image reuses from the cache.
step "compose build router (the shared dependency layer)" quiet build-router compose build router
step "compose build (every default service)" quiet build compose build
image_sizes() {
    docker image ls --format '{{.Repository}}:{{.Tag}}\t{{.Size}}' | grep -E "^hetslam/.*:systest|^$BASE_IMAGE" | sed 's/^/  /' >&2
    docker system df >&2
}
step "image sizes" image_sizes

# -- router, API and CPU workers ---------------------------------------------------------------
step "compose up -d --wait: router, api, 2 accel-workers" quiet up compose up -d --wait --wait-timeout 120 --scale accel-worker=2 router api accel-worker
host_secrets() {  # the tools on the host join the secure deployment with a copy of its certificates
    HOST_SECRETS=$(mktemp -d)
    compose run --rm --no-deps -T certs "tar -C /etc/hetslam/secrets -c ." | tar -C "$HOST_SECRETS" -x
    export HETSLAM_SECRETS=$HOST_SECRETS HETSLAM_ROLE=tracker   # the checks' pool asks workers as a tracker does
    HETSLAM_API_TOKEN=$(cat "$HOST_SECRETS/api-token"); export HETSLAM_API_TOKEN
    ls "$HOST_SECRETS" | tr '\n' ' ' >&2; echo >&2
}
plain_refused() {
    if HETSLAM_SECRETS= timeout 30 "$PYTHON" -c "from hetslam.transport.session import open_session
open_session('client', ['tcp/127.0.0.1:$ROUTER_PORT'], connect_timeout_s=3.0)" 2>/dev/null; then
        log "a plain TCP client joined the secure router"; return 1
    fi
}
if [ "$SECURE" = 1 ]; then
    step "secure: copy the certificates from the secrets volume to the host" host_secrets
    step "secure: a client without certificates cannot join (plain TCP)" plain_refused
fi
step "GET /workers: 2 serving" check workers --api "$API" --expect 2
step "jobs through the router: both workers serve, results = numpy" check jobs --api "$API" --router "$ROUTER" --jobs 8
FIRST_TWO=$(worker_ids)
step "scale to 3 (existing workers kept)" quiet scale3 compose up -d --wait --wait-timeout 120 --no-recreate --scale accel-worker=3 accel-worker
step "GET /workers: 3 serving" check workers --api "$API" --expect 3
kept() {
    local ids; ids=$(worker_ids)
    for id in $FIRST_TWO; do grep -qx "$id" <<<"$ids" || { log "worker $id was replaced by scaling"; return 1; }; done
}
step "the first 2 workers were not recreated" kept
THIRD=$(comm -13 <(echo "$FIRST_TWO") <(worker_ids))
step "jobs: the third worker ($THIRD) serves" check jobs --api "$API" --router "$ROUTER" --jobs 9 --served-by $THIRD
VICTIM=$(compose ps -q accel-worker); VICTIM=${VICTIM%%$'\n'*}   # no `| head`: SIGPIPE fails compose under pipefail
step "docker kill of one worker mid-run: no job lost" \
    check jobs --api "$API" --router "$ROUTER" --jobs 10 --stop-after 3 --stop-cmd "docker kill $VICTIM"
step "GET /workers: 2 serving after the kill" check workers --api "$API" --expect 2

# -- a worker outside compose (as on another host: docs/deploy.md) joins through the published router port
OUTSIDE=systest-outside-worker
outside_worker_start() {
    docker rm -f "$OUTSIDE" >/dev/null 2>&1 || true
    local secure_args=()
    [ "$SECURE" = 1 ] && secure_args=(-e HETSLAM_SECRETS=/etc/hetslam/secrets -v "${COMPOSE_PROJECT_NAME}_secrets:/etc/hetslam/secrets:ro")
    docker run -d --init --name "$OUTSIDE" --network host -e HETSLAM_WORKER_CONNECT="$ROUTER" "${secure_args[@]}" \
        -e HETSLAM_WORKER_WORKER_ID="$OUTSIDE" "hetslam/accel-worker:$HETSLAM_TAG" >/dev/null
}
step "docker run a worker outside compose" outside_worker_start
step "GET /workers: the outside worker joined (3 serving)" check workers --api "$API" --expect 3
step "jobs: the outside worker serves" check jobs --api "$API" --router "$ROUTER" --jobs 6 --served-by "$OUTSIDE"
step "docker stop of the outside worker (SIGTERM: it withdraws and exits)" quiet outside-stop docker stop -t 10 "$OUTSIDE"
step "GET /workers: 2 serving again" check workers --api "$API" --expect 2

# -- the store volume survives down / up (a synthetic run; the KITTI run is checked again below)
store_put() { compose run --rm --no-deps -T api python - store-put --db /data/hetslam-runs.db --run systest-volume --frames 50 < tests/system/checks.py; }
step "write a run into the store volume" quiet store-put store_put
step "GET /runs/systest-volume/trajectory: 50 poses" check store-get --api "$API" --run systest-volume --frames 50
down_fast() {  # with init: true every service stops on SIGTERM; without, down waits the 10 s kill timeout each
    local t0 t1; t0=$(date +%s%N)
    compose down -t 10 >"$LOGS/down.log" 2>&1
    t1=$(date +%s%N)
    local ms=$(( (t1 - t0) / 1000000 ))
    log "compose down took $ms ms"
    [ "$ms" -lt 8000 ] || { log "down took the kill timeout: a service ignores SIGTERM"; return 1; }
}
step "compose down (seconds, not the kill timeout)" down_fast
step "compose up -d --wait again" quiet up2 compose up -d --wait --wait-timeout 120 router api
step "the stored run is still there after down / up" check store-get --api "$API" --run systest-volume --frames 50

# -- SLAM through compose: KITTI 07 (160 frames) fed to tracker and mapper -----------------------
[ -d "$DATASET" ] || die "dataset $DATASET not found (set SYSTEST_DATASET)"
RUN_A=systest-kitti07 RUN_B=systest-kitti07-scaled FRAMES_B=${SYSTEST_FRAMES_B:-30}
export HETSLAM_DATASET=$DATASET

# The in-process run to compare with (`hetslam run`, same settings), cached per source and dataset:
# it costs minutes and only changes with the code.
REF_KEY=$( { find src -type f \( -name '*.py' -o -name '*.yaml' -o -name '*.cl' \) -print0 | sort -z | xargs -0 sha1sum; echo "$DATASET"; } | sha1sum | cut -c1-16)
REF_DIR="$HETSLAM_CACHE/reference/$REF_KEY"
REF_PID=
if [ ! -f "$REF_DIR/trajectory.tum" ]; then
    log "in-process reference run (cache miss: $REF_DIR), in the background"
    rm -rf "$REF_DIR.part"
    "$PYTHON" -m hetslam.cli run "$DATASET" --settings KITTI04-12 --out "$REF_DIR.part" --no-progress >"$LOGS/reference.log" 2>&1 &
    REF_PID=$!
fi
reference_done() {
    if [ -n "$REF_PID" ]; then
        wait "$REF_PID" || { tail -20 "$LOGS/reference.log" >&2; return 1; }
        rm -rf "$REF_DIR" && mv "$REF_DIR.part" "$REF_DIR"
    fi
    [ -f "$REF_DIR/trajectory.tum" ]
}

step "compose up -d --wait: + tracker, mapper, 2 accel-workers" \
    quiet up3 compose up -d --wait --wait-timeout 180 --scale accel-worker=2 tracker mapper accel-worker
step "GET /workers: 2 serving" check workers --api "$API" --expect 2
check snapshot --api "$API" --out "$LOGS/served-a.json" >/dev/null
step "feed KITTI 07 through compose (docker compose run feed)" \
    env HETSLAM_RUN=$RUN_A docker compose --profile feed run --rm -T feed
step "both workers served the run's jobs" check served-since --api "$API" --snapshot "$LOGS/served-a.json"
step "in-process reference run (hetslam run, cached)" reference_done
step "every frame over REST; ATE within 10 % of the in-process run" \
    check trajectory --api "$API" --run "$RUN_A" --dataset "$DATASET" --reference "$REF_DIR/trajectory.tum" --tolerance 0.10
if [ "$SECURE" = 1 ]; then
    step "secure: a feeder's forged ResetMap is refused, counted by the router, the run kept" \
        check forged --api "$API" --router "$ROUTER" --run "$RUN_A"
fi

# scaled to 3; a second, shorter run; one of the first two workers is killed while it initializes
BEFORE_SCALE=$(worker_ids)
step "scale to 3 workers" quiet scale3b compose up -d --wait --wait-timeout 120 --no-recreate --scale accel-worker=3 accel-worker
step "GET /workers: 3 serving" check workers --api "$API" --expect 3
NEWEST=$(comm -13 <(echo "$BEFORE_SCALE") <(worker_ids))
check snapshot --api "$API" --out "$LOGS/served-b.json" >/dev/null
VICTIM=$(for c in $(compose ps -q accel-worker); do [ "$(docker inspect -f '{{.Config.Hostname}}' "$c")" = "$NEWEST" ] || echo "$c"; done)
VICTIM=${VICTIM%%$'\n'*}
# the optional viewer profile: rerun's web viewer of RUN_B, attached to the bus (as the viewer role when secure)
step "compose build viewer (the viewer profile)" quiet build-viewer compose --profile viewer build viewer
viewer_up() {  # healthy = its page is served; then wait until it watches the run (subscribed) before the feed
    HETSLAM_RUN=$RUN_B compose --profile viewer up -d --wait --wait-timeout 120 --no-deps viewer
    local c; c=$(compose ps -q viewer)
    for _ in $(seq 60); do docker logs "$c" 2>&1 | grep -q "^watching run $RUN_B" && return 0; sleep 1; done
    docker logs "$c" 2>&1 | tail -20 >&2; return 1
}
viewer_saw_run() {  # docker stop (SIGTERM) ends `hetslam view` as Ctrl-C does: it prints what it received
    local c line; c=$(compose ps -q viewer)
    docker stop -t 30 "$c" >/dev/null
    line=$(docker logs "$c" 2>&1 | grep "^received:" | tail -1)
    [ -n "$line" ] || { docker logs "$c" 2>&1 | tail -20 >&2; return 1; }
    docker rm "$c" >/dev/null
    log "viewer: $line"
    "$PYTHON" -c '
import ast, sys
line, n = sys.argv[1], int(sys.argv[2])
got = ast.literal_eval(line.split("received: ", 1)[1].split("; dropped", 1)[0])
assert got["poses"] >= n and got["keyframes"] >= 1 and got["frames"] >= 1, f"the viewer received {got}, {n} frames fed"
' "$line" "$FRAMES_B"
}
step "compose --profile viewer up: the web viewer of $RUN_B served, watching the run" viewer_up

kill_when_started() {  # docker kill of one worker as soon as the run has its first frame (still initializing)
    check wait-frames --api "$API" --run "$RUN_B" --frames 1 --timeout 180 >/dev/null && docker kill "$VICTIM" >/dev/null
}
kill_when_started & KILLER=$!
step "feed $FRAMES_B frames with 3 workers, one killed mid-run" \
    docker compose --profile feed run --rm -T feed hetslam feed /dataset --connect "$IN_ROUTER" --run "$RUN_B" --max-frames "$FRAMES_B"
step "the worker was killed during the run" wait "$KILLER"
step "the third worker ($NEWEST) served jobs" check served-since --api "$API" --snapshot "$LOGS/served-b.json" --ids "$NEWEST"
step "no frame lost: all $FRAMES_B frames over REST" check trajectory --api "$API" --run "$RUN_B" --dataset "$DATASET" --frames "$FRAMES_B"
step "the viewer received every pose of $RUN_B, its keyframes and images" viewer_saw_run

step "compose down (seconds, not the kill timeout)" down_fast
step "compose up -d --wait again" quiet up4 compose up -d --wait --wait-timeout 120 router api
step "the KITTI trajectory is still stored after down / up" check trajectory --api "$API" --run "$RUN_A" --dataset "$DATASET"
