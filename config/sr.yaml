# enhance_node parameters for the sr task:
#   ros2 run sparse_enhance enhance_node --ros-args --params-file config/sr.yaml \
#     -p calibration:=/path/to/kitti/2011_09_26 -r image:=/kitti/camera_color_left/image_sr_input ...
# Every parameter, its range and its meaning: sparse_enhance/pipeline/enhancer.py (EnhancerConfig) and
# sparse_enhance/ros/node.py (NodeConfig). block_size and num_sweeps can be changed live
# (ros2 param set /enhance_node block_size 5).
# weights and calibration are not set here: an entry for enhance_node in a params file
# beats a -p override given before --params-file (the ROS rule), so pass them with -p:
#   -p weights:=my_sr.pt (default: the shipped weights/sr_ours_m.pt; untrained net
#   if absent), -p calibration:=DIR_OR_YAML (default kitti:2011_09_26).
# Likewise each entry below: to change one per run, give -p after --params-file. The
# node logs the weights file it loaded.
enhance_node:
  ros__parameters:
    task: sr
    block_size: 3          # odd, 1..15 (paper: 3 for sr, 7 for deblur / denoise)
    block_spread: depth  # depth: each pixel of a block its own Eq. 1 | flow: the paper's
    num_sweeps: 5          # 1..10 LiDAR sweeps registered into frame t
    mode: centered         # centered (t-1, t+1; one frame of latency) | causal (t-1, t-2);
                           # centered5 (t-1, t+1, t-2, t+2) needs 4-frame weights
    egomotion: paper       # paper (IMU integration) | velocity (measured velocity + gyro)
    velocity_source: auto  # auto: LiDAR odometry until a velocity / odometry topic speaks |
                           # topic | lidar
    velocity_model: nonholonomic  # KITTI: forward speed only (its OXTS velocity has a steady
                                  # 1.1 deg sideslip); measured: use the velocity as given
    odometry_process: true # LiDAR odometry in a process of its own, beside the frames (a frame
                           # takes the registrations up to its own stamp); docs/results.md
    velocity_carry: true   # the newest LiDAR velocities carried to their stamps (accelerometer)
    refine: none           # rotation: photometric refinement of each frame pair's rotation; on
                           # the aliased 4x-down input it does not help the flow (flow-eval
                           # --degrade sr) nor the output (docs/results.md)
    sync_tolerance: 0.05   # s, frame <-> LiDAR sweep stamp match
    sensor_wait: 0.3       # s past a frame before it goes without missing IMU / LiDAR data
    stale_after: 0.5       # s: older IMU / LiDAR data counts as missing (single-frame fallback)
    device: cpu            # cpu | cuda (falls back to cpu with a warning)
    runtime: openvino_bf16 # eager | jit | openvino | openvino_bf16 (OpenVINO CPU, from the torch net
                           # per frame size; bf16: bfloat16 arithmetic where the CPU has it, outputs
                           # within a few 8-bit levels, ~0.6-0.8x jit's CPU time; docs/results.md)
    debug: false           # also publish debug/depth and debug/flow
    image_qos: sensor_data # sensor_data | reliable | best_effort
    network_thread: false  # sr: off (its 25 ms network waited on the interpreter lock behind the
                           # LiDAR registration: 86.5 % -> 93.7 % of the frames off; docs/results.md)
    queue_size: 2          # frames waiting; the oldest is dropped beyond it (counted)
    lookahead_timeout: 0.5 # s, shortest wait of a frame for t+1 / data on a live stream
    lookahead_factor: 2.0  # wait = max(lookahead_timeout, factor x frame interval); 0: fixed
    lookahead_max: 5.0     # s, longest wait for t+1
    diagnostics_period: 1.0
