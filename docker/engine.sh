#!/usr/bin/env bash
# Start or stop the Docker engine the system test uses.
#   docker/engine.sh start   # a running engine is used as it is; else Debian's docker.io is installed
#                            # (if missing) and dockerd started by hand; its PID goes to a state file
#   docker/engine.sh stop    # stops only an engine that `start` started, by that PID
#   docker/engine.sh status
# The engine's data root is $HETSLAM_CACHE/docker, so images (the debootstrap base image, the
# dependency layers) survive between runs on one machine. No systemd is needed (machines here have none).
set -euo pipefail
. "$(dirname "$0")/lib.sh"

RUN_DIR="$HETSLAM_CACHE/run"
PID_FILE="$RUN_DIR/dockerd.pid"   # written only by us: the PID of the dockerd we started
DATA_ROOT="${HETSLAM_DOCKER_DATA_ROOT:-$HETSLAM_CACHE/docker}"
LOG_FILE="$RUN_DIR/dockerd.log"

engine_up() { timeout 10 docker info >/dev/null 2>&1; }

our_pid() {  # the PID of the dockerd we started, if it still runs
    [ -f "$PID_FILE" ] || return 1
    local pid
    pid=$(cat "$PID_FILE")
    [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null && [ "$(cat /proc/"$pid"/comm 2>/dev/null)" = dockerd ] && { echo "$pid"; return 0; }
    return 1
}

start() {
    if engine_up; then
        if our_pid >/dev/null; then log "engine: ours, already running (PID $(our_pid))"
        else log "engine: using the running Docker engine ($(docker info --format '{{.ServerVersion}}' 2>/dev/null))"; fi
        return 0
    fi
    need_root "starting a Docker engine"
    command -v dockerd >/dev/null || apt_install docker.io
    apt_install iptables tini   # tini is docker-init, used by `init: true`
    mkdir -p "$RUN_DIR" "$DATA_ROOT"
    rm -f "$PID_FILE"
    # dockerd starts its own containerd; both stop with it. setsid: it outlives this script.
    setsid dockerd --data-root "$DATA_ROOT" --storage-driver overlay2 --exec-root /var/run/hetslam-docker \
        --pidfile /var/run/hetslam-dockerd.pid >"$LOG_FILE" 2>&1 < /dev/null &
    echo $! > "$PID_FILE"
    local i
    for i in $(seq 1 60); do
        engine_up && { log "engine: dockerd $(docker info --format '{{.ServerVersion}}') started, PID $(cat "$PID_FILE"), data root $DATA_ROOT"; return 0; }
        kill -0 "$(cat "$PID_FILE")" 2>/dev/null || break
        sleep 0.5
    done
    tail -20 "$LOG_FILE" >&2
    die "dockerd did not become ready (log: $LOG_FILE)"
}

stop() {
    local pid
    if ! pid=$(our_pid); then
        rm -f "$PID_FILE"
        log "engine: none started by us is running; nothing to stop"
        return 0
    fi
    kill -TERM "$pid"
    local i
    for i in $(seq 1 60); do
        kill -0 "$pid" 2>/dev/null || { rm -f "$PID_FILE"; log "engine: dockerd PID $pid stopped"; return 0; }
        sleep 0.5
    done
    log "engine: dockerd PID $pid ignored SIGTERM for 30 s; SIGKILL"
    kill -KILL "$pid" 2>/dev/null || true
    rm -f "$PID_FILE"
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    status) if pid=$(our_pid); then echo "ours: PID $pid"; elif engine_up; then echo "external"; else echo "none"; fi ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
