"""The ROS-free pipeline the node and the offline tools share.

``config`` (task list, limits, the one field validator), ``enhancer`` (the :class:`Enhancer`
that composes the front-end and the network), ``timesync`` (stamp buffers, synchronisation) and
``monitor`` (run-time monitors: stamp gaps, stage medians, warning throttle). Never imports
rclpy, ROS message packages or rosbags. Kept import-free: core, nets and data import
``pipeline.config``, so this file must not pull in ``enhancer`` (which imports them).
"""
