"""Enhancement networks (SR, deblurring, denoising) and their baselines. No ROS."""
