"""Physical robots over ROS: adapters that join a session's robot channel (``/robot/{key}``,
:mod:`atpomdp.web.robot`) and speak it on a ROS graph.

- :mod:`atpomdp.robot.channel`: the robot channel's client (attach, reconnect, report speech).
- :mod:`atpomdp.robot.ros2`: a ROS 2 node on std_msgs topics (``pip install 'atpomdp[ros]'``).
- :mod:`atpomdp.robot.ros1`: the original system's ROS 1 graph (``nao_tutoring_behaviors``),
  run by Debian's ROS 1 packages under the system Python (:mod:`atpomdp.robot.ros1_node`).

This package depends on the web protocol; nothing in the web app depends on it.
"""
