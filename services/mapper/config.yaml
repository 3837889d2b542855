# mapper defaults. Every key can be overridden by HETSLAM_MAPPER_<KEY> (lists comma-separated),
# and that by the CLI flag --<key> (see `python services/mapper/mapper.py --help`).
service_id: ""            # empty: mapper-<host>-<pid>
mode: client
connect: [tcp/127.0.0.1:7447]
listen: []
db: hetslam-runs.db       # SQLite store of every run; this process is its only writer
settings: KITTI04-12      # ORB-SLAM2 settings (shipped name or YAML path) of every run
local_ba: true
loop_closing: true        # detect and close loops after each keyframe (as `hetslam run`)
vocabulary: ""            # ORB vocabulary (.hsv) for loop detection; empty: the shipped one
run_idle_timeout_s: 900.0  # a run without a keyframe this long is closed, its map freed (it stays in the store)
ros2: false               # also publish the map as a ROS 2 PointCloud2 for zenoh-bridge-ros2dds (docs/ros.md; ros extra)
log_level: INFO
