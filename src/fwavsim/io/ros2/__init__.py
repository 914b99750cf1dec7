"""ROS 2 as a file format and as topics: :mod:`~fwavsim.io.ros2.messages` holds the topic
table, QoS, frames and message builders that the bag export (:mod:`fwavsim.io.rosbag`) and
the live bridge (:mod:`fwavsim.bridge`) share; beside it the fwavsim_msgs interface package,
the RViz2 configuration and the Fast DDS loopback profile (docs/ros2.md)."""
