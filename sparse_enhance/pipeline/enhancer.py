"""The composing class shared by the ROS node, ``sparse-enhance process`` and the demo.

:class:`Enhancer` takes sensor data in arrival order (frames, LiDAR sweeps, IMU samples,
velocities, all keyed by header stamp), decides when a frame can be enhanced, and returns the
enhanced frame with its statistics. Per frame t it picks the temporal frames of the mode
(``config.MODE_OFFSETS``; ``centered``: t-1 and t+1, as the paper, one frame of latency;
``causal``: t-1 and t-2; ``centered5``: t-1, t+1, t-2 and t+2, two frames of latency), asks
the depth flow front-end (:class:`FrontEnd`) for each one's flow and backward warp onto frame
t, fills the pixels no LiDAR block covers (core/fill.py, where the weights trained so),
assembles the network's input tensors (sparse_enhance/nets/inputs.py, quantised as the training
samples are) and runs the network. Without usable IMU or LiDAR data (missing, stale, or an
EgoMotionError) or without any temporal frame, the frame is enhanced single-frame, with a
throttled warning saying why: by the single-frame network loaded beside the task network (the
shipped ``<task>_single.pt``, or ``fallback_weights``), so such a frame is never worse than
single-frame enhancement; without one (a user ``weights`` file and no ``fallback_weights``) by
the task network with frame t in every temporal slot and a zero mask.

No ROS imports; the network and the front-end are injected (the real ones are the default).
"""

import collections
from concurrent.futures import ThreadPoolExecutor
import dataclasses
from dataclasses import dataclass
import functools
import logging
import time
from typing import (Any, Callable, Collection, Protocol, runtime_checkable, Sequence,
                    TYPE_CHECKING)

import numpy as np

from sparse_enhance.config import MAX_SWEEPS, MODE_OFFSETS
from sparse_enhance.errors import ConfigError, EgoMotionError
from sparse_enhance.pipeline.calibration import CameraModel
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig, UPSCALE
from sparse_enhance.pipeline.monitor import Throttle
from sparse_enhance.pipeline.networks import (load_fallback_network, load_network, network_name,
                                              select_device, temporal_slots)
from sparse_enhance.pipeline.results import (Enhanced, FALLBACK_EGOMOTION, FALLBACK_NO_FRAMES,
                                             FALLBACK_NO_IMU, FALLBACK_NO_LIDAR, FALLBACK_NONE)
from sparse_enhance.pipeline.timesync import (ADDED, HELD, IntervalEstimator, lookahead_wait_s,
                                              RESET, STALE, TimeSync)

if TYPE_CHECKING:
    from sparse_enhance.core.epipolar import SearchedFill
    from sparse_enhance.core.frontend import FlowResult, FrameFlows

_LOG = logging.getLogger(__name__)

_NS = 1_000_000_000
#: Most points kept of one LiDAR sweep (an Ouster OS-128 gives 262144); a larger sweep is
#: thinned with a stride, so one huge cloud cannot stall the frames behind it.
MAX_SWEEP_POINTS = 300_000
#: IMU and velocity samples up to this much older than their stream's latest are taken in
#: stamp order (a driver or DDS that delivers a few samples out of order), not as a jump back.
REORDER_NS = 50_000_000


@runtime_checkable
class FrontEnd(Protocol):
    """What the Enhancer drives: the depth flow front-end (core.frontend.FlowFrontEnd).

    One protocol for the real front-end and the test fakes. ``block_size`` and ``num_sweeps``
    are settable (live changes); ``velocity_in_use`` is ``'lidar'`` while LiDAR odometry gives
    the ego-motion's velocity; ``last_timings_ms`` holds the stages of the last
    :meth:`process` call (``{}`` before one).
    """

    block_size: int
    num_sweeps: int
    velocity_in_use: str
    last_timings_ms: dict[str, float]

    def add_imu(self, stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray,
                orientation_xyzw: 'np.ndarray | None' = None) -> None:
        """Add one IMU sample (IMU frame)."""

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Add one linear velocity (IMU frame, m/s)."""

    def add_sweep(self, stamp_ns: int, points_lidar: np.ndarray, *,
                  register: bool = True) -> int:
        """Add one LiDAR sweep (N x 3, LiDAR frame); ``register=False`` skips its odometry."""

    def process(self, stamp_t_ns: int, image_t: 'np.ndarray | None',
                neighbours: Sequence[tuple[int, 'np.ndarray | None']], *,
                sample_maps: Collection[int] = ()) -> 'FrameFlows':
        """Return the flows of frame t towards each temporal frame, and their warps.

        One ``FlowResult`` per ``(stamp_k, image_k)``, in that order, with ``warped`` set
        where an image is given and ``sample_map`` (the warp's whole-image sampling map)
        for the indices in ``sample_maps``; EgoMotionError is raised without ego-motion to a
        frame k.
        """

    def velocity_status(self) -> dict[str, Any]:
        """Return where the velocity comes from (``'odometry'``: the last registration's)."""


@dataclass
class _Frame:
    stamp_ns: int
    image: np.ndarray
    meta: Any
    arrived: float
    busy_at_arrival: float = 0.0


@dataclass(frozen=True)
class _Job:
    """A frame prepared for its network (Enhancer._prepare)."""

    frame: _Frame
    temporal: list[_Frame]
    fallback: str
    reason: str
    network: str
    run_net: Any
    quantized: Any                      # nets.inputs.NetworkInputs
    coverage: float
    depth: 'np.ndarray | None'
    first_flow: 'np.ndarray | None'
    timings: dict[str, float]
    prepare_ms: float
    feedback: '_Feedback | None' = None
    generation: int = 0


@dataclass(frozen=True)
class _Feedback:
    """What the recursive feedback of one frame needs (core/feedback.py), its own arrays."""

    previous_stamp_ns: int    # frame t-1: the output it blends in must be of this frame
    sample_map: np.ndarray    # (H, W, 2) float32 where frame t's pixels are seen in t-1
    valid: np.ndarray         # (H, W) bool: the pixels with a flow to t-1 (LiDAR or fill)
    gain: float
    clamp: int


@dataclass
class _Slots:
    """The network's temporal inputs of one frame, slot by slot (slots x H x W [x 3])."""

    warped: np.ndarray
    unwarped: np.ndarray
    mask: np.ndarray
    confidence: np.ndarray
    first_flow: 'np.ndarray | None' = None   # the flow to the first temporal frame (debug)
    fill_s: float = 0.0                      # seconds spent in core.fill
    fill_dense: 'np.ndarray | None' = None   # frame t's coarse inverse depth of the fill
    searched: 'SearchedFill | None' = None   # its epipolar search (core/epipolar.py)
    feedback: '_Feedback | None' = None      # the slot of t-1's, with feedback on

    @classmethod
    def of_frame(cls, current: np.ndarray, slots: int) -> '_Slots':
        """Return frame t in every slot, mask and confidence 0 (a missing frame's slot)."""
        height, width = current.shape[:2]
        warped = np.repeat(current[None], slots, axis=0)
        return cls(warped, warped.copy(), np.zeros((slots, height, width), np.float32),
                   np.zeros((slots, height, width), np.float32))

    def quantized(self, current: np.ndarray, depth: 'np.ndarray | None',
                  prior: 'np.ndarray | None' = None) -> Any:
        """Return the network inputs of frame t and these slots, quantised.

        As the training samples store them (nets/inputs.py): the net sees what it learnt on;
        ``prior``: frame t's ``nets.inputs.frame_prior`` (the deblur task's), or None.
        """
        from sparse_enhance.nets.inputs import quantize_inputs
        return quantize_inputs(current, self.warped, self.unwarped, self.mask,
                               self.confidence, depth, prior=prior)


#: Frame period of the warm-up scene, ns.
_WARM_PERIOD_NS = 100_000_000


def _warm_up_scene(T_cam_lidar: np.ndarray
                   ) -> tuple[list[int], list[tuple[int, np.ndarray]]]:
    """IMU stamps (100 Hz over 0.4 s) and three sweeps (0.1, 0.2, 0.3 s) of a wall ahead.

    Returns:
        The IMU sample stamps in ns (at rest but for gravity) and ``(stamp_ns, points)``
        sweeps, (N, 3) float32 points in the LiDAR frame.
    """
    rng = np.random.default_rng(0)
    # A wall 15 m in front of the camera, spread over the view: camera frame -> LiDAR frame.
    wall_cam = np.c_[rng.uniform(-8.0, 8.0, 4000), rng.uniform(-2.0, 2.0, 4000),
                     np.full(4000, 15.0)]
    T_lidar_cam = np.linalg.inv(T_cam_lidar)
    wall_lidar = (wall_cam @ T_lidar_cam[:3, :3].T + T_lidar_cam[:3, 3]).astype(np.float32)
    imu_stamps = [i * _WARM_PERIOD_NS // 10 for i in range(41)]
    return imu_stamps, [(k * _WARM_PERIOD_NS, wall_lidar) for k in (1, 2, 3)]


def default_front_end(config: EnhancerConfig, camera: CameraModel, *,
                      sparse_depth: bool = True, dense_flow: bool = True) -> FrontEnd:
    """Build core's FlowFrontEnd for a config and camera.

    Args:
        config: Enhancer config (num_sweeps, block_size, mode, egomotion are used).
        camera: Input camera geometry.
        sparse_depth: Also project frame t's nearest-point depth image (what VEFusion's
            network and debug/depth read; ~4 ms of CPU a KITTI frame otherwise spent).
        dense_flow: Also write each temporal frame's dense flow (what debug/flow reads; the
            networks read the warps).

    Returns:
        The front-end.
    """
    from sparse_enhance.core import frontend
    fe_config = frontend.FrontEndConfig(num_sweeps=config.num_sweeps,
                                        block_size=config.block_size, mode=config.mode,
                                        egomotion=config.egomotion,
                                        velocity_source=config.velocity_source,
                                        velocity_model=config.velocity_model,
                                        odometry_process=config.odometry_process,
                                        velocity_carry=config.velocity_carry,
                                        refine=config.refine,
                                        block_spread=config.block_spread,
                                        sparse_depth=sparse_depth,
                                        dense_flow=dense_flow)
    return frontend.FlowFrontEnd(fe_config, camera.K, camera.size, camera.T_cam_lidar,
                                 camera.T_cam_imu)


def refine_mismatch(weights_config: dict, refine: str, name: str) -> str:
    """Return a warning when depth-flow weights were trained with another refinement.

    Args:
        weights_config: The ``config`` entry of the weights' metadata (the training config).
        refine: The run's ``EnhancerConfig.refine``.
        name: The weights' name, for the message.

    Returns:
        The warning, or '' (they match, or the weights do not read the depth flow).
    """
    from sparse_enhance.data.training import DEPTH_FLOW_VARIANTS, refine_setting
    if weights_config.get('variant') not in DEPTH_FLOW_VARIANTS:
        return ''
    trained = refine_setting(weights_config)
    if trained == refine:
        return ''
    return (f'{name} was trained on flows with refine: {trained}, this run has refine: '
            f'{refine}; set refine:={trained} to feed it what it was trained on')


def check_slots(net: Any, mode: str, name: str) -> None:
    """Raise ConfigError when a temporal network has another number of slots than the mode.

    Args:
        net: The task network (``num_temporal`` slots; single-frame networks take any mode).
        mode: The run's ``EnhancerConfig.mode``.
        name: The weights' name, for the message.
    """
    if getattr(net, 'inputs', 'flow') == 'none':
        return
    wanted, slots = len(MODE_OFFSETS[mode]), temporal_slots(net)
    if slots != wanted:
        modes = [m for m, offsets in MODE_OFFSETS.items() if len(offsets) == slots]
        raise ConfigError(f'mode {mode} feeds {wanted} temporal frames but {name} takes {slots} '
                          f'(modes {", ".join(modes) or "none"}): set mode to one of those or '
                          'give weights trained for this mode')


def mode_mismatch(metadata: dict, mode: str, name: str) -> str:
    """Return a warning when temporal weights were trained in another mode, else ''."""
    from sparse_enhance.nets.input_modes import VARIANTS
    trained = metadata.get('mode')
    if VARIANTS.get(metadata.get('variant'), 'none') == 'none' or not trained or trained == mode:
        return ''
    return (f'{name} was trained in mode {trained}, this run has mode {mode}: its temporal '
            f'slots see other frames than in training (frame offsets '
            f'{MODE_OFFSETS.get(trained)} there, {MODE_OFFSETS[mode]} here)')


class Enhancer:
    """Buffers sensor data by stamp, schedules frames and enhances them.

    Args:
        config: The pipeline configuration.
        camera: Geometry of the calibrated camera; images of a downscaled size (the SR input)
            are handled with :meth:`CameraModel.for_image_size`.
        net: A network following the input contract; default loaded from ``config``.
        fallback_net: The single-frame network of the frames without temporal data; default
            :func:`load_fallback_network` when ``net`` is loaded from the config or
            ``fallback_weights`` is set, else none (``net`` runs those frames).
        front_end_factory: Builds the flow front-end (a :class:`FrontEnd`) from (config,
            camera); default :func:`default_front_end`. Called again after a reset or a live
            config change.
        max_pending: Frames waiting for data beyond this: the oldest is enhanced at once.
        warn: Throttled warnings go here (default this module's logger).
        clock: Monotonic clock in seconds for the wall-clock timeouts and timings.
        network_thread: Run the networks on a thread of their own: :meth:`poll` prepares a
            due frame (front-end, temporal slots) and hands it over, and returns the frames
            whose network has finished, so the caller prepares frame t+1 (and takes in
            sensor data) while frame t's network runs (OpenVINO and the front-end's kernels
            release the interpreter lock). At most one frame is in the network at a time;
            :meth:`flush` (and ``poll(force=True)``) wait for it. Default off: every frame
            :meth:`poll` enhances is returned by that call.
        on_network_done: Called on the network thread when a frame's network has finished
            (a caller waiting for input can wake up and :meth:`poll` it).
    """

    def __init__(self, config: EnhancerConfig, camera: CameraModel, *, net: Any = None,
                 fallback_net: Any = None,
                 front_end_factory: 'Callable[[EnhancerConfig, CameraModel], FrontEnd] | None'
                 = None, max_pending: int = 3,
                 warn: 'Callable[[str], None] | None' = None,
                 clock: Callable[[], float] = time.monotonic,
                 network_thread: bool = False,
                 on_network_done: 'Callable[[], None] | None' = None) -> None:
        self.config = config.validate()
        self._calibrated = camera
        self.camera: 'CameraModel | None' = None
        self.device = select_device(config.device)
        self.fallback_metadata: dict[str, Any] = {}
        if fallback_net is None and (net is None or config.fallback_weights):
            fallback_net, self.fallback_metadata = load_fallback_network(config)
        if net is None:
            net, self.weights_metadata = load_network(config)
        else:
            self.weights_metadata = {}
        self.net = net.to(self.device).eval()
        self._run_net = self._runtime(self.net)
        self.input_mode = getattr(self.net, 'inputs', 'flow')
        self.num_temporal = temporal_slots(self.net)
        self.network_name = network_name(self.net, self.weights_metadata)
        #: The single-frame network of the fallback frames (None: the task network runs them).
        self.fallback_net = (None if fallback_net is None
                             else fallback_net.to(self.device).eval())
        self._run_fallback = None if fallback_net is None else self._runtime(self.fallback_net)
        self.fallback_network_name = (self.network_name if fallback_net is None else
                                      network_name(self.fallback_net, self.fallback_metadata))
        from sparse_enhance.data.training import fill_settings
        # The depth-flow fill the weights were trained with (core.fill; none for older ones).
        self.fill = fill_settings(self.weights_metadata.get('config') or {})
        if front_end_factory is None and self.weights_metadata.get('variant') == 'dis':
            # DIS-flow weights run on the image flow they were trained on, not on depth warps.
            from sparse_enhance.pipeline.dis_front_end import DisFrontEnd
            front_end_factory = DisFrontEnd
            _LOG.info('%s: DIS-flow weights, the flows are OpenCV DIS optical flow between '
                      'the frames (pipeline/dis_front_end.py)', self.network_name)
        # The sparse depth only where it is read: a 'depth' network (VEFusion) or debug/depth;
        # the dense flow only for debug/flow (the feedback asks for one sampling map instead).
        self._factory = front_end_factory or functools.partial(
            default_front_end, sparse_depth=self.input_mode == 'depth' or config.debug,
            dense_flow=config.debug)
        self._clock = clock
        self._warn = warn if warn is not None else _LOG.warning
        self._throttle = Throttle(5.0, log=self._warn, clock=clock)
        check_slots(self.net, config.mode, self.network_name)
        for mismatch in (refine_mismatch(self.weights_metadata.get('config') or {},
                                         config.refine, self.network_name),
                         mode_mismatch(self.weights_metadata, config.mode, self.network_name)):
            if mismatch:
                self._warn(mismatch)
        self.max_pending = max_pending
        self._front: 'FrontEnd | None' = None
        self._pending_config: 'EnhancerConfig | None' = None
        # Frames: those pending, frame t and its temporal frames. Sweeps, those a rebuilt
        # front-end is replayed: the most merged, frame t+1's (centered) and one arriving.
        capacities = {'frames': max_pending + 1 + len(MODE_OFFSETS[config.mode]),
                      'points': MAX_SWEEPS + 2, 'imu': 4000, 'velocity': 4000}
        self.sync = TimeSync(capacities, warn=self._warn, clock=clock,
                             on_reset=self._on_reset, before_reset=self._before_reset,
                             on_discard=self._on_discard,
                             reorder_ns={'imu': REORDER_NS, 'velocity': REORDER_NS})
        self._pending: list[int] = []
        self._forced: set[int] = set()
        self._new_size: 'tuple[int, int] | None' = None
        self._ready: list[Enhanced] = []
        self._watermark: 'int | None' = None
        self._last_fallback: 'str | None' = None
        self.counters = {'frames_in': 0, 'frames_out': 0, 'dropped': 0, 'fallback_frames': 0,
                         'resets': 0, 'missing_neighbour_frames': 0, 'far_frames_dropped': 0,
                         'feedback_frames': 0}
        # The recursive feedback: the last output (stamp, generation, image), touched only in
        # _complete (the caller's thread, frame order); a reset starts a new generation.
        self._feedback_last: 'tuple[int, int, np.ndarray] | None' = None
        self._generation = 0
        #: The last frame's noise estimate (grey levels) and the feedback gain it gave.
        self.feedback_state: dict[str, float] = {}
        #: The last frame's epipolar search of the fill: shares of cells taken, pixels refilled.
        self.fill_state: dict[str, float] = {}
        # The frame interval, from the header stamps and from the arrival times (a bag played
        # slower than recorded spaces arrivals wider than stamps; a backlog, the other way).
        self._stamp_intervals = IntervalEstimator()
        self._arrival_intervals = IntervalEstimator()
        self._busy_s = 0.0  # seconds spent enhancing, in all
        # The network thread (network_thread=True): frames handed to it, oldest first, as
        # (job, future, ms the caller was busy with it).
        self._network_pool = (ThreadPoolExecutor(1, thread_name_prefix='network')
                              if network_thread else None)
        self._on_network_done = on_network_done
        self._inflight: collections.deque = collections.deque()

    def close(self) -> None:
        """Stop the network thread, if any, once its frame is done (idempotent).

        Frames still in it are returned by the next :meth:`poll`; after this, frames are
        enhanced in the caller's thread.
        """
        pool, self._network_pool = self._network_pool, None
        if pool is not None:
            pool.shutdown(wait=True)
        if self._front is not None and hasattr(self._front, 'close'):
            self._front.close()  # its odometry thread; it registers on arrival from now on

    def _runtime(self, net: Any) -> Any:
        from sparse_enhance.nets.runtime import OPENVINO_RUNTIMES, wrap
        runtime = self.config.runtime
        if runtime in OPENVINO_RUNTIMES and self.device != 'cpu':
            # OpenVINO's CPU plugin only: on a GPU the torch network runs eagerly.
            _LOG.warning(f'runtime {runtime} runs on the CPU only: eager on {self.device}')
            runtime = 'eager'
        return wrap(net, runtime)

    def warm_up(self, size: 'tuple[int, int] | None' = None) -> float:
        """Run the network (and the fallback network) once on a black frame.

        So the first real frame is not slow (with the jit runtime, this makes the traces).

        Args:
            size: (width, height) of the input frames; default the calibrated size, divided
                by the upscale factor for SR (the degradation convention: 1242x375 -> 310x93).

        Returns:
            Wall time of the warm-up in seconds.
        """
        if size is None:
            w, h = self._calibrated.size
            size = (w // UPSCALE[self.config.task], h // UPSCALE[self.config.task])
        w, h = size
        t0 = self._clock()
        runs = [(self._run_net, self.num_temporal)]
        if self._run_fallback is not None:
            runs.append((self._run_fallback, temporal_slots(self.fallback_net)))
        black = np.zeros((h, w, 3), np.uint8)
        from sparse_enhance.nets.inputs import frame_prior
        from sparse_enhance.nets.runtime import run_image
        prior = frame_prior(self.config.task, black)
        for run, slots in runs:
            run_image(run, _Slots.of_frame(black, slots).quantized(black, None, prior),
                      self.device)
        self._warm_front_end((w, h))
        return self._clock() - t0

    def _warm_front_end(self, size: tuple[int, int]) -> None:
        """Run a throwaway front-end once on a synthetic scene (its kernels load on first use).

        The compiled kernels (numba), the LiDAR odometry and OpenCV's first calls cost about a
        second on the first frame; paid here, a live stream's first frames are not dropped
        behind them. The front-end the frames use is built later, untouched by this one.
        """
        try:
            camera = self._calibrated.for_image_size(size)
            front = self._factory(self.config, camera)
            imu_stamps, sweeps = _warm_up_scene(camera.T_cam_lidar)
            for stamp_ns in imu_stamps:
                front.add_imu(stamp_ns, np.zeros(3), np.array([0.0, 0.0, 9.81]))
                front.add_velocity(stamp_ns, np.array([5.0, 0.0, 0.0]))
            for stamp_ns, points in sweeps:
                front.add_sweep(stamp_ns, points)
            image = np.full((size[1], size[0], 3), 128, np.uint8)
            neighbours = [_Frame(_WARM_PERIOD_NS, image, None, 0.0),
                          _Frame(3 * _WARM_PERIOD_NS, image, None, 0.0)]
            flows = front.process(2 * _WARM_PERIOD_NS, image,
                                  [(n.stamp_ns, n.image) for n in neighbours],
                                  sample_maps=[0] if self.config.feedback > 0 else [])
            self._warm_after_front_end(image, camera.K, neighbours, flows.results)
        except Exception as exc:  # noqa: B902 - a warm-up must never stop the node
            _LOG.debug(f'front-end warm-up skipped: {exc}')

    def _warm_after_front_end(self, image: np.ndarray, K: np.ndarray, neighbours: list[_Frame],
                              results: Sequence['FlowResult']) -> None:
        """Run the slots (fill and epipolar search included) and the feedback once.

        The frames' own code on one throwaway slot (frame t-1: the feedback's); the
        diagnostics state it sets is put back.
        """
        if self.input_mode != 'flow' or not results:
            return
        fill_state = self.fill_state
        inputs = _Slots.of_frame(image, 1)
        self._fill_slots(inputs, image, neighbours[:1], results[:1], K)
        self.fill_state = fill_state
        if inputs.feedback is not None:
            from sparse_enhance.core.feedback import noise_level, temporal_feedback
            noise_level(image)
            temporal_feedback(image, image, inputs.feedback.sample_map, inputs.feedback.valid,
                              inputs.feedback.gain, inputs.feedback.clamp)

    # ------------------------------------------------------------------ configuration
    def update(self, **changes: Any) -> EnhancerConfig:
        """Change live options (block_size, num_sweeps); they apply from the next frame.

        Args:
            **changes: Field -> new value; only fields marked live.

        Returns:
            The config that the next frame will use.

        Raises:
            ConfigError: A non-live field or an invalid value (nothing changes then).
        """
        live = {f.name for f in dataclasses.fields(EnhancerConfig) if f.metadata['live']}
        frozen = set(changes) - live
        if frozen:
            raise ConfigError(f'cannot change {", ".join(sorted(frozen))} while running')
        base = self._pending_config or self.config
        new = dataclasses.replace(base, **changes).validate()
        self._pending_config = new
        return new

    def _apply_pending_config(self) -> None:
        if self._pending_config is None:
            return
        if self._pending_config != self.config:
            self.config = self._pending_config
            if self._front is not None:
                self._front.block_size = self.config.block_size
                self._front.num_sweeps = self.config.num_sweeps
        self._pending_config = None

    def _before_reset(self) -> None:
        if self._pending:
            # A looping bag: enhance what waits with the data there is, rather than losing
            # those frames; the next poll() returns them.
            self._ready = self.poll(force=True)  # poll() hands back what was ready too

    def _on_discard(self, stream: str, stamp_ns: int) -> None:
        if stream == 'frames':
            self.counters['dropped'] += 1

    def _drop_front_end(self) -> None:
        front, self._front = self._front, None
        if front is not None and hasattr(front, 'close'):
            front.close()

    def _on_reset(self) -> None:
        self._generation += 1
        self._drop_front_end()
        self._pending.clear()
        self._forced.clear()
        self.counters['resets'] += 1

    def _front_end(self) -> FrontEnd:
        if self._front is None:
            front = self._factory(self.config, self.camera)
            # Replay the buffered history in stamp order so a rebuilt front-end (after a live
            # block_size / num_sweeps change) has the same sweeps and IMU as the old one.
            for stamp, sample in self.sync['imu']:
                front.add_imu(stamp, *sample)
            for stamp, linear in self.sync['velocity']:
                front.add_velocity(stamp, linear)
            for stamp, points in self.sync['points']:
                front.add_sweep(stamp, points)
            self._front = front
        return self._front

    # ------------------------------------------------------------------ input
    def _advance(self, stamp_ns: int) -> None:
        if self._watermark is None or stamp_ns > self._watermark:
            self._watermark = stamp_ns

    def _push(self, stream: str, stamp_ns: int, item: Any) -> str:
        """Buffer an item; ADDED when it is in the buffer (forward it to the front-end)."""
        status = self.sync.push(stream, stamp_ns, item)
        if status == RESET:
            self._watermark = None
            for name, stamp in self.sync.replayed:
                self._advance(stamp)
                if name == 'frames':
                    self._pending.append(stamp)
        elif status == ADDED:
            self._advance(stamp_ns)
        return status

    def add_imu(self, stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray,
                orientation_xyzw: 'np.ndarray | None' = None) -> None:
        """Add one IMU sample.

        Args:
            stamp_ns: Header stamp (int ns).
            gyro_rad_s: (3,) angular velocity in the IMU frame, rad/s.
            accel_m_s2: (3,) specific force in the IMU frame, m/s^2.
            orientation_xyzw: Optional (4,) attitude quaternion (x, y, z, w).
        """
        sample = (np.asarray(gyro_rad_s, np.float64), np.asarray(accel_m_s2, np.float64),
                  None if orientation_xyzw is None else np.asarray(orientation_xyzw))
        if self._push('imu', stamp_ns, sample) == ADDED and self._front is not None:
            self._front.add_imu(int(stamp_ns), *sample)

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Add one linear velocity of the IMU in its own frame (m/s)."""
        linear = np.asarray(linear_m_s, np.float64)
        if self._push('velocity', stamp_ns, linear) == ADDED and self._front is not None:
            self._front.add_velocity(int(stamp_ns), linear)

    def add_sweep(self, stamp_ns: int, points_lidar: np.ndarray, *,
                  register: bool = True) -> None:
        """Add one LiDAR sweep: (N, 3) float points in the LiDAR frame, metres.

        A sweep of more than MAX_SWEEP_POINTS points is thinned to at most that many (every
        k-th point), with a throttled warning. ``register=False`` skips its LiDAR-odometry
        registration (a caller that is behind: a newer sweep waits).
        """
        points = np.asarray(points_lidar, np.float32)
        if len(points) > MAX_SWEEP_POINTS:
            stride = -(-len(points) // MAX_SWEEP_POINTS)
            self._throttle('sweep_size', f'LiDAR sweep of {len(points)} points: every '
                           f'{stride}th kept (at most {MAX_SWEEP_POINTS})')
            points = points[::stride]
        if self._push('points', stamp_ns, points) == ADDED and self._front is not None:
            if register:
                self._front.add_sweep(int(stamp_ns), points)
                self._check_odometry()
            else:
                self._front.add_sweep(int(stamp_ns), points, register=False)

    def _check_odometry(self) -> None:
        status = self._front.velocity_status()['odometry']
        if status and status not in ('ok', 'first'):
            self._throttle('odometry', f'LiDAR odometry failed ({status}): no velocity from '
                           'this sweep; the ego-motion goes on with the velocities it has '
                           '(frames fall back to single-frame once none covers them)')

    def egomotion_status(self) -> dict:
        """Where the ego-motion's velocity comes from (for diagnostics).

        Returns:
            The front-end's ``velocity_status()`` (see
            :meth:`sparse_enhance.core.frontend.FlowFrontEnd.velocity_status`), or ``{}``
            before the front-end exists.
        """
        return self._front.velocity_status() if self._front is not None else {}

    def add_frame(self, stamp_ns: int, image: np.ndarray, meta: Any = None) -> None:
        """Queue one camera frame to be enhanced when its temporal frames and data are there.

        Args:
            stamp_ns: Header stamp (int ns).
            image: (h, w, 3) uint8 RGB (the degraded input).
            meta: Passed through to the Enhanced result (e.g. frame_id).

        A frame of another size than the frame before is dropped (a stray, with a throttled
        warning) unless the next frame has its size too: then the stream has changed size, the
        frames waiting are enhanced and the new size starts over without temporal frames.

        Raises:
            ConfigError: The image size matches neither the camera nor an integer downscale.
        """
        image = np.ascontiguousarray(image)
        size = (image.shape[1], image.shape[0])
        if self.camera is None or tuple(self.camera.size) != size:
            camera = self._calibrated.for_image_size(size)
            if self.camera is not None and self._new_size != size:
                self._new_size = size
                self.counters['frames_in'] += 1
                self.counters['dropped'] += 1
                self._throttle('frame_size', (
                    f'frame of {size[0]}x{size[1]} among {self.camera.size[0]}x'
                    f'{self.camera.size[1]} frames dropped (two in a row change the size)'))
                return
            if self._pending:
                self._ready = self.poll(force=True)
            self.sync['frames'].clear()
            self.camera = camera
            self._drop_front_end()
        self._new_size = None
        stamp_ns = int(stamp_ns)
        self.counters['frames_in'] += 1
        frame = _Frame(stamp_ns, image, meta, self._clock(), self._busy_s)
        status = self._push('frames', stamp_ns, frame)
        if status == STALE:
            self.counters['dropped'] += 1  # a straggler of the epoch before a reset
            return
        if status == HELD:
            return  # a stamp back: counted as dropped if no other stream confirms the jump
        if status == ADDED:
            self._stamp_intervals.add(stamp_ns / _NS)
            self._arrival_intervals.add(frame.arrived)
            self._pending.append(stamp_ns)
        # Frames waiting for data are never dropped: beyond max_pending the oldest ones stop
        # waiting and are enhanced with what there is (dropping for a compute backlog is the
        # caller's queue's job, e.g. the node's inbox).
        self._forced.update(self._pending[:max(0, len(self._pending) - self.max_pending)])

    # ------------------------------------------------------------------ scheduling
    @property
    def frame_interval_s(self) -> 'float | None':
        """The measured frame interval in seconds (None before two frames).

        The larger of the running medians of the stamp and the arrival intervals
        (timesync.IntervalEstimator), so a wait derived from it is long enough for both.
        """
        known = [i for i in (self._stamp_intervals.interval_s,
                             self._arrival_intervals.interval_s) if i is not None]
        return max(known) if known else None

    @property
    def lookahead_frames(self) -> int:
        """How many frames past frame t the mode waits for (0 causal, 1 centered, 2 centered5)."""
        return max(0, *MODE_OFFSETS[self.config.mode])

    def lookahead_wait_s(self, floor_s: float, factor: float, cap_s: float) -> float:
        """Return the wall-clock wait for a frame's last future frame from the frame interval.

        ``max(floor_s, factor x lookahead_frames x frame_interval_s)``, at most ``cap_s`` (the
        wait, too, while the interval is unknown); ``factor`` 0 gives the fixed ``floor_s``.
        See timesync.lookahead_wait_s. Pass it to :meth:`poll` as ``timeout_s``.
        """
        interval = self.frame_interval_s
        if interval is not None:
            interval *= max(1, self.lookahead_frames)
        return lookahead_wait_s(interval, floor_s, factor, cap_s)

    def _neighbours(self, stamp_ns: int) -> tuple[list['_Frame | None'], bool]:
        """Return the temporal frames of a frame, one per slot, and whether all are there.

        Slots in the order of ``config.MODE_OFFSETS``, None where the stream has none; the
        bool is False while a future one is awaited.
        """
        frames = [f for _, f in self.sync['frames']]
        stamps = [f.stamp_ns for f in frames]
        i = stamps.index(stamp_ns)
        slots, complete = [], True
        for offset in MODE_OFFSETS[self.config.mode]:
            j = i + offset
            slots.append(frames[j] if 0 <= j < len(frames) else None)
            complete = complete and (offset < 0 or j < len(frames))
        return slots, complete

    def _velocity_from_lidar(self) -> bool:
        """Whether the ego-motion's velocity comes from LiDAR odometry (now, or once built)."""
        if self._front is not None:
            return self._front.velocity_in_use == 'lidar'
        if self.config.velocity_source == 'lidar':
            return True
        return self.config.velocity_source == 'auto' and self.sync['velocity'].latest_stamp is None

    def _data_ready(self, stamp_ns: int, end_ns: int) -> bool:
        tol = int(self.config.sync_tolerance * _NS)
        imu_last = self.sync['imu'].latest_stamp
        pts_last = self.sync['points'].latest_stamp
        imu_ok = imu_last is not None and imu_last >= end_ns - tol
        pts_ok = pts_last is not None and (self.sync['points'].nearest(stamp_ns, tol) is not None
                                           or pts_last > stamp_ns + tol)
        if pts_ok and self._velocity_from_lidar():
            # The velocity comes from the sweeps: the ego-motion to the last temporal frame
            # needs the sweep there registered.
            pts_ok = pts_last >= end_ns - tol
        return imu_ok and pts_ok

    def poll(self, *, force: bool = False, timeout_s: 'float | None' = None) -> list[Enhanced]:
        """Enhance every queued frame that is due, oldest first.

        A frame is due when its temporal frames are there (centered: t+1 has arrived) and
        the IMU and LiDAR data reach its stamps, or when the newest stamp of any stream has run
        ``sensor_wait`` past it (the data is not coming).

        Args:
            force: Enhance every queued frame now (end of a bag), without missing t+1.
            timeout_s: Also enhance a frame that has waited this many wall-clock seconds (a
                live stream that stopped); None: no wall-clock timeout (offline).

        Returns:
            The enhanced frames, in stamp order.
        """
        out, self._ready = self._ready, []
        out += self._collect(wait=force)
        wait_ns = int(self.config.sensor_wait * _NS)
        while self._pending:
            stamp = self._pending[0]
            frame = self.sync['frames'].get(stamp)
            if frame is None:  # pushed out of the ring buffer by newer frames
                self._pending.pop(0)
                self.counters['dropped'] += 1
                continue
            neighbours, complete = self._neighbours(stamp)
            end = max([stamp] + [n.stamp_ns for n in neighbours if n is not None])
            timed_out = timeout_s is not None and self._waited_s(frame) >= timeout_s
            passed = self._watermark is not None and self._watermark > end + wait_ns
            if stamp in self._forced:
                timed_out = True
            if not force and not timed_out:
                if not complete:
                    break
                if not self._data_ready(stamp, end) and not passed:
                    break
            self._pending.pop(0)
            self._forced.discard(stamp)
            if any(n is None for n in neighbours):
                self.counters['missing_neighbour_frames'] += 1
                if not complete and not force:
                    self._throttle('lookahead', self._lookahead_message(frame, timeout_s))
            if self._network_pool is None:
                out.append(self._enhance(frame, neighbours))
            else:
                out += self._submit(self._prepare(frame, neighbours))
        return out + self._collect(wait=force)

    def _waited_s(self, frame: _Frame) -> float:
        # Time spent enhancing other frames is no waiting: a caller that feeds the enhancer
        # from a queue (the node's worker) could not have fed t+1 meanwhile.
        return self._clock() - frame.arrived - (self._busy_s - frame.busy_at_arrival)

    def _lookahead_message(self, frame: _Frame, timeout_s: 'float | None') -> str:
        waited = self._waited_s(frame)
        interval = self.frame_interval_s
        return (f'frame enhanced without its t+1 after waiting {waited:.2f} s '
                f'(wait {timeout_s if timeout_s is not None else 0:.2f} s, frame interval '
                f'{"unknown" if interval is None else f"{interval:.2f} s"}); '
                f'{self.counters["missing_neighbour_frames"]} frames enhanced without a '
                'neighbour so far (missing_neighbour_frames)')

    def flush(self) -> list[Enhanced]:
        """Enhance every queued frame now (end of input)."""
        return self.poll(force=True)

    # ------------------------------------------------------------------ enhancement
    def _fallback_reason(self, frame: _Frame, neighbours: list['_Frame | None']
                         ) -> tuple[str, str]:
        if self.input_mode == 'none':
            return FALLBACK_NONE, ''
        if all(n is None for n in neighbours):
            return FALLBACK_NO_FRAMES, 'no temporal frame yet'
        stamps = [frame.stamp_ns] + [n.stamp_ns for n in neighbours if n is not None]
        stale = int(self.config.stale_after * _NS)
        imu = self.sync['imu'].between(min(stamps) - stale, max(stamps) + stale)
        if (not imu or imu[0][0] > min(stamps) + stale or imu[-1][0] < max(stamps) - stale):
            return FALLBACK_NO_IMU, 'no IMU samples around the frame stamps'
        tol = int(self.config.sync_tolerance * _NS)
        if self.sync['points'].nearest(frame.stamp_ns, max(tol, 1)) is None:
            return FALLBACK_NO_LIDAR, (f'no LiDAR sweep within {self.config.sync_tolerance:g} s '
                                       'of the frame')
        return FALLBACK_NONE, ''

    def _temporal_flows(self, frame: _Frame, neighbours: list['_Frame | None']
                        ) -> tuple['FrameFlows', list['_Frame | None']]:
        """Return the flows of a frame's temporal frames and the slots they fill.

        Without ego-motion out to t-2 / t+2 (the LiDAR odometry behind, an IMU gap at the far
        end) the frames next to t, the far slots empty (``far_frames_dropped``).

        Raises:
            EgoMotionError: Not even to the frames next to t.
        """
        try:
            return self._flows(frame, neighbours), neighbours
        except EgoMotionError:
            offsets = MODE_OFFSETS[self.config.mode]
            near = [n if abs(o) == 1 else None for n, o in zip(neighbours, offsets)]
            if all(a is b for a, b in zip(near, neighbours)) or all(n is None for n in near):
                raise
            flows = self._flows(frame, near)
            self.counters['far_frames_dropped'] += 1
            return flows, near

    def _check_velocity_age(self) -> None:
        """Warn (throttled) when the LiDAR velocity a frame used is older than stale_after."""
        age_ms = getattr(self._front, 'velocity_age_ms', None)
        if age_ms is not None and age_ms > self.config.stale_after * 1e3:
            self._throttle('velocity_age', f'the LiDAR velocity is {age_ms / 1e3:.2f} s older '
                           'than the frame (the odometry is behind or failing: lidar_odometry '
                           'and lidar_velocity_age_ms in /diagnostics); the ego-motion holds '
                           'it')

    def _enhance(self, frame: _Frame, neighbours: list['_Frame | None']) -> Enhanced:
        job = self._prepare(frame, neighbours)
        image, net_ms = self._network_job(job)
        return self._complete(job, image, net_ms, job.prepare_ms + net_ms)

    def _prepare(self, frame: _Frame, neighbours: list['_Frame | None']) -> _Job:
        """Do everything of a frame before its network (the caller's thread).

        The front-end, the temporal slots and the quantised network inputs.
        """
        self._apply_pending_config()
        t0 = self._clock()
        timings: dict[str, float] = {}
        fallback, reason = self._fallback_reason(frame, neighbours)
        temporal = [n for n in neighbours if n is not None]
        flows = None
        if not fallback and self.input_mode != 'none':
            try:
                flows, neighbours = self._temporal_flows(frame, neighbours)
                temporal = [n for n in neighbours if n is not None]
                timings.update(self._front.last_timings_ms)
            except EgoMotionError as exc:
                fallback, reason = FALLBACK_EGOMOTION, str(exc)
        timings['flow'] = (self._clock() - t0) * 1e3
        t1 = self._clock()
        run_net, slots, network = self._network_for(fallback)
        inputs = _Slots.of_frame(frame.image, slots)
        if flows is not None:
            self._fill_slots(inputs, frame.image, neighbours, flows.results, self.camera.K)
        timings['warp'] = (self._clock() - t1) * 1e3
        timings['fill'] = inputs.fill_s * 1e3
        self._note_fallback(fallback, reason)
        t2 = self._clock()
        depth = flows.sparse_depth if flows is not None else None
        # Only the 'depth' networks (VEFusion) read it; the others get the zero image (one
        # full-resolution float16 conversion less a frame; debug/depth keeps the metres).
        from sparse_enhance.nets.inputs import frame_prior
        prior = frame_prior(self.config.task, frame.image)
        t3 = self._clock()
        timings['prior'] = (t3 - t2) * 1e3
        quantized = inputs.quantized(frame.image, depth if self.input_mode == 'depth' else None,
                                     prior)
        timings['quantize'] = (self._clock() - t3) * 1e3
        return _Job(frame, temporal, fallback, reason, network, run_net, quantized,
                    float(inputs.mask.mean()) if not fallback else 0.0, depth,
                    inputs.first_flow, timings, (self._clock() - t0) * 1e3,
                    inputs.feedback, self._generation)

    def _network_job(self, job: _Job) -> tuple[np.ndarray, float]:
        """Run a prepared frame's network; returns (image, ms).

        It touches nothing else of the Enhancer: it may run on the network thread.
        """
        from sparse_enhance.nets.runtime import run_image
        t0 = self._clock()
        image = run_image(job.run_net, job.quantized, self.device)
        return image, (self._clock() - t0) * 1e3

    def _feed_back(self, job: _Job, image: np.ndarray, timings: dict[str, float]
                   ) -> np.ndarray:
        """Blend the last output into this frame's (when it is frame t-1's); keep this one.

        On the caller's thread, in frame order (:meth:`_complete`): the network thread, which
        paces a loaded node, does not wait for it.
        """
        from sparse_enhance.core.feedback import noise_gain, noise_level, temporal_feedback
        last, feedback = self._feedback_last, job.feedback
        if (feedback is not None and last is not None
                and last[:2] == (feedback.previous_stamp_ns, job.generation)
                and last[2].shape == image.shape):
            t0 = self._clock()
            # The gain follows the input's noise (none at low noise, where it would blur).
            level = noise_level(job.frame.image)
            gain = feedback.gain * noise_gain(level)
            self.feedback_state = {'noise': level, 'gain': gain}
            if gain > 0:
                # In place: the network's output is this frame's own array.
                own = image.flags.c_contiguous and image.flags.writeable
                image = temporal_feedback(image, last[2], feedback.sample_map, feedback.valid,
                                          gain, feedback.clamp, out=image if own else None)
                self.counters['feedback_frames'] += 1
            timings['feedback'] = (self._clock() - t0) * 1e3
        self._feedback_last = (job.frame.stamp_ns, job.generation, image)
        return image

    def _complete(self, job: _Job, image: np.ndarray, net_ms: float, busy_ms: float
                  ) -> Enhanced:
        """Count a frame whose network has run and return its :class:`Enhanced`."""
        timings = dict(job.timings, net=net_ms)
        if self.config.feedback > 0:
            image = self._feed_back(job, image, timings)
        feedback_ms = timings.get('feedback', 0.0)
        timings['total'] = job.prepare_ms + net_ms + feedback_ms
        self._count_frame(job.fallback, busy_ms + feedback_ms)
        from sparse_enhance.data.degrade import scale_intrinsics
        frame, debug = job.frame, self.config.debug
        return Enhanced(
            stamp_ns=frame.stamp_ns, image=image,
            K=scale_intrinsics(self.camera.K, image.shape[1] / frame.image.shape[1]),
            meta=frame.meta, fallback=job.fallback, reason=job.reason, network=job.network,
            flow_coverage=job.coverage,
            neighbour_stamps=(tuple(n.stamp_ns for n in job.temporal) if not job.fallback
                              else ()),
            timings_ms=timings, depth=job.depth if debug else None,
            flow=job.first_flow if debug else None)

    # ------------------------------------------------------------------ network thread
    def _submit(self, job: _Job) -> list[Enhanced]:
        """Hand a prepared frame to the network thread; returns the frames this finished.

        At most one frame is in the network at a time: a second waits here for the first
        (so the caller prepares frame t+1 while frame t's network runs, no further ahead).
        """
        t0 = self._clock()
        done = self._collect(wait=True)
        waited_ms = (self._clock() - t0) * 1e3
        future = self._network_pool.submit(self._network_job, job)
        if self._on_network_done is not None:
            future.add_done_callback(lambda _: self._on_network_done())
        self._inflight.append((job, future, job.prepare_ms + waited_ms))
        return done

    def _collect(self, *, wait: bool) -> list[Enhanced]:
        """Return the frames whose network has finished, in order (``wait``: all of them)."""
        out = []
        while self._inflight and (wait or self._inflight[0][1].done()):
            job, future, busy_ms = self._inflight.popleft()
            t0 = self._clock()
            image, net_ms = future.result()
            busy_ms += (self._clock() - t0) * 1e3     # waited for it: busy, not waiting
            out.append(self._complete(job, image, net_ms, busy_ms))
        return out

    @property
    def frames_in_network(self) -> int:
        """Frames handed to the network thread and not yet returned by poll()."""
        return len(self._inflight)

    def _flows(self, frame: _Frame, slots: list['_Frame | None']) -> 'FrameFlows':
        """Ask the front-end for the flows (and, for flow networks, the warps) of a frame.

        ``slots``: the temporal frames in slot order (``MODE_OFFSETS``), None where empty.

        Raises:
            EgoMotionError: Without ego-motion from frame t to a temporal frame.
        """
        front = self._front_end()
        present = self._present(slots)
        temporal = [n for _, n in present]
        if self.input_mode == 'flow':
            # The feedback warps the previous output with the t-1 slot's sampling map.
            maps = [k for k, (offset, _) in enumerate(present)
                    if offset == -1 and self.config.feedback > 0]
            flows = front.process(frame.stamp_ns, frame.image,
                                  [(n.stamp_ns, n.image) for n in temporal], sample_maps=maps)
        else:
            flows = front.process(frame.stamp_ns, None, [(n.stamp_ns, None) for n in temporal])
        self._check_velocity_age()
        return flows

    def _present(self, slots: list['_Frame | None']) -> list[tuple[int, _Frame]]:
        """Return ``(offset, frame)`` of the temporal frames present, in slot order."""
        return [(o, n) for o, n in zip(MODE_OFFSETS[self.config.mode], slots) if n is not None]

    def _network_for(self, fallback: str) -> tuple[Any, int, str]:
        """Return (run, temporal slots, name) of the network that enhances a frame."""
        if fallback and self._run_fallback is not None:
            return (self._run_fallback, temporal_slots(self.fallback_net),
                    self.fallback_network_name)
        return self._run_net, self.num_temporal, self.network_name

    def _fill_slots(self, inputs: _Slots, current: np.ndarray,
                    neighbours: list['_Frame | None'], results: Sequence['FlowResult'],
                    K: np.ndarray) -> None:
        """Put each temporal frame in its slot (a missing one's keeps frame t, mask 0).

        ``K``: the intrinsics of the frames (the fill's and the search's geometry).
        """
        remaining = iter(enumerate(results))   # one per temporal frame, in order
        offsets = MODE_OFFSETS[self.config.mode]
        if self.fill['fill'] != 'none' and self.config.fill_search and self.input_mode == 'flow' \
                and results:
            self._search_fill(inputs, current, neighbours, results, K)
        for slot, n in enumerate(neighbours[:len(inputs.mask)]):
            if n is None:
                continue
            present, result = next(remaining)
            inputs.unwarped[slot] = n.image
            if self.input_mode == 'flow':
                feedback = self.config.feedback > 0 and offsets[slot] == -1
                # The fill's ego-motion: the search's (a virtual one at a standstill).
                T = result.T_camk_camt if inputs.searched is None \
                    else inputs.searched.transforms[present]
                sample_map = self._warp_slot(inputs, slot, current, n.image, result, K, T,
                                             feedback=feedback)
                if sample_map is not None:
                    inputs.feedback = _Feedback(n.stamp_ns, sample_map, inputs.mask[slot] > 0,
                                                self.config.feedback,
                                                self.config.feedback_clamp)

    def _search_fill(self, inputs: _Slots, current: np.ndarray,
                     neighbours: list['_Frame | None'], results: Sequence['FlowResult'],
                     K: np.ndarray) -> None:
        """Search frame t's fill along epipolar lines with every temporal frame (core/epipolar.py).

        The fill of each slot then takes its inverse depth and refills the LiDAR pixels of the
        cells the search took.
        """
        from sparse_enhance.core.epipolar import search_fill
        t_search = self._clock()
        present = self._present(neighbours[:len(inputs.mask)])
        searched = search_fill(results[0].depth, current,
                               [(n.image, r.T_camk_camt) for (_, n), r in zip(present, results)],
                               K, self.fill['fill'],
                               offsets=[o for o, _ in present])   # a standstill's travel
        inputs.searched, inputs.fill_dense = searched, searched.dense
        self.fill_state = {'searched': searched.taken, 'refilled': float(searched.refill.mean()),
                           'standstill': float(searched.standstill)}
        inputs.fill_s += self._clock() - t_search

    def _warp_slot(self, inputs: _Slots, slot: int, current: np.ndarray, image_k: np.ndarray,
                   result: 'FlowResult', K: np.ndarray, T: np.ndarray, *,
                   feedback: bool = False) -> 'np.ndarray | None':
        """Fill slot ``slot`` with frame k as the front-end warped it, and the fill (if on).

        ``T``: the ego-motion of the fill's Eq. 1 (the front-end's, or the search's).

        With ``feedback``, return the sampling map of that warp, fill included: (H, W, 2)
        float32 ``p + flow`` (``p`` where the slot has no flow), else None.
        """
        # The LiDAR pixels the epipolar search refills leave the LiDAR mask.
        mask = result.valid if inputs.searched is None else inputs.searched.lidar_mask(
            result.valid)
        # The front-end's own array, new each frame: the fill writes into it.
        sample_map = result.sample_map if feedback else None
        inputs.warped[slot] = result.warped
        # 0 where the warp is invalid (the front-end's confidence already is; a product of a
        # bool is one fast pass where np.where made a temporary).
        np.multiply(result.confidence, mask, out=inputs.confidence[slot], casting='unsafe')
        if self.fill['fill'] != 'none':
            from sparse_enhance.core.fill import (dense_inverse_depth, densify, FILL_SCALE,
                                                  FillInput)
            t_fill = self._clock()
            depth = np.ascontiguousarray(result.depth if inputs.searched is None
                                         else inputs.searched.depth, np.float32)
            if inputs.fill_dense is None:   # frame t's: the same for every temporal frame
                inputs.fill_dense = dense_inverse_depth(depth, FILL_SCALE, self.fill['fill'])
            # Into the slot's own buffers (in place): the values of a copy.
            done = densify(FillInput(current, image_k, inputs.warped[slot], mask,
                                     inputs.confidence[slot], depth, T, K),
                           mode=self.fill['fill'], scale=FILL_SCALE,
                           fill_confidence=self.fill['fill_confidence'],
                           dense=inputs.fill_dense, in_place=True, sample_out=sample_map)
            mask = done.mask
            inputs.fill_s += self._clock() - t_fill
        inputs.mask[slot] = mask
        if inputs.first_flow is None:
            inputs.first_flow = result.flow
        return sample_map

    def _count_frame(self, fallback: str, busy_ms: float) -> None:
        self._busy_s += busy_ms / 1e3
        self.counters['frames_out'] += 1
        if fallback:
            self.counters['fallback_frames'] += 1

    def _note_fallback(self, fallback: str, reason: str) -> None:
        if fallback and fallback != FALLBACK_NO_FRAMES:
            self._throttle(f'fallback:{fallback}', f'enhancing single-frame: {reason}')
        elif not fallback and self._last_fallback:
            _LOG.info('full multi-frame path restored')
        if fallback != FALLBACK_NO_FRAMES:
            self._last_fallback = fallback

    @property
    def fallback_state(self) -> str:
        """The fallback of the last enhanced frame ('' = full path, or never enhanced)."""
        return self._last_fallback or FALLBACK_NONE
