# sr Ours-M fine-tuned on samples whose LiDAR blocks spread depth (SR's default):
# 2000 steps from the shipped weights (docs/results.md, "Blocks that spread depth instead of flow"):
#   sparse-enhance train --config config/train/sr_ours_m_spread_depth.yaml
task: sr
variant: ours_m
# Synthetic training drives (seeds 101-104). Evaluation uses seeds >= 1000: never train on them.
synth_seeds: [101, 102, 103, 104]
synth_frames: 24
synth_moving: 1
# Real KITTI frames of drive 0052 (issue 9): targets t = 1..9 of the sample (frames 0-9) and
# t = 1..27 of kitti_raw_more (its frames 0-27 = raw 40-67) train; frame 10 / 28 enters only as
# a temporal neighbour. Held out (validation, eval): t = 10..18 of the sample (frames 10-19)
# and t = 28..36 of kitti_raw_more (frames 28-37 = raw 68-77).
drives: [../../../shared/data/kitti_raw_sample/2011_09_26/2011_09_26_drive_0052_sync,
         ../../../shared/data/kitti_raw_more/2011_09_26/2011_09_26_drive_0052_sync]
drive_frame_ranges: [[0, 10], [0, 28]]
val_drives: [../../../shared/data/kitti_raw_sample/2011_09_26/2011_09_26_drive_0052_sync,
             ../../../shared/data/kitti_raw_more/2011_09_26/2011_09_26_drive_0052_sync]
val_drive_frames: [[10, 20], [28, 38]]
val_fraction: 0.0
# Degradation family (data/degrade.py): each training sample one of 6 downscaling kernels with
# a sub-pixel shift, 3 draws per frame; validation: every grid kernel on every held-out frame.
degradation: family
degradations_per_frame: 3
egomotion: paper
mode: centered
init_weights: sparse_enhance/weights/sr_ours_m.pt
block_spread: depth
arch_kwargs: {num_blocks: 6}
steps: 2000
batch_size: 8
crop: [48, 48]
lr: 0.0003
lr_min: 0.00001
loss: charbonnier
val_every: 250
checkpoint_every: 250
seed: 0
cache_dir: ~/.cache/sparse_enhance/train
out_dir: out/train/sr_ours_m_spread_depth
weights_out: out/train/sr_ours_m_spread_depth.pt
