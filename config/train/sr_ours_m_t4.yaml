# sr: Ours-M (depth flow from 5 LiDAR sweeps) with 4 temporal frames, t-1, t+1, t-2, t+2, for
# the centered5 mode. Tried and not shipped: its validation stayed flat (25.41-25.45 dB over
# 1000 steps; docs/results.md, fourteenth session), so it writes into out/train only. Were it
# shipped as weights/sr_ours_m_t4.pt, the node would pick it for mode:=centered5. The 2-frame
# weights of the default centered and the causal mode: config/train/sr_ours_m.yaml.
# sparse-enhance train --config config/train/sr_ours_m_t4.yaml [--resume] [--device cuda]
# Schema and GPU / multi-GPU notes: sparse_enhance/tools/train.py (TrainConfig).
task: sr
variant: ours_m
# Synthetic training drives (seeds 101-104). Evaluation uses seeds >= 1000: never train on them.
synth_seeds: [101, 102, 103, 104]
synth_frames: 24
synth_moving: 1
# Real KITTI frames of drive 0052 (issue 9): targets t = 2..8 of the sample (frames 0-10 with
# their t +- 2) and t = 2..26 of kitti_raw_more (its frames 0-28 = raw 40-68) train; frame 10 /
# 28 enters only as a temporal neighbour. Held out (validation, eval): t = 10..17 of the sample
# (frames 10-19; 8 and 9 enter as temporal frames only) and t = 28..35 of kitti_raw_more (frames
# 28-37 = raw 68-77; 26, 27 as temporal frames only).
drives: [../../../shared/data/kitti_raw_sample/2011_09_26/2011_09_26_drive_0052_sync,
         ../../../shared/data/kitti_raw_more/2011_09_26/2011_09_26_drive_0052_sync]
drive_frame_ranges: [[0, 9], [0, 27]]
val_drives: [../../../shared/data/kitti_raw_sample/2011_09_26/2011_09_26_drive_0052_sync,
             ../../../shared/data/kitti_raw_more/2011_09_26/2011_09_26_drive_0052_sync]
val_drive_frames: [[10, 20], [28, 38]]
val_fraction: 0.0
# Degradation family (data/degrade.py): each training sample one of 6 downscaling kernels with
# a sub-pixel shift, 3 draws per frame; validation: every grid kernel on every held-out frame.
degradation: family
degradations_per_frame: 3
egomotion: paper
mode: centered5
# From the 2-frame Ours-M weights: every tensor has the same shape with 4 temporal frames (the
# temporal convolution and the projection cell are shared over the frames), so it starts as the
# 2-frame network run over 4 frames and learns the far pair.
init_weights: sparse_enhance/weights/sr_ours_m.pt
arch_kwargs: {num_blocks: 6, num_temporal: 4}
steps: 3000
batch_size: 8
crop: [48, 48]
lr: 0.0003
lr_min: 0.00001
loss: charbonnier
missing_frames: 0.2
val_every: 250
checkpoint_every: 250
seed: 0
cache_dir: ~/.cache/sparse_enhance/train
out_dir: out/train/sr_ours_m_t4
weights_out: out/train/sr_ours_m_t4/sr_ours_m_t4.pt
