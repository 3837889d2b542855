#!/usr/bin/env bash
# The package as a user installs it (`make wheel-check`, called by .ci/run): build the wheel, install
# it with its core dependencies only (no extras) into a fresh virtual environment outside the
# checkout, and from a folder outside the checkout run `hetslam demo` (short) and `hetslam run` on 40
# KITTI frames; then check that a service command without the services extra says in one line which
# extra to install. Each step's time is printed.
#   PYTHON          the interpreter for the venv (default python3)
#   HETSLAM_SHARED  the folder holding datasets/ (default: ../shared beside the checkout)
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
PYTHON=${PYTHON:-python3}
DATASET=${HETSLAM_SHARED:-$REPO/../shared}/datasets/kitti07-000-159
WORK=$(mktemp -d /tmp/hetslam-wheel.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
unset PYTHONPATH  # only the installed package may be found
STEPS=()
step() {  # step NAME COMMAND...: run it, keep its time
    local t0=$SECONDS
    echo "wheel-check: $1" >&2
    "${@:2}"
    STEPS+=("$(printf '%-34s %4d s' "$1" $((SECONDS - t0)))")
}
fail() { echo "wheel-check: FAILED: $*" >&2; exit 1; }

[ -d "$DATASET" ] || fail "no KITTI subset at $DATASET (set HETSLAM_SHARED)"
step "venv" "$PYTHON" -m venv "$WORK/venv"
V=$WORK/venv/bin
# from a copy of what the wheel is made of: setuptools leaves build/ and *.egg-info in the tree it
# builds, and a stale build/lib would carry deleted modules into the next wheel
mkdir "$WORK/tree" && cp -r "$REPO/pyproject.toml" "$REPO/README.md" "$REPO/src" "$WORK/tree/"
rm -rf "$WORK/tree/src/"*.egg-info
step "build the wheel (no deps)" "$V/pip" wheel --quiet --no-deps --disable-pip-version-check -w "$WORK/dist" "$WORK/tree"
WHEEL=$(ls "$WORK"/dist/hetslam-*.whl)
# the package data a run needs from the wheel itself: settings, vocabulary, kernels
"$V/python" - "$WHEEL" <<'PY' || fail "package data missing from the wheel"
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["hetslam/settings/KITTI04-12.yaml", "hetslam/settings/Simulator.yaml", "hetslam/data/orb_vocab.hsv",
        "hetslam/accel/kernels/normalize.cl", "hetslam/accel/kernels/orb.cl", "hetslam/accel/kernels/ransac_hf.cu"]
missing = [n for n in need if n not in names]
sys.exit(f"not in {sys.argv[1]}: {missing}" if missing else 0)
PY
step "install the wheel + core deps" "$V/pip" install --quiet --disable-pip-version-check "$WHEEL"

cd "$WORK"  # outside the checkout
where=$("$V/python" -c 'import hetslam; print(hetslam.__file__)')
case "$where" in "$WORK/venv/"*) ;; *) fail "hetslam imported from $where, not from the venv" ;; esac
step "hetslam demo (nonplanar, 40 frames)" "$V/hetslam" demo --frames 40 --out demo
[ -s demo/trajectory.tum ] && [ -s demo/eval.json ] || fail "hetslam demo wrote no trajectory or evaluation"
step "hetslam run (KITTI, 40 frames)" "$V/hetslam" run "$DATASET" --settings KITTI04-12 --max-frames 40 --out run --no-progress
[ "$(grep -vc '^#' run/trajectory.tum)" -ge 20 ] || fail "hetslam run posed fewer than 20 of 40 frames"

# no services extra: one line naming it, exit 2, no traceback
set +e
msg=$("$V/hetslam" up 2>&1)
rc=$?
set -e
[ "$rc" = 2 ] || fail "hetslam up without the services extra exited $rc: $msg"
[ "$(printf '%s\n' "$msg" | wc -l)" = 1 ] || fail "hetslam up without the services extra said more than one line: $msg"
case "$msg" in *"pip install 'hetslam[services]'"*) ;; *) fail "hetslam up does not name the extra: $msg" ;; esac
echo "wheel-check: hetslam up without the extra says: $msg"

echo "wheel-check passed ($WHEEL from outside the checkout):"
printf '  %s\n' "${STEPS[@]}"
