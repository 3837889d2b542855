#!/usr/bin/env bash
# Make `docker compose` (v2) available. If the plugin is already there, nothing happens. Otherwise
# the plugin is built from the Go module proxy (no registry or GitHub download is needed) and the
# binary is cached in $HETSLAM_CACHE/compose/<version>/, then installed as a CLI plugin.
#   docker/compose-plugin.sh            # ensure; prints the plugin path
# Why not `go install`: compose's go.mod has exclude directives, which `go install pkg@version`
# refuses; downloading the module and building inside a writable copy works.
# Go: the one on PATH if new enough, else the official toolchain module golang.org/toolchain
# from the same proxy (Debian 12's golang-go 1.19 is too old for compose 2.40).
set -euo pipefail
. "$(dirname "$0")/lib.sh"

COMPOSE_VERSION=${COMPOSE_VERSION:-v2.40.3}   # newest that works with Debian 12's Docker 20.10 API
GO_TOOLCHAIN=${GO_TOOLCHAIN:-go1.24.11}       # compose v2.40.3 needs go >= 1.24.9
GOPROXY_URL=${GOPROXY_URL:-https://proxy.golang.org}
PLUGIN_DIR="${DOCKER_CONFIG:-$HOME/.docker}/cli-plugins"
CACHED="$HETSLAM_CACHE/compose/$COMPOSE_VERSION/docker-compose"

go_ok() {  # go_ok GO: true when GO is at least 1.24.9
    local v
    v=$("$1" env GOVERSION 2>/dev/null | sed 's/^go//') || return 1
    [ -n "$v" ] && [ "$(printf '%s\n1.24.9\n' "$v" | sort -V | head -1)" = 1.24.9 ]
}

find_go() {
    local g
    for g in "$(command -v go 2>/dev/null || true)" /usr/local/go/bin/go "$HETSLAM_CACHE/go-toolchain/$GO_TOOLCHAIN/bin/go"; do
        [ -n "$g" ] && [ -x "$g" ] && go_ok "$g" && { echo "$g"; return 0; }
    done
    # the Go distribution is published on the module proxy as golang.org/toolchain
    apt_install curl unzip ca-certificates
    local dir="$HETSLAM_CACHE/go-toolchain" zip
    zip="$dir/$GO_TOOLCHAIN.zip"
    mkdir -p "$dir"
    log "fetching Go $GO_TOOLCHAIN from $GOPROXY_URL (golang.org/toolchain)"
    curl -fsSL -o "$zip.part" "$GOPROXY_URL/golang.org/toolchain/@v/v0.0.1-$GO_TOOLCHAIN.linux-amd64.zip"
    rm -rf "$dir/extract" && mkdir -p "$dir/extract"
    unzip -q "$zip.part" -d "$dir/extract"
    rm -rf "$dir/$GO_TOOLCHAIN"
    mv "$dir/extract/golang.org/toolchain@v0.0.1-$GO_TOOLCHAIN.linux-amd64" "$dir/$GO_TOOLCHAIN"
    rm -rf "$dir/extract" "$zip.part"
    echo "$dir/$GO_TOOLCHAIN/bin/go"
}

build_compose() {
    local go src
    go=$(find_go)
    log "building docker compose $COMPOSE_VERSION with $("$go" env GOVERSION) (a few minutes on 2 cores)"
    export GOMODCACHE="$HETSLAM_CACHE/go/mod" GOCACHE="$HETSLAM_CACHE/go/build" GOFLAGS=-mod=mod GOTOOLCHAIN=local
    export GOPROXY="${GOPROXY:-$GOPROXY_URL,direct}"
    src=$("$go" mod download -json "github.com/docker/compose/v2@$COMPOSE_VERSION" | sed -n 's/^[[:space:]]*"Dir": "\(.*\)",$/\1/p')
    [ -d "$src" ] || die "go mod download of compose $COMPOSE_VERSION gave no source folder"
    local work="$HETSLAM_CACHE/compose/$COMPOSE_VERSION/src"
    rm -rf "$work" && mkdir -p "$(dirname "$work")"
    cp -r "$src" "$work" && chmod -R u+w "$work"   # the module cache is read-only
    (cd "$work" && CGO_ENABLED=0 "$go" build -trimpath \
        -ldflags "-s -w -X github.com/docker/compose/v2/internal.Version=$COMPOSE_VERSION" \
        -o "$CACHED.part" ./cmd)
    mv "$CACHED.part" "$CACHED"
    rm -rf "$work"
}

if docker compose version >/dev/null 2>&1; then
    log "docker compose present: $(docker compose version --short 2>/dev/null || docker compose version)"
    exit 0
fi
[ -x "$CACHED" ] || build_compose
mkdir -p "$PLUGIN_DIR"
install -m 0755 "$CACHED" "$PLUGIN_DIR/docker-compose"
docker compose version >/dev/null 2>&1 || die "installed $PLUGIN_DIR/docker-compose but \`docker compose\` still fails"
log "docker compose $(docker compose version --short) installed at $PLUGIN_DIR/docker-compose (cached: $CACHED)"
