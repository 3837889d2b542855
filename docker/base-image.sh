#!/usr/bin/env bash
# Print the base image the service images are built FROM, making it first if need be.
#   BASE_IMAGE=$(docker/base-image.sh)
# Order: $BASE_IMAGE if set (must exist or be pullable); the official python:3.11-slim if present
# or pullable; else a Debian 12 image made without any registry: debootstrap (minbase) from
# Debian's mirror, the host's local CA certificates added, then `docker import`. That image is
# kept in the engine (data root in $HETSLAM_CACHE) and its rootfs tarball in $HETSLAM_CACHE/base,
# so it is made once per machine. Its Python is Debian's 3.11, like the official image's minor.
set -euo pipefail
. "$(dirname "$0")/lib.sh"

OFFICIAL=python:3.11-slim
LOCAL_TAG=${HETSLAM_LOCAL_BASE:-hetslam/base:bookworm-py3.11}
SUITE=bookworm
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
TARBALL="$HETSLAM_CACHE/base/$SUITE-py3.11-rootfs.tar"

have() { docker image inspect "$1" >/dev/null 2>&1; }
pullable() { timeout 120 docker pull -q "$1" >/dev/null 2>&1; }

make_rootfs_tarball() {
    need_root "debootstrap"
    apt_install debootstrap
    local root="$HETSLAM_CACHE/base/rootfs.$$"
    rm -rf "$root"; mkdir -p "$root"
    log "base: debootstrap $SUITE from $MIRROR (about 1-2 min)"
    # python3-venv: the images make their own venv; python-is-python3: `python` as in the official
    # image; binutils, libc6-dev, libgcc-12-dev: PoCL links OpenCL kernels with ld (the Dockerfiles
    # add them to bases without them)
    debootstrap --variant=minbase --include=python3,python3-venv,python-is-python3,ca-certificates,binutils,libc6-dev,libgcc-12-dev \
        "$SUITE" "$root" "$MIRROR" >"$HETSLAM_CACHE/base/debootstrap.log" 2>&1 \
        || { tail -20 "$HETSLAM_CACHE/base/debootstrap.log" >&2; die "debootstrap failed"; }
    # A host behind an intercepting proxy trusts extra CAs; without them pip in `docker build` fails.
    if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
        cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
    fi
    chroot "$root" update-ca-certificates >/dev/null
    chroot "$root" apt-get clean
    rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/usr/share/doc/* "$root"/usr/share/man/* \
        "$root"/usr/share/locale/* "$root"/var/log/*.log
    tar --numeric-owner -C "$root" -cf "$TARBALL.part" .
    mv "$TARBALL.part" "$TARBALL"
    rm -rf "$root"
}

make_local_base() {
    mkdir -p "$(dirname "$TARBALL")"
    [ -f "$TARBALL" ] || make_rootfs_tarball
    log "base: docker import $TARBALL as $LOCAL_TAG"
    docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
        --change 'ENV REQUESTS_CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt' \
        --change 'CMD ["python3"]' \
        --message "hetslam base: debootstrap $SUITE minbase + python3" \
        "$TARBALL" "$LOCAL_TAG" >/dev/null
}

choose() {
    if [ -n "${BASE_IMAGE:-}" ]; then
        have "$BASE_IMAGE" || pullable "$BASE_IMAGE" || die "BASE_IMAGE=$BASE_IMAGE is neither present nor pullable"
        echo "$BASE_IMAGE"; return
    fi
    if have "$OFFICIAL" || pullable "$OFFICIAL"; then log "base: official $OFFICIAL"; echo "$OFFICIAL"; return; fi
    if have "$LOCAL_TAG"; then log "base: $LOCAL_TAG present (no registry reachable)"; echo "$LOCAL_TAG"; return; fi
    log "base: no registry reachable and no $OFFICIAL; making $LOCAL_TAG"
    make_local_base
    echo "$LOCAL_TAG"
}

choose
