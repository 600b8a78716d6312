"""Enhancement networks (SR, deblurring, denoising) and their baselines. No ROS.

Input contract, shared by the ROS node, ``sparse-enhance eval`` and ``sparse-enhance train``
(every network takes the same keyword arguments and ignores those its method does not use; all
of them build these tensors with ``nets.inputs``, confidence in steps of 1/255 and depth from
float16, as the training samples store them)::

    current:    (B, 3, h, w) float32 in [0, 1]  degraded current frame t
                                                (SR: the LR frame, h=93, w=310 for KITTI)
    warped:     (B, T, 3, h, w)  temporal frames backward-warped onto frame t with the flow
                                 (T = 2: frames t-1, t+1, or t-2, t-1 in causal mode)
    unwarped:   (B, T, 3, h, w)  the same temporal frames, not warped
    mask:       (B, T, 1, h, w)  validity of the warp (1 where a flow exists, else 0)
    confidence: (B, T, 1, h, w)  flow confidence in [0, 1]
    depth:      (B, 1, h, w)     sparse projected depth of frame t (VEFusion only),
                                 metres / 80, 0 where no point projects
    -> output   (B, 3, H, W) in [0, 1] (clamped in eval mode);
                SR: H = 4h, W = 4w; deblur / denoise: H = h, W = w (any size: inputs are
                reflect-padded to the unshuffle factor inside and the output cropped back).

Methods (``VARIANTS``): 'ours_m' / 'ours_s' (depth flow from 5 / 1 LiDAR sweeps; same
architecture), 'dis' (same architecture fed OpenCV DIS flow), 'vefusion' (sparse depth
concatenated with the frames, no flow), 'single' (current frame only). Every network is
residual with a zero-initialised last layer: untrained, it returns the current frame (deblur,
denoise) or its bicubic 4x upscale (SR).
"""

from sparse_enhance.config import DEFAULT_BLOCK_SIZE
from sparse_enhance.nets.blocks import EnhancementNet
from sparse_enhance.nets.input_modes import INPUT_MODES, VARIANTS
from sparse_enhance.nets.registry import (ARCHS, build_arch, build_net, count_parameters,
                                          DEFAULT_NUM_SWEEPS, TASK_ARCH, TASKS)
from sparse_enhance.nets.weights import load_weights, save_weights, weights_path

__all__ = ['ARCHS', 'DEFAULT_BLOCK_SIZE', 'DEFAULT_NUM_SWEEPS', 'EnhancementNet', 'INPUT_MODES',
           'TASK_ARCH', 'TASKS', 'VARIANTS', 'build_arch', 'build_net', 'count_parameters',
           'load_weights', 'save_weights', 'weights_path']
