"""Whether this process can take part in Zenoh's shared memory, and why not.

Zenoh 1.10 mlock()s every shared-memory segment it creates or maps (zenoh-shm's POSIX segment:
mmap, then mlock). Locked memory is bounded by RLIMIT_MEMLOCK unless the process has CAP_IPC_LOCK.
The usual limit is 8 MiB (Linux's default since 5.16, systemd's, Docker's), smaller than the 16 MiB
pool Zenoh makes for its transport optimization, so:
- a process without CAP_IPC_LOCK cannot make its pool ("Error creating lazy ShmProvider: ... OS
  error 12"): it sends every payload over the link. That is any non-root user, and root inside a
  container (Docker drops CAP_IPC_LOCK). Measured: a bare Debian 12 container, 10 frames of 450 kB
  client -> router -> client, 0 in shared memory; the same with --cap-add IPC_LOCK as root, 9 of 10.
- worse, such a process still announces shared memory on its links, and a peer that can lock sends
  it shared-memory buffers it then fails to map ("Error receiving SHM buffer: ... OS error 12", a
  DEBUG line): the message is dropped. Measured on this host: a router without CAP_IPC_LOCK between
  two root clients received 1 of 10 frames. A finite limit above the pool only moves the edge: each
  peer pool a process maps (a router maps every client's) is locked again.
- every process's pool is resident in /dev/shm (a tmpfs; Docker's is 64 MiB). When it is full, Zenoh
  panics in a thread of its own ("metadata/storage.rs ... Unable to create POSIX shm segment: OS
  error 12"): measured in a container as root with CAP_IPC_LOCK and the default 64 MiB, client,
  router and two workers (4 pools of 16 MiB): a worker's Zenoh thread died and a job was lost; with
  --shm-size=1g all passed, the frames in shared memory.
So hetslam turns Zenoh's shared memory off in a process whose locked memory is bounded, or where
/dev/shm has less room than the pools of SHM_ROOM_PROCESSES processes (transport/session.py); its
links then carry every payload, losing none.
"""

from __future__ import annotations

import functools
import os
import resource

CAP_IPC_LOCK = 14  # bit of the capability sets in /proc/<pid>/status (linux/capability.h)
ZENOH_POOL_BYTES = 16 * 2**20  # transport/shared_memory/transport_optimization/pool_size, Zenoh's default
ZENOH_METADATA_BYTES = 1310720  # the metadata segment each process makes besides (seen in /dev/shm)
# a local topology is router, tracker, mapper, API and a few workers: room for 8 pools (138 MiB) is
# more than Docker's 64 MiB and less than the 256 MiB compose.yaml gives the router's IPC namespace
SHM_ROOM_PROCESSES = 8
SHM_DIR = "/dev/shm"


def shm_blocked_reason(cap_eff: int | None, memlock_soft: int, shm_free_bytes: int | None) -> str | None:
    """None when Zenoh's shared memory can work for this process, else why not. cap_eff: the
    effective capability mask (None: not known, e.g. no /proc); memlock_soft: RLIMIT_MEMLOCK's soft
    limit in bytes (resource.RLIM_INFINITY for none); shm_free_bytes: room left in /dev/shm (None:
    there is none)."""
    if not (cap_eff is not None and cap_eff >> CAP_IPC_LOCK & 1) and memlock_soft != resource.RLIM_INFINITY:
        cap = "no CAP_IPC_LOCK" if cap_eff is not None else "CAP_IPC_LOCK not known (no /proc/self/status)"
        return (f"locked memory is bounded (RLIMIT_MEMLOCK {memlock_soft / 2**20:g} MiB, {cap}) and Zenoh mlock()s "
                "every shared-memory segment it makes (a 16 MiB pool) or maps (each peer's pool)")
    room = SHM_ROOM_PROCESSES * (ZENOH_POOL_BYTES + ZENOH_METADATA_BYTES)
    if shm_free_bytes is None or shm_free_bytes < room:
        free = "does not exist" if shm_free_bytes is None else f"has {shm_free_bytes / 2**20:.0f} MiB free"
        return (f"{SHM_DIR} {free}, less than the {room / 2**20:.0f} MiB of {SHM_ROOM_PROCESSES} processes' Zenoh pools; "
                "Zenoh panics when it fills (e.g. docker run --shm-size=1g gives room)")
    return None


def effective_capabilities(status_text: str) -> int | None:
    """The CapEff mask of a /proc/<pid>/status text; None if it has none."""
    for line in status_text.splitlines():
        if line.startswith("CapEff:"):
            return int(line.split()[1], 16)
    return None


@functools.cache
def this_process_shm_blocked() -> str | None:
    """shm_blocked_reason for this process (limits and capabilities are inherited: a child started
    the usual way gets the same answer). /dev/shm's room is read once, at the first session."""
    try:
        with open("/proc/self/status") as f:
            cap_eff = effective_capabilities(f.read())
    except OSError:
        cap_eff = None
    try:
        st = os.statvfs(SHM_DIR)
        shm_free = st.f_bavail * st.f_frsize
    except OSError:
        shm_free = None
    return shm_blocked_reason(cap_eff, resource.getrlimit(resource.RLIMIT_MEMLOCK)[0], shm_free)
