"""The ROS 2 dialect of the wire: rmw_zenoh's key expressions, liveliness tokens,
attachments and CDR messages, spoken with plain Zenoh sessions (no ROS install).

- :mod:`.names`: data keys, graph (liveliness) tokens and their QoS field;
- :mod:`.attachment`: the attachment rmw_zenoh requires on every sample;
- :mod:`.messages`: CDR through rosbags' typestore, type hashes, and the conversions between
  ROS messages and the planner's quantities (twist, pose, path, odometry);
- :mod:`.node`: a ROS 2 node on a Zenoh session (publishers and subscriptions that other
  rmw_zenoh nodes see in ``ros2 topic list`` and exchange data with).

docs/ROS2.md says what was verified against which software.
"""
