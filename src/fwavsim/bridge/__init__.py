"""The ROS 2 bridge: an episode's topics live over DDS (cyclonedds, wire-compatible with
rmw_cyclonedds and rmw_fastrtps), with commands in and hardware-in-the-loop modes.

:mod:`~fwavsim.bridge.dds` holds the transport, :mod:`~fwavsim.bridge.live` the episode
runner's live sink and the lockstep controller; the topic table and the message builders,
which the bag export shares, are :mod:`fwavsim.io.ros2.messages`. docs/ros2.md is the
guide.
"""
