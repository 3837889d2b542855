# accel-worker defaults. Every key can be overridden by HETSLAM_WORKER_<KEY> (lists comma-separated),
# and that by the CLI flag --<key> (see `python services/accel-worker/worker.py --help`).
worker_id: ""            # empty: <host>-<pid>
mode: client             # client of the router (or peer)
connect: [tcp/127.0.0.1:7447]
listen: []
backends: []             # empty: every backend with a device here (numpy always); e.g. [opencl]
devices: []              # empty: all devices the backends find
concurrency: 1           # executor threads (a 2-core box gains nothing from more)
queue_limit: 8           # admitted jobs (running + waiting); beyond that the worker answers BUSY
log_level: INFO
