# Router of a compose deployment. Overridden by HETSLAM_ROUTER_* (lists comma-separated), then by flags.
listen: [tcp/0.0.0.0:7447]
connect: []
log_level: INFO
