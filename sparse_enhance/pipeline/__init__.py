"""The ROS-free pipeline the node and the offline tools share.

``enhancer`` (the :class:`Enhancer` that composes the front-end and the network) with its
``enhancer_config``, ``calibration`` (the camera model), ``networks`` (loading the networks),
``results`` (the per-frame result) and ``visualize`` (debug views); ``timesync`` (stamp
buffers, synchronisation) and ``monitor`` (run-time monitors: stamp gaps, stage medians,
warning throttle). Never imports rclpy, ROS message packages or rosbags; core, nets and data
never import it (the task list, limits and the one field validator they share are the
top-level ``sparse_enhance.config``, beside ``errors`` and ``metrics``).
"""
