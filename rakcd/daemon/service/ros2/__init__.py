"""ROS 2 without ROS: the bridge (DDS topics a ROS 2 machine on Cyclone DDS reads and writes) and
the bag export, in the service process and the CLI (docs/ROS2.md). The ``ros2`` extra."""
