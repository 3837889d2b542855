#!/usr/bin/env bash
# The Debian packages hetslam needs outside its virtual environment, checked one line each.
#   .ci/system-packages.sh check     # `make` runs this before it installs anything
#   .ci/system-packages.sh install   # .ci/run, as root with apt: installs what is missing, then checks
# Stops (exit 1) where a package the build or every OpenCL kernel needs is missing:
#   python3-venv                          `python3 -m venv` (Debian ships ensurepip separately)
#   binutils, libc6-dev, libgcc-12-dev    PoCL links every OpenCL kernel with ld against libc and
#                                         libgcc; without them it aborts the process at the first launch
# Warns (one line, no stop) where pocl-opencl-icd is missing: pyopencl's bundled PoCL 3.0 (LLVM 14)
# works on CPUs its LLVM knows, but not on newer ones (a Zen 5 EPYC: "unknown target CPU 'generic'");
# Debian's PoCL 3.1 does. hetslam then drops the bundled device (`hetslam accel devices` says why),
# so only the OpenCL tests are affected: they skip, or fail under HETSLAM_REQUIRE=opencl.
# Without dpkg (not Debian) only the tools are checked: ld on PATH, python3 -m venv.
set -euo pipefail

PYTHON=${PYTHON:-python3}
STOP=(python3-venv binutils libc6-dev libgcc-12-dev)
WARN=(pocl-opencl-icd)

installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

check() {
    local rc=0
    if ! command -v dpkg-query >/dev/null; then
        command -v ld >/dev/null && echo "system: ld found (not Debian: package names not checked)" \
            || { echo "system: missing ld (binutils): PoCL cannot link OpenCL kernels"; rc=1; }
        "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null && echo "system: $PYTHON -m venv works" \
            || { echo "system: $PYTHON cannot make a venv (ensurepip missing)"; rc=1; }
        return "$rc"
    fi
    local missing=()
    for p in "${STOP[@]}"; do installed "$p" && echo "system: $p installed" || missing+=("$p"); done
    for p in "${WARN[@]}"; do
        installed "$p" && echo "system: $p installed" || echo "system: warning: $p is not installed: on CPUs newer" \
            "than the bundled PoCL's LLVM 14 (e.g. Zen 5) OpenCL has no device (apt-get install $p)"
    done
    if [ ${#missing[@]} -gt 0 ]; then
        echo "system: missing ${missing[*]}: as root, apt-get install ${missing[*]} (.ci/run does, as root)"
        rc=1
    fi
    return "$rc"
}

install() {
    local missing=()
    for p in "${STOP[@]}" "${WARN[@]}"; do installed "$p" || missing+=("$p"); done
    if [ ${#missing[@]} -gt 0 ]; then
        [ "$(id -u)" = 0 ] || { echo "system: installing ${missing[*]} needs root"; return 1; }
        echo "system: apt-get install ${missing[*]}"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null \
            || { apt-get update >/dev/null && apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null; }
    fi
    check
}

case "${1:-check}" in
    check) check ;;
    install) install ;;
    *) echo "usage: $0 check|install" >&2; exit 2 ;;
esac
