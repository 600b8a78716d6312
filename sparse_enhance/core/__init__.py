"""Depth-driven flow front-end: IMU ego-motion, registered sweeps, projection, flow, warping.

Pure numpy/OpenCV; never imports rclpy, ROS message packages or rosbags.
"""
