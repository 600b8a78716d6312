# denoise: Ours-S (depth flow from 1 LiDAR sweep).
# sparse-enhance train --config config/train/denoise_ours_s.yaml [--resume] [--device cuda]
# Schema and GPU / multi-GPU notes: sparse_enhance/tools/train.py (TrainConfig).
task: denoise
variant: ours_s
# Synthetic training drives (seeds 101-104). Evaluation uses seeds >= 1000: never train on them.
synth_seeds: [101, 102, 103, 104]
synth_frames: 24
synth_moving: 1
# The real KITTI sample beside the repository: frames 0-9 train, frames 10-19 are left for eval.
drives: [../../../shared/data/kitti_raw_sample/2011_09_26/2011_09_26_drive_0052_sync]
drive_frames: [0, 10]
val_fraction: 0.15
egomotion: paper
mode: centered
# Pixels without a LiDAR block get a flow from the propagated depth (core/fill.py; 'rotation':
# infinitely far above the LiDAR band), confidence <= 0.5; the blend follows the confidence.
fill: rotation
fill_confidence: 0.5
arch_kwargs: {blend_gate: confidence}
steps: 800
batch_size: 8
crop: [96, 96]
lr: 0.001
lr_min: 0.00001
loss: charbonnier
val_every: 250
checkpoint_every: 250
seed: 0
cache_dir: ~/.cache/sparse_enhance/train
out_dir: out/train/denoise_ours_s
weights_out: sparse_enhance/weights/denoise_ours_s.pt
