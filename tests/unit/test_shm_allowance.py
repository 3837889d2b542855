"""When hetslam turns Zenoh's shared memory off (transport/shm_allowance.py): locked memory bounded."""

from __future__ import annotations

import json
import resource

import pytest
from needs import import_or_skip

from hetslam.transport.shm_allowance import CAP_IPC_LOCK, effective_capabilities, shm_blocked_reason, this_process_shm_blocked

MiB = 2**20
ROOMY = 24 * 1024 * MiB  # this host's /dev/shm
ROOT_IN_DOCKER = 0xA80425FB  # Docker's default set for root: no CAP_IPC_LOCK
ROOT_ON_HOST = 0x1FFFEFFFFFF


def test_ipc_lock_or_an_unlimited_memlock_leaves_shared_memory_on():
    assert ROOT_ON_HOST >> CAP_IPC_LOCK & 1 and not ROOT_IN_DOCKER >> CAP_IPC_LOCK & 1
    assert shm_blocked_reason(ROOT_ON_HOST, 8 * MiB, ROOMY) is None
    assert shm_blocked_reason(1 << CAP_IPC_LOCK, 64 * 1024, 1024 * MiB) is None
    assert shm_blocked_reason(0, resource.RLIM_INFINITY, ROOMY) is None
    assert shm_blocked_reason(None, resource.RLIM_INFINITY, ROOMY) is None


@pytest.mark.parametrize("cap_eff, limit, says", [
    (ROOT_IN_DOCKER, 8 * MiB, "RLIMIT_MEMLOCK 8 MiB, no CAP_IPC_LOCK"),
    (0, 64 * MiB, "RLIMIT_MEMLOCK 64 MiB, no CAP_IPC_LOCK"),  # a finite limit only moves the edge
    (None, 8 * MiB, "CAP_IPC_LOCK not known"),
])  # fmt: skip
def test_bounded_locked_memory_blocks_shared_memory_and_says_why(cap_eff, limit, says):
    reason = shm_blocked_reason(cap_eff, limit, ROOMY)
    assert reason is not None and says in reason and "mlock" in reason


@pytest.mark.parametrize("free, says", [(64 * MiB, "has 64 MiB free"), (None, "does not exist")])
def test_a_dev_shm_without_room_for_the_pools_blocks_shared_memory(free, says):
    # Docker's 64 MiB holds 4 pools; when it is full Zenoh panics in its own thread (a job lost)
    reason = shm_blocked_reason(ROOT_ON_HOST, 8 * MiB, free)
    assert reason is not None and says in reason and "/dev/shm" in reason and "--shm-size" in reason
    assert shm_blocked_reason(ROOT_ON_HOST, 8 * MiB, 1024 * MiB) is None


def test_effective_capabilities_of_a_status_text():
    assert effective_capabilities("Name:\tx\nCapPrm:\t0000000000000001\nCapEff:\t00000000a80425fb\n") == ROOT_IN_DOCKER
    assert effective_capabilities("Name:\tx\n") is None


def test_hetslam_sessions_turn_shared_memory_off_exactly_where_it_is_blocked():
    import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
    from hetslam.transport.session import zenoh_config

    enabled = json.loads(zenoh_config("router", listen=["tcp/127.0.0.1:0"]).get_json("transport/shared_memory/enabled"))
    assert enabled is (this_process_shm_blocked() is None), this_process_shm_blocked()
