"""The child side of the OpenCL device probe (opencl_probe.py runs this file as a script).

A listed OpenCL device is not necessarily a working one: PoCL's LLVM may not know the CPU
("unknown target CPU 'generic'": every build fails), and without a linker PoCL calls abort() at
the first launch, taking the process with it. So each device builds and runs a tiny kernel here,
in a process of its own; the parent reads one JSON line per event from stdout:
  {"start": KEY}                 before a device is probed (if no verdict follows, this one died)
  {"key": KEY, "ok": true}       the kernel built, ran and wrote the expected values
  {"key": KEY, "ok": false, "error": "..."}
This file imports nothing of hetslam, so it starts fast and runs by path from any installation.
"""

from __future__ import annotations

import json
import sys
import warnings

N = 64
KERNEL = "__kernel void probe(__global float *out) { const int i = get_global_id(0); out[i] = 2.0f * i + 1.0f; }"


def device_key(platform, dev, ordinal: int) -> list[str]:
    """What identifies a device's verdict: its platform (name and version: PoCL's version string
    names its LLVM), its name and driver version, and its rank among identical entries."""
    return [platform.name.strip(), platform.version.strip(), dev.name.strip(), dev.driver_version.strip(), str(ordinal)]


def listed_devices(cl) -> list[tuple[list[str], object]]:
    """(key, device) of every device every platform lists; [] without an ICD."""
    try:
        platforms = cl.get_platforms()
    except cl.Error:  # "platform not found": no ICD installed
        return []
    out, seen = [], {}
    for p in platforms:
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        for d in devs:
            base = tuple(device_key(p, d, 0)[:4])
            k = seen.get(base, 0)
            seen[base] = k + 1
            out.append((device_key(p, d, k), d))
    return out


def probe(cl, np, dev) -> str | None:
    """None when a tiny kernel builds, runs and writes what it should on dev, else the error."""
    try:
        ctx = cl.Context([dev])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Non-empty compiler output" is not a failure
            prg = cl.Program(ctx, KERNEL).build()
        queue = cl.CommandQueue(ctx, dev)
        buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, N * 4)
        prg.probe(queue, (N,), None, buf)  # PoCL links the kernel here (and aborts if it cannot)
        out = np.empty(N, np.float32)
        cl.enqueue_copy(queue, out, buf)
        queue.finish()
    except Exception as exc:  # a build or launch error of the driver: the device is not usable
        return f"{type(exc).__name__}: {exc}"
    want = 2.0 * np.arange(N, dtype=np.float32) + 1.0
    if not np.array_equal(out, want):
        return f"the probe kernel ran but wrote wrong values (first: {out[:4].tolist()}, expected {want[:4].tolist()})"
    return None


def main(argv: list[str]) -> int:
    import numpy as np
    import pyopencl as cl

    wanted = [list(k) for k in json.loads(argv[1])]
    for key, dev in listed_devices(cl):
        if key not in wanted:
            continue
        print(json.dumps({"start": key}), flush=True)
        err = probe(cl, np, dev)
        print(json.dumps({"key": key, "ok": err is None, **({"error": err} if err else {})}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
