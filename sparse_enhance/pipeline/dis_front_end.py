"""The DIS-flow baseline as a front-end of the Enhancer: image flow instead of depth flow.

Weights of the ``dis`` variant were trained on OpenCV DIS optical flow (medium preset) between
frame t and each temporal frame, backward warps, a mask where the flow lands inside frame k and
the mask as the confidence (``data.training.dis_warp``, which the variant's samples and
``eval``'s DIS-flow row use too). :class:`DisFrontEnd` gives the Enhancer exactly those
inputs, so that the node and ``process`` run such weights as they were trained, not on depth
warps, and the DIS-flow variant can be compared with Ours-M through the node. It ignores the
IMU and the LiDAR (the Enhancer still waits for them, as for every network). DIS medium costs
~60-100 ms of CPU a frame pair on a 2-core machine: a baseline for offline comparison, not the
10 Hz path.
"""

import time
from typing import Any, Collection, Sequence

import numpy as np

from sparse_enhance.core.frontend import FlowResult, FrameFlows
from sparse_enhance.core.warp import flow_to_map
from sparse_enhance.data.training import dis_warp


class DisFrontEnd:
    """A FrontEnd (pipeline.enhancer) whose flows are DIS optical flow between the images.

    Args:
        config: The EnhancerConfig (its block size and sweeps are kept, unused).
        camera: The CameraModel (unused: the flow needs no geometry).
    """

    velocity_in_use = 'none'

    def __init__(self, config: Any, camera: Any) -> None:
        self.block_size, self.num_sweeps = config.block_size, config.num_sweeps
        self.last_timings_ms: dict[str, float] = {}

    def add_imu(self, stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray,
                orientation_xyzw: 'np.ndarray | None' = None) -> None:
        """Ignore an IMU sample (the image flow needs none)."""

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Ignore a velocity."""

    def add_sweep(self, stamp_ns: int, points_lidar: np.ndarray, *,
                  register: bool = True) -> int:
        """Ignore a sweep; returns its point count."""
        return len(points_lidar)

    def velocity_status(self) -> dict[str, Any]:
        """Return that no velocity is used (image flow)."""
        return {'velocity_source': 'none (DIS image flow)', 'odometry': ''}

    def process(self, stamp_t_ns: int, image_t: 'np.ndarray | None',
                neighbours: Sequence[tuple[int, 'np.ndarray | None']], *,
                sample_maps: Collection[int] = ()) -> FrameFlows:
        """Return the DIS flow of frame t towards each temporal frame and its warp.

        As the DIS-variant training samples have them: ``warped`` 0 where the flow leaves
        frame k, the confidence the mask; ``sample_maps``: the neighbours whose sampling map
        (``flow_to_map`` of the flow) to return too.

        Raises:
            ValueError: Without the images (the image flow needs frame t and each frame k).
        """
        if image_t is None or any(image is None for _, image in neighbours):
            raise ValueError('the DIS front-end needs frame t and every temporal frame')
        start = time.perf_counter()
        height, width = image_t.shape[:2]
        results = []
        for k, (stamp_k, image_k) in enumerate(neighbours):
            flow, warped, mask = dis_warp(image_t, image_k)
            results.append(FlowResult(int(stamp_k), flow, mask, mask.astype(np.float32),
                                      np.zeros((height, width), np.float32), np.eye(4),
                                      warped, flow_to_map(flow) if k in sample_maps else None))
        self.last_timings_ms = {'dis_flow': (time.perf_counter() - start) * 1e3}
        return FrameFlows(int(stamp_t_ns), results, None, 0, ())
