"""ROS without a ROS install (the `ros` extra: rosbags): bags as datasets (bag_dataset), runs as
rosbag2 files (bag_output), and the ROS 2 messages both use and the services publish through
zenoh-bridge-ros2dds (messages, names). An edge like hetslam.io: it imports io, camera and errors,
nothing of the SLAM core or the transport; rosbags is imported only when a function needs it."""
