"""Datasets: KITTI raw reader, synthetic drives with ground truth, degradations. No ROS."""
