# tracker defaults. Every key can be overridden by HETSLAM_TRACKER_<KEY> (lists comma-separated),
# and that by the CLI flag --<key> (see `python services/tracker/tracker.py --help`).
service_id: ""            # empty: tracker-<host>-<pid>
mode: client              # client of the router (or peer)
connect: [tcp/127.0.0.1:7447]
listen: []
settings: KITTI04-12      # ORB-SLAM2 settings (shipped name or YAML path) of every run
wait_for_mapper: true     # a needed keyframe waits for the mapper (datasets); false: realtime (live input)
mapper_wait_s: 30.0       # longest such wait; then tracking goes on (a dead mapper must not stop it)
ring_size: 1              # frames kept per run while busy; older ones are dropped (state DROPPED)
pool_timeout_s: 10.0      # per-attempt timeout of an accelerator job
device_type: ""           # preferred worker device type: cpu | gpu | fpga; empty: any
worker_fallback: true     # run a job in-process when no worker serves it
relocalization: true      # a LOST run relocalizes on its map (as `hetslam run`); false: it stays LOST
vocabulary: ""            # ORB vocabulary (.hsv) for relocalization; empty: the shipped one
max_frame_bytes: 25165824  # largest frame message accepted (24 MiB)
max_frame_pixels: 25000000 # largest image (width x height), read from its header before decoding
max_runs: 200             # runs tracked at once; a frame of one more run is refused (TOO_MANY_RUNS)
run_idle_timeout_s: 600.0 # a run without a frame this long is closed, its thread and memory freed
ros2: false               # also publish pose, path, tf as ROS 2 CDR for zenoh-bridge-ros2dds (docs/ros.md; ros extra)
log_level: INFO
