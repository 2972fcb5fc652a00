"""Bringup of the IEDS HIL suite for full ROS 2 installs (``ros2 launch ieds_bringup ...``)."""
