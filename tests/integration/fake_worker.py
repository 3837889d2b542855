"""A hostile accelerator worker for the pool's tests: a real Zenoh client process that declares a
worker's job queryables and liveliness token (as services/accel_worker.py does) and answers wrong.

    python fake_worker.py --connect tcp/127.0.0.1:7447 --worker-id f1 --behaviour identity

Behaviours (each answer is the reference result, then falsified, so it decodes and looks plausible):
- identity: H21 = F21 = identity; normalize T = identity and the points unchanged; ORB keypoints
  all at pixel (0, 0);
- transposed: H21, F21 and T transposed; ORB u and v swapped;
- silent: holds every query and never replies (the client's get ends at its timeout).
It has no capabilities queryable: /workers must list it from the pool's view, not from its own word.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import threading

import numpy as np

from hetslam.accel import NormalizeResult, OrbResult, RansacResult, run_job
from hetslam.transport import accel_messages as am
from hetslam.transport import keys
from hetslam.transport.session import open_session

OPS = ("normalize", "ransac_hf", "orb_extract")


def falsify(result, behaviour: str):
    if isinstance(result, RansacResult):
        if behaviour == "identity":
            return dataclasses.replace(result, H21=np.eye(3), F21=np.eye(3))
        return dataclasses.replace(result, H21=result.H21.T.copy(), F21=result.F21.T.copy())
    if isinstance(result, NormalizeResult):
        if behaviour == "identity":
            return dataclasses.replace(result, points1n=np.ascontiguousarray(result.points1n * 0 + 1), T1=np.eye(3))
        return dataclasses.replace(result, T1=result.T1.T.copy())
    if isinstance(result, OrbResult):
        if behaviour == "identity":
            return dataclasses.replace(result, uv=np.zeros_like(result.uv))
        return dataclasses.replace(result, uv=np.ascontiguousarray(result.uv[:, ::-1]))
    raise TypeError(type(result))


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--worker-id", required=True)
    p.add_argument("--behaviour", choices=("identity", "transposed", "silent"), required=True)
    args = p.parse_args()
    session = open_session("client", [args.connect])
    held = []  # silent: a dropped query would end the client's get at once; these never end
    served = {"n": 0}

    def on_job(query):
        if args.behaviour == "silent":
            held.append(query)
            return
        try:
            msg, job, version = am.unpack_job(query.payload, query.encoding)
            result = falsify(run_job(job), args.behaviour)
            payload, encoding = am.pack_result(result, msg.job_id, args.worker_id, "numpy:fake", 1.0, version)
            query.reply(query.key_expr, payload, encoding=encoding)
            served["n"] += 1
        finally:
            query.drop()

    qs = [session.declare_queryable(keys.job(args.worker_id, op), on_job) for op in OPS]
    token = session.liveliness().declare_token(keys.worker_token("numpy", args.worker_id, "cpu0"))
    print(f"fake worker {args.worker_id} ({args.behaviour}) ready", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    token.undeclare()
    for q in qs:
        q.undeclare()
    session.close()
    print(f"fake worker {args.worker_id} stopped after {served['n']} answers, {len(held)} held", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
