# Shared by the docker/*.sh scripts: the cache folder, step timing, logging.
# Everything slow (the compose binary, Go, the Docker data root with the base image and build
# cache) lives in HETSLAM_CACHE, outside the repository, so a second run on the same machine is fast.

if [ -z "${HETSLAM_CACHE:-}" ]; then
    if [ "$(id -u)" = 0 ]; then HETSLAM_CACHE=/var/cache/hetslam; else HETSLAM_CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/hetslam"; fi
fi
export HETSLAM_CACHE
mkdir -p "$HETSLAM_CACHE"

log() { printf '[%s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "error: $*"; exit 1; }

# step NAME CMD...: run CMD, print NAME and its wall time; the timings are also appended to
# $STEP_TIMES (one "name<TAB>seconds" line each) when that is set.
step() {
    local name=$1; shift
    local t0 t1 rc=0
    t0=$(date +%s.%N)
    log "step: $name ..."
    "$@" || rc=$?
    t1=$(date +%s.%N)
    local dt
    dt=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')
    if [ "$rc" = 0 ]; then log "step: $name: ok in ${dt} s"; else log "step: $name: FAILED (exit $rc) after ${dt} s"; fi
    [ -n "${STEP_TIMES:-}" ] && printf '%s\t%s\t%s\n' "$name" "$dt" "$([ "$rc" = 0 ] && echo ok || echo FAILED)" >> "$STEP_TIMES"
    return "$rc"
}

need_root() { [ "$(id -u)" = 0 ] || die "$1 needs root (run as root, or start Docker yourself first)"; }

apt_install() {  # apt_install PKG...: install Debian packages that are missing
    local missing=()
    for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
    [ ${#missing[@]} = 0 ] && return 0
    need_root "installing ${missing[*]}"
    log "apt-get install ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null \
        || { apt-get update >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null; }
}
