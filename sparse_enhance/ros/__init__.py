"""The ROS 2 side: the node, message conversion, QoS, transport profiles, bags, the player.

With ``tools/``, the only place that imports rclpy, ``*_msgs`` or rosbags
(test/test_layering.py checks it).
"""
