"""Which listed OpenCL devices work: each builds and runs a tiny kernel once, in a child process.

An ICD can list a device that cannot run anything: pyopencl's bundled PoCL 3.0 (LLVM 14) lists
'pthread-AMD EPYC' on a Zen 5 CPU and fails every build ("unknown target CPU 'generic'"), and a
PoCL without binutils/libc6-dev/libgcc calls abort() when it links the first kernel, which would
take the whole process down. So discovery runs opencl_probe_child.py in a child process with a
timeout, keeps the devices that built the kernel, ran it and wrote the right values, and keeps the
others' errors, mapped to advice, for `hetslam accel devices` and the backends' unavailable reason.

Cost (measured on the 2-core development machine): a child costs about 0.4 s (interpreter start
and pyopencl import) plus the builds (0.06 s each from PoCL's kernel cache, 1.3 s for a cold
one). Verdicts are therefore cached in memory per process and on disk (HETSLAM_CACHE, default
~/.cache/hetslam, file opencl-probe.json), keyed by the device (platform name and version, name,
driver version) and by what can turn a failure into a success: the ICD environment (POCL_*,
OCL_ICD_VENDORS), the linker on PATH, the pyopencl version and the time the system's package
database (/var/lib/dpkg/status) last changed, so installing a package re-probes.
HETSLAM_OPENCL_PROBE=fresh ignores the disk cache (`hetslam accel devices --reprobe` sets it).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hetslam.accel.opencl_probe_child import listed_devices

try:  # an installation without pyopencl still imports hetslam.accel (opencl_runtime says why)
    import pyopencl as cl
except ImportError:  # pragma: no cover - exercised only where pyopencl is missing
    cl = None

log = logging.getLogger(__name__)

CHILD = Path(__file__).with_name("opencl_probe_child.py")
PROBE_TIMEOUT_S = 30.0  # per device; a cold PoCL build of the probe kernel takes ~1.3 s here
CACHE_FILE = "opencl-probe.json"
DPKG_STATUS = Path("/var/lib/dpkg/status")

ADVICE_LINK = "kernels cannot be linked: install binutils, libc6-dev and libgcc-12-dev"
ADVICE_CPU = "this PoCL's LLVM does not know this CPU: install Debian's pocl-opencl-icd (PoCL 3.1)"
# (substring of the driver's words, advice), first match wins
KNOWN_ERRORS = (
    ("unknown target CPU", ADVICE_CPU),
    ('"ld" doesn\'t exist', ADVICE_LINK),
    ("linker command failed", ADVICE_LINK),
    ("Final linking of kernel", ADVICE_LINK),
    ("cannot find -l", ADVICE_LINK),
    ("cannot find crt", ADVICE_LINK),
)


@dataclass(frozen=True)
class Verdict:
    usable: bool
    error: str = ""  # the driver's own words, shortened ("" when usable)
    advice: str = ""  # what to do about it ("" when usable)
    source: str = "probe"  # probe | disk cache


_MEMO: dict[tuple[str, ...], Verdict] = {}
_WARNED: set[tuple[str, ...]] = set()
# the ICD loader reads its vendor list once per process, so the listing is fixed too: kept, because
# every job's get_runner looks the devices up (reading the names again costs ~10 us a call)
_LISTED: list | None = None
_LOCK = threading.Lock()


def advice_for(error: str) -> str:
    """The advice for a probe error: the known causes, else the driver's own words."""
    for needle, advice in KNOWN_ERRORS:
        if needle in error:
            return advice
    if "did not finish within" in error:
        return "its driver hangs on a tiny kernel"
    return "it cannot build and run a tiny kernel"


def short_error(text: str, limit: int = 300) -> str:
    """The lines that say what went wrong ('error: ...' of a build log or PoCL's stderr), else
    the last non-empty line; at most limit characters."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    picked = [ln for ln in lines if ln.lower().startswith("error") or "failed." in ln] or lines[-1:]
    out = " | ".join(dict.fromkeys(picked))
    return out if len(out) <= limit else out[: limit - 3] + "..."


def forget() -> None:
    """Drop this process's verdicts (tests; the disk cache is left alone)."""
    global _LISTED
    _MEMO.clear()
    _WARNED.clear()
    _LISTED = None


def _cache_path() -> Path:
    root = os.environ.get("HETSLAM_CACHE")
    if not root:  # the same folder the docker scripts use (docker/lib.sh)
        user_cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        root = "/var/cache/hetslam" if os.geteuid() == 0 else str(user_cache / "hetslam")
    return Path(root) / CACHE_FILE


def _fingerprint() -> str:
    env = {k: v for k, v in os.environ.items() if k.startswith("POCL_") or k == "OCL_ICD_VENDORS"}
    dpkg = DPKG_STATUS.stat().st_mtime_ns if DPKG_STATUS.exists() else 0
    version = getattr(cl, "VERSION_TEXT", "") if cl is not None else ""
    return json.dumps({"env": env, "ld": shutil.which("ld") or "", "dpkg": dpkg, "pyopencl": version}, sort_keys=True)


def _disk_key(fingerprint: str, key: tuple[str, ...]) -> str:
    return hashlib.sha1(json.dumps([fingerprint, list(key)]).encode()).hexdigest()


def _read_disk(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):  # no cache yet, or a torn/foreign file: probe again
        return {}


def _write_disk(path: Path, entries: dict) -> None:
    """Merge entries into the cache file, atomically (another process may write at the same time).
    An unwritable cache folder only costs the probe again next time."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        data = _read_disk(path)
        data.update(entries)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass


def _died(rc: int) -> str:
    if rc < 0:
        try:
            return f"the probe process was killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"the probe process was killed by signal {-rc}"
    return f"the probe process exited with status {rc}"


def _as_text(out) -> str:
    if out is None:
        return ""
    return out.decode(errors="replace") if isinstance(out, bytes) else out


def probe_keys(keys: list[tuple[str, ...]], timeout_s: float = PROBE_TIMEOUT_S) -> dict[tuple[str, ...], Verdict]:
    """Probe the devices with these keys in child processes: one child for all of them, and a new
    one for those left whenever a child dies or hangs on a device (that device is then unusable,
    with the child's stderr as the error)."""
    remaining = [tuple(k) for k in keys]
    out: dict[tuple[str, ...], Verdict] = {}
    while remaining:
        limit = timeout_s * len(remaining)
        try:
            cmd = [sys.executable, str(CHILD), json.dumps(remaining)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit)
            stdout, stderr, fault = proc.stdout, proc.stderr, (_died(proc.returncode) if proc.returncode else "")
        except subprocess.TimeoutExpired as exc:  # run() has killed the child
            stdout, stderr, fault = _as_text(exc.stdout), _as_text(exc.stderr), f"did not finish within {limit:.3g} s"
        started = None
        for line in stdout.splitlines():
            try:
                msg = json.loads(line)
            except ValueError:  # a driver that prints to stdout: not ours
                continue
            if "start" in msg:
                started = tuple(msg["start"])
            elif "key" in msg:
                err = short_error(msg.get("error", ""))
                out[tuple(msg["key"])] = Verdict(bool(msg["ok"]), err, "" if msg["ok"] else advice_for(msg.get("error", "")))
                started = None
        if started is not None:  # it died (or hung) while probing this device
            words = short_error(stderr) if stderr.strip() else ""
            err = f"{fault}" + (f": {words}" if words else "")
            out[started] = Verdict(False, err, advice_for(stderr + " " + fault))
        left = [k for k in remaining if k not in out]
        if left and started is None:  # the child failed before a device, or does not list these
            if fault:
                err = fault + (f": {short_error(stderr)}" if stderr.strip() else "")
            else:
                err = "the probe process did not list this device"
            for k in left:
                out[k] = Verdict(False, err, advice_for(stderr + " " + fault))
            left = []
        remaining = left
    return out


def device_verdicts() -> list[tuple[object, Verdict]]:
    """(device, verdict) of every listed device, in the ICD's order; [] without pyopencl or ICD."""
    global _LISTED
    if cl is None:
        return []
    with _LOCK:  # worker threads may discover at once: one probe
        if _LISTED is None:
            _LISTED = [(tuple(k), d) for k, d in listed_devices(cl)]
        missing = [k for k, _ in _LISTED if k not in _MEMO]
        if missing:
            _MEMO.update(_cached_or_probed(missing))
        verdicts = [(k, d, _MEMO[k]) for k, d in _LISTED]
    for k, _, v in verdicts:
        if not v.usable and k not in _WARNED:  # the one line each process that looks for OpenCL devices shows
            _WARNED.add(k)
            log.warning("opencl: device %r (driver %s) is not used: %s [%s]", k[2], k[3], v.advice, v.error)
    return [(d, v) for _, d, v in verdicts]


def _cached_or_probed(keys: list[tuple[str, ...]]) -> dict[tuple[str, ...], Verdict]:
    path, fp = _cache_path(), _fingerprint()
    disk = {} if os.environ.get("HETSLAM_OPENCL_PROBE") == "fresh" else _read_disk(path)
    out, need = {}, []
    for k in keys:
        hit = disk.get(_disk_key(fp, k))
        if isinstance(hit, dict) and isinstance(hit.get("usable"), bool):
            out[k] = Verdict(hit["usable"], str(hit.get("error", "")), str(hit.get("advice", "")), "disk cache")
        else:
            need.append(k)
    if need:
        t0 = time.perf_counter()
        found = probe_keys(need)
        log.debug("opencl probe of %d device(s): %.2f s", len(need), time.perf_counter() - t0)
        _write_disk(path, {_disk_key(fp, k): {**asdict(v), "device": list(k)} for k, v in found.items()})
        out.update(found)
    return out


def usable_devices() -> list:
    return [d for d, v in device_verdicts() if v.usable]
