"""``sparse-enhance bench node``: the real enhance_node fed a looped drive at 10 Hz over DDS.

Per task: the drive (default the real KITTI sample) is converted with the repo's converter and
the task's degraded input into a temporary bag; ``enhance_node`` starts as its own process with
``config/<task>.yaml`` and the shipped Fast DDS transport profile (as ``demo`` starts it); this
process plays the bag's input streams (the degraded image and its camera_info, LiDAR, IMU,
velocity; raw CDR, reliable) so that camera frames come at ``--rate`` Hz, looped, for
``--seconds``, and reports:

* frames in / out, the output rate, frames not returned, and the node's own counts
  (``dropped_frames``: its latest-frame queue; ``missing_<stream>``: lost in transit);
* latency per frame, p50 / p90 / p99 / max. Clock: ``time.monotonic_ns`` of this process,
  from just before the input image is published to the receipt of its output (matched by
  header stamp), so both DDS hops are in it; beside it the node's own figure from
  /diagnostics (image callback to published, the node's monotonic clock, last 1000 frames);
* latency growth: the least-squares slope over the run (ms per minute) and the medians of the
  first and last thirds; flat when the last third's median is within max(10 ms, 10 %) of the
  first third's;
* node CPU (utime + stime of the node's pid and its child processes, the LiDAR odometry's,
  from /proc over the wall time of the run: 1.0 = one core busy), their peak RSS (VmHWM,
  summed) and their RSS growth after warm-up (the first 10 % of the
  run, 2 to 60 s): largest RSS after warm-up over the RSS at its end, target <= 5 %. With
  ``--seconds 600`` this is the soak;
* the time of each stage: the running medians the node publishes in /diagnostics
  (``stage_<name>_ms``, docs/node.md), as of the end of the run.

A bag looped with its own stamps jumps back at every pass and the node resets there
(docs/node.md); the bench shifts the header stamps of pass p by p times the pass length (the
bag's span plus one frame period), so the node sees one continuous drive. At each seam the
sweeps still buffered from the end of the previous pass are registered into the new pass for
a few frames: the figures are timings, not quality.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Sequence

import numpy as np

from sparse_enhance.config import MODES, TASKS
from sparse_enhance.tools.demo import wait_until as _wait

HELP = 'Run the real node on a looped drive at 10 Hz over DDS: rate, latency, CPU, RSS, stages.'

_NS = 1_000_000_000
_SENSORS = ('/kitti/velo/pointcloud', '/kitti/oxts/imu', '/kitti/oxts/gps/vel')
_STREAMS = ('image', 'points', 'imu', 'velocity')
#: Stages in pipeline order: (diagnostics name, label).
STAGES = (('deserialize', 'deserialize (Image -> numpy)'),
          ('deserialize_points', 'deserialize points (per sweep)'),
          ('sweep_add', 'sweep into camera frame + cull (per sweep)'),
          ('sync', 'sync (stamp buffers)'),
          ('odometry_wait', 'waiting for LiDAR odometry (odometry_process)'),
          ('egomotion', 'ego-motion'),
          ('sweeps', 'sweeps (registration)'),
          ('projection_flow', 'projection and flow'),
          ('refine', 'photometric ego-motion refinement'),
          ('remap', 'warp (front-end remap)'),
          ('confidence', 'confidence'),
          ('flow', '= front-end total'),
          ('fill', 'fill'),
          ('warp', 'temporal slots (fill included)'),
          ('prior', 'frame prior (deblur: blind deconvolution)'),
          ('quantize', 'network inputs (quantised)'),
          ('net', 'network'),
          ('feedback', 'recursive feedback (after the network)'),
          ('total', '= enhance total'),
          ('serialize', 'serialize (numpy -> Image)'),
          ('publish', 'publish (rclpy + DDS write)'))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``bench node``."""
    parser.add_argument('--task', choices=TASKS + ('all',), default='all',
                        help='task to run (default: all three, one after the other)')
    parser.add_argument('--mode', choices=MODES, default=None,
                        help="temporal frames (default: the task config's)")
    parser.add_argument('--seconds', type=float, default=60.0,
                        help='seconds of playback per task (default 60; 600 = the soak)')
    parser.add_argument('--rate', type=float, default=10.0, metavar='HZ',
                        help='camera frames per second played (default 10)')
    parser.add_argument('--data', type=Path, default=None,
                        help='KITTI-layout drive (default: the real sample drive in ../shared)')
    parser.add_argument('--frames', type=int, default=None,
                        help='convert only the first N frames of the drive (default all)')
    parser.add_argument('--velocity', choices=('on', 'off'), default='on',
                        help="off: do not play the bag's velocity topic (Image + PointCloud2 + "
                        'Imu only: the node takes its velocity from LiDAR odometry)')
    parser.add_argument('--publisher-profile', choices=('on', 'off'), default='on',
                        help='the shipped Fast DDS profile on the playing side too (default on;'
                             ' off: Fast DDS defaults there, as a driver without it; the node '
                             'always has it)')
    parser.add_argument('--node-timeout', type=float, default=180.0,
                        help='seconds to wait for the node to come up (default 180)')
    parser.add_argument('--params', nargs='+', default=[], metavar='K:=V',
                        help='more node parameters, given with -p after the task config '
                             '(e.g. refine:=rotation)')
    parser.add_argument('--json', type=Path, help='also write the results to this JSON file')


# ---------------------------------------------------------------------- statistics
def percentiles(values: Sequence[float]) -> dict[str, float]:
    """Return p50, p90, p99, max and mean of the values ({} when there are none)."""
    if len(values) == 0:
        return {}
    a = np.asarray(values, np.float64)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {'p50': float(p50), 'p90': float(p90), 'p99': float(p99), 'max': float(a.max()),
            'mean': float(a.mean())}


def latency_growth(times_s: Sequence[float], latencies_ms: Sequence[float]) -> dict[str, Any]:
    """How latency changes along a run.

    Args:
        times_s: Time of each sample (s, any origin), increasing.
        latencies_ms: Latency of each sample (ms).

    Returns:
        ``slope_ms_per_min`` (least squares), ``first_third_p50_ms``, ``last_third_p50_ms``
        (the samples split in three by count) and ``flat`` (the last third's median within
        max(10 ms, 10 %) of the first's); {} with fewer than 3 samples.
    """
    t = np.asarray(times_s, np.float64)
    lat = np.asarray(latencies_ms, np.float64)
    if len(lat) < 3:
        return {}
    slope = float(np.polyfit(t - t[0], lat, 1)[0]) * 60.0 if np.ptp(t) > 0 else 0.0
    third = len(lat) // 3
    first, last = float(np.median(lat[:third])), float(np.median(lat[-third:]))
    return {'slope_ms_per_min': slope, 'first_third_p50_ms': first, 'last_third_p50_ms': last,
            'flat': bool(last - first <= max(10.0, 0.1 * first))}


def warmup_seconds(seconds: float) -> float:
    """Warm-up of a run for the RSS growth: its first 10 %, at least 2 s, at most 60 s."""
    return float(min(max(0.1 * seconds, 2.0), 60.0))


def rss_growth(times_s: Sequence[float], rss_bytes: Sequence[int],
               warmup_s: float) -> dict[str, Any]:
    """RSS growth after warm-up.

    Args:
        times_s: Sample times (s since the start of the run), increasing.
        rss_bytes: RSS at each sample.
        warmup_s: End of the warm-up (s).

    Returns:
        ``warmup_rss_mib`` (the first sample at or after the warm-up), ``max_rss_mib`` (after
        it), ``growth`` (max / warm-up - 1: the peak against one sample, which the node's
        periodic heap trim turns into a sawtooth), ``trend`` (median of the last tenth of the
        samples after the warm-up / median of the first tenth - 1), ``slope_mib_per_min`` (a
        least-squares line through them) and ``ok`` (trend <= 5 %: a leak keeps growing, a
        high-water mark does not); {} without a sample after the warm-up.
    """
    t = np.asarray(times_s, np.float64)
    rss = np.asarray(rss_bytes, np.float64)
    after = t >= warmup_s
    rss_after, t_after = rss[after], t[after]
    if len(rss_after) == 0:
        return {}
    growth = float(rss_after.max() / rss_after[0] - 1.0)
    tenth = max(1, len(rss_after) // 10)
    trend = float(np.median(rss_after[-tenth:]) / np.median(rss_after[:tenth]) - 1.0)
    slope = (float(np.polyfit(t_after, rss_after, 1)[0]) * 60.0 / 2 ** 20
             if len(rss_after) > 1 and np.ptp(t_after) > 0 else 0.0)
    return {'warmup_s': warmup_s, 'warmup_rss_mib': rss_after[0] / 2 ** 20,
            'max_rss_mib': float(rss_after.max()) / 2 ** 20, 'growth': growth,
            'trend': trend, 'slope_mib_per_min': slope, 'ok': bool(trend <= 0.05)}


def seam_losses(sent_stamps: Sequence[int], returned: 'set[int]', frames_per_pass: int,
                near: int = 2) -> dict[str, int]:
    """Count the frames not returned near the seams of the looped drive and elsewhere.

    At each seam (the first frame of a pass) the scene jumps back to the drive's start: the
    LiDAR odometry starts a new track there (its first registrations are coarse, and the
    frames go single-frame until it has three sweeps). A loss within ``near`` frames of a seam
    is the loop's; one elsewhere, the node's steady state.

    Args:
        sent_stamps: The stamps of the frames sent, in sending order (pass after pass).
        returned: The stamps that came back.
        frames_per_pass: Frames of one pass of the drive.
        near: Frames on each side of a seam that count as near it.

    Returns:
        ``{'near_seams': n, 'elsewhere': n}``.
    """
    near_seams = elsewhere = 0
    for i, stamp in enumerate(sent_stamps):
        if stamp in returned:
            continue
        position = i % frames_per_pass
        if i >= frames_per_pass - near and (position < near or
                                            position >= frames_per_pass - near):
            near_seams += 1
        else:
            elsewhere += 1
    return {'near_seams': near_seams, 'elsewhere': elsewhere}


def pair_latencies(sent_ns: dict[int, int], received: Sequence[tuple[int, int]]
                   ) -> list[tuple[int, float]]:
    """Pair outputs with their inputs by header stamp.

    Args:
        sent_ns: Input header stamp -> send time (ns, the bench clock).
        received: (header stamp, receive time ns) of each output, in arrival order.

    Returns:
        (receive time ns, latency ms) of the first output of each sent stamp.
    """
    seen: set[int] = set()
    pairs = []
    for stamp, recv in received:
        if stamp in sent_ns and stamp not in seen:
            seen.add(stamp)
            pairs.append((recv, (recv - sent_ns[stamp]) / 1e6))
    return pairs


# ---------------------------------------------------------------------- the node's process
def read_proc(pid: int) -> tuple[float, int, int]:
    """Return (CPU seconds, RSS bytes, peak RSS bytes) of a process from /proc."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')  # utime + stime
    status = {}
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            key, _, value = line.partition(':')
            if key in ('VmRSS', 'VmHWM'):
                status[key] = int(value.split()[0]) * 1024
    return cpu_s, status.get('VmRSS', 0), status.get('VmHWM', 0)


def process_tree(pid: int) -> list[int]:
    """Return a process and its descendants (the node's LiDAR odometry process), from /proc."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for tid in os.listdir(f'/proc/{p}/task'):
                with open(f'/proc/{p}/task/{tid}/children') as f:
                    todo.extend(int(c) for c in f.read().split())
        except OSError:
            continue
    return out


def read_tree(pid: int) -> tuple[float, int, int]:
    """:func:`read_proc` summed over a process and its descendants (gone ones left out)."""
    total = [0.0, 0, 0]
    for p in process_tree(pid):
        try:
            values = read_proc(p)
        except (OSError, ValueError, IndexError):
            if p == pid:
                raise
            continue
        for i, v in enumerate(values):
            total[i] += v
    return total[0], int(total[1]), int(total[2])


def read_machine_cpu() -> tuple[int, int, int]:
    """Return (busy, stolen, total) clock ticks of all CPUs together since boot (/proc/stat).

    Stolen: time the hypervisor gave this virtual machine's CPUs to others (a shared host);
    busy leaves it out.
    """
    with open('/proc/stat') as f:
        ticks = [int(v) for v in f.readline().split()[1:]]
    ticks += [0] * (8 - len(ticks))
    idle = ticks[3] + ticks[4]  # idle + iowait
    steal = ticks[7]
    total = sum(ticks[:8])  # guest time is already in user time
    return total - idle - steal, steal, total


class _Sampler(threading.Thread):
    """Samples the RSS of the node and its child processes every period_s seconds until stopped."""

    def __init__(self, pid: int, start: float, period_s: float = 0.5) -> None:
        super().__init__(daemon=True)
        self.pid, self.start_s, self.period_s = pid, start, period_s
        self.samples: list[tuple[float, int]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                self.samples.append((time.monotonic() - self.start_s, read_tree(self.pid)[1]))
            except (OSError, ValueError, IndexError):
                return   # the process is gone
            self.stop.wait(self.period_s)


def _calibration_dir(drive_dir: Path) -> Path:
    from sparse_enhance.data.kitti import CAM_TO_CAM
    return drive_dir if (drive_dir / CAM_TO_CAM).is_file() else drive_dir.parent


def _config_mode(task: str) -> str:
    import yaml
    path = Path(__file__).resolve().parents[2] / 'config' / f'{task}.yaml'
    if not path.is_file():
        return 'centered'
    params = yaml.safe_load(path.read_text())['enhance_node']['ros__parameters']
    return str(params.get('mode', 'centered'))


# ---------------------------------------------------------------------- one task
class _Graph:
    """This process's DDS side: the bag's publishers, the output and /diagnostics listeners."""

    def __init__(self, bag: Path, topics: list[str], image_topic: str, out_topic: str) -> None:
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image
        from diagnostic_msgs.msg import DiagnosticArray

        from sparse_enhance.ros.player import Player
        from sparse_enhance.ros.rosutil import NodeSpinner
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('sparse_enhance_bench_node', context=self.context)
        self.player = Player(self.node, bag, topics=topics)
        self.image_topic, self.out_topic = image_topic, out_topic
        self.received: list[tuple[int, int]] = []
        self.diagnostics: dict[str, str] = {}
        self.diagnostics_at = 0
        self._lock = threading.Lock()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Image, out_topic, self._on_output, qos, raw=True)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self._spinner = NodeSpinner(self.node, self.context)

    def _on_output(self, raw: bytes) -> None:
        from sparse_enhance.ros.baginfo import header_stamp_ns
        now = time.monotonic_ns()
        with self._lock:
            self.received.append((header_stamp_ns(raw), now))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.endswith(': enhancement'):
                with self._lock:
                    self.diagnostics = {kv.key: kv.value for kv in status.values}
                    self.diagnostics_at = time.monotonic_ns()

    def close(self) -> None:
        self._spinner.close()


def _load_schedule(bag: Path, topics: list[str], image_topic: str) -> tuple[list, int]:
    """Read the played messages once: [(bag_ns, topic, raw, stamp_ns)], and the frame period."""
    from sparse_enhance.ros.baginfo import header_stamp_ns, iter_raw
    messages = [(bag_ns, topic, raw, header_stamp_ns(raw))
                for topic, _, bag_ns, raw in iter_raw(bag, topics)]
    frames = [m[3] for m in messages if m[1] == image_topic]
    if len(frames) < 3:
        from sparse_enhance.errors import ConfigError
        raise ConfigError(f'the drive gives {len(frames)} frames; bench node needs >= 3')
    return messages, int(np.median(np.diff(frames)))


def _play(graph: _Graph, messages: list, period_ns: int, rate_hz: float,
          seconds: float) -> tuple[dict[int, int], float, float]:
    """Publish the messages looped (stamps shifted per pass) for ``seconds``.

    Returns:
        (image stamp -> send time ns, start and end on time.monotonic()).
    """
    from sparse_enhance.ros.baginfo import restamp
    first = messages[0][0]
    span = messages[-1][0] - first + period_ns
    speed = rate_hz * period_ns / _NS     # bag seconds per wall second
    publishers = graph.player.publishers
    sent: dict[int, int] = {}
    start = time.monotonic()
    end = start + seconds
    shift = 0
    while True:
        for bag_ns, topic, raw, stamp in messages:
            due = start + (bag_ns - first + shift) / _NS / speed
            if due >= end:
                return sent, start, time.monotonic()
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            out = restamp(raw, stamp + shift) if shift else raw
            now = time.monotonic_ns()
            publishers[topic].publish(out)
            if topic == graph.image_topic:
                sent[stamp + shift] = now
        shift += span


def bench_task(task: str, drive_dir: Path, *, seconds: float, rate_hz: float,
               mode: 'str | None' = None, frames: 'int | None' = None,
               node_timeout: float = 180.0, publisher_profile: bool = True,
               velocity: bool = True, params: Sequence[str] = ()) -> dict[str, Any]:
    """Run the node for one task and measure it (see the module docstring).

    Args:
        task: sr, deblur or denoise.
        drive_dir: KITTI-layout drive folder (real or synthetic).
        seconds: Seconds of playback.
        rate_hz: Camera frames per second played.
        mode: centered or causal (default the task config's).
        frames: Convert only the first N frames.
        node_timeout: Seconds to wait for the node to come up.
        publisher_profile: Whether this (the playing) process uses the shipped Fast DDS
            profile; Fast DDS reads it once per process, so keep it the same for every call.
        velocity: Whether the bag's velocity topic is played (off: LiDAR odometry).
        params: More node parameters ``K:=V``, after the task config (so they win).

    Returns:
        JSON-ready results.

    Raises:
        ConfigError: Bad arguments, or a node that does not come up (its log's end in the
            message).
        DataError: A drive that cannot be converted.
    """
    from sparse_enhance.ros.bagio import convert_drive
    from sparse_enhance.data.kitti import KittiDrive
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.tools.demo import check_node_params, node_command, stop_node
    from sparse_enhance.tools.process import enhanced_topic
    from sparse_enhance.ros.transport import apply_transport_profile, transport_env

    if not seconds > 0 or not rate_hz > 0:
        raise ConfigError(f'--seconds and --rate must be > 0, got {seconds}, {rate_hz}')
    check_node_params(params)
    image_topic = f'/kitti/camera_color_left/image_{task}_input'
    out_topic = enhanced_topic(image_topic, task)
    topics = [image_topic, f'{image_topic}/camera_info',
              *(t for t in _SENSORS if velocity or not t.endswith('/gps/vel'))]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='bench_node_') as tmp:
        bag = Path(tmp) / 'drive_bag'
        convert_drive(drive_dir, bag, degrade=[task], frames=frames, progress=False)
        messages, period_ns = _load_schedule(bag, topics, image_topic)
        cmd = node_command(task, sys.executable, KittiDrive(drive_dir).velocity_model)
        cmd += ['-p', f'calibration:={_calibration_dir(drive_dir)}']
        if mode is not None:
            cmd += ['-p', f'mode:={mode}']
        for param in params:
            cmd += ['-p', param]
        log_path = Path(tmp) / 'node.log'
        with open(log_path, 'w') as log:
            node = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                    env=transport_env())
        apply_transport_profile(enabled=publisher_profile)
        graph = None
        try:
            graph = _Graph(bag, topics, image_topic, out_topic)
            # The node creates its publishers after its warm-up: a publisher means warm.
            if not _wait(lambda: graph.node.count_publishers(out_topic) > 0, node_timeout,
                         node=node):
                tail = log_path.read_text()[-2000:]
                raise ConfigError(f'enhance_node did not come up in {node_timeout:g} s '
                                  f'(exit code {node.poll()}); its log ends:\n{tail}')
            graph.player.wait_for_subscribers(topics, 10.0)
            cpu0, _, _ = read_tree(node.pid)
            own0, machine0 = read_proc(os.getpid())[0], read_machine_cpu()
            sampler = _Sampler(node.pid, time.monotonic())
            sampler.start()
            sent, start, end = _play(graph, messages, period_ns, rate_hz, seconds)
            cpu1, _, peak = read_tree(node.pid)
            own1, machine1 = read_proc(os.getpid())[0], read_machine_cpu()
            # Drain: every frame back, or no output for 2 s (at most 15 s).
            last = [time.monotonic(), 0]

            def drained() -> bool:
                n = len(graph.received)
                if n != last[1]:
                    last[:] = [time.monotonic(), n]
                done = {s for s, _ in graph.received} >= set(sent)
                return done or time.monotonic() - last[0] > 2.0
            _wait(drained, 15.0)
            settled = time.monotonic_ns()
            _wait(lambda: graph.diagnostics_at > settled, 5.0)
            sampler.stop.set()
            sampler.join()
            result = _summarize(task, mode or _config_mode(task), sent, list(graph.received),
                                dict(graph.diagnostics), start, end, cpu1 - cpu0, peak,
                                sampler.samples, seconds)
            wall = max(end - start, 1e-9)
            busy, steal, total = (b - a for a, b in zip(machine0, machine1))
            cores = os.cpu_count() or 1
            result['player_cpu_per_wall'] = (own1 - own0) / wall
            result['machine_busy_cores'] = busy / total * cores if total > 0 else 0.0
            result['machine_stolen_cores'] = steal / total * cores if total > 0 else 0.0
            result['not_returned_at'] = seam_losses(
                sorted(sent), {s for s, _ in graph.received},
                sum(m[1] == image_topic for m in messages))
        finally:
            if graph is not None:
                graph.close()
            stop_node(node)
    result.update({'drive': str(drive_dir), 'drive_frames': sum(
        m[1] == image_topic for m in messages), 'frame_period_ms': period_ns / 1e6,
        'rate_hz': rate_hz, 'seconds': seconds, 'publisher_profile': publisher_profile,
        'velocity_topic': velocity, 'params': list(params),
        'velocity_source': result['egomotion'].get('velocity_source', ''),
        'load_before': list(load_before),
        'load_after': list(os.getloadavg()), 'cpus': os.cpu_count()})
    return result


def _summarize(task: str, mode: str, sent: dict[int, int], received: list, diag: dict,
               start: float, end: float, cpu_s: float, peak_rss: int, rss_samples: list,
               seconds: float) -> dict[str, Any]:
    pairs = pair_latencies(sent, received)
    recv_s = [(r - pairs[0][0]) / _NS for r, _ in pairs] if pairs else []
    latencies = [lat for _, lat in pairs]
    wall = end - start
    span = recv_s[-1] if len(recv_s) > 1 else 0.0
    stages = {name: float(diag[f'stage_{name}_ms']) for name, _ in STAGES
              if f'stage_{name}_ms' in diag}

    def node_value(key: str) -> 'float | None':
        try:
            return float(diag[key])
        except (KeyError, ValueError):
            return None
    node_counts = {k: int(diag[k]) for k in ['dropped_frames', 'frames_in', 'frames_out',
                                             'fallback_frames', 'resets']
                   + [f'missing_{s}' for s in _STREAMS] if k in diag}
    return {
        'egomotion': {k: diag[k] for k in ('velocity_source', 'lidar_odometry',
                                           'lidar_odometry_failures',
                                           'lidar_odometry_registered',
                                           'lidar_odometry_skipped', 'lidar_odometry_ms',
                                           'lidar_odometry_cpu_ms', 'lidar_velocity_age_ms',
                                           'refine', 'refine_accepted', 'refine_deg')
                      if k in diag},
        'task': task, 'mode': mode, 'frames_in': len(sent), 'frames_out': len(pairs),
        'frames_not_returned': len(sent) - len(pairs),
        'out_ratio': len(pairs) / max(len(sent), 1),
        'input_rate_hz': len(sent) / wall if wall > 0 else 0.0,
        'output_rate_hz': (len(pairs) - 1) / span if span > 0 else 0.0,
        'latency_ms': percentiles(latencies),
        'latency_clock': 'bench time.monotonic_ns: input published -> output received '
                         '(both DDS hops)',
        'node_latency_ms': {q: node_value(f'latency_{q}_ms') for q in ('p50', 'p90', 'p99')},
        'latency_growth': latency_growth(recv_s, latencies),
        'node_cpu_per_wall': cpu_s / wall if wall > 0 else 0.0,
        'node_peak_rss_mib': peak_rss / 2 ** 20,
        'rss_growth': rss_growth([t for t, _ in rss_samples], [r for _, r in rss_samples],
                                 warmup_seconds(seconds)),
        'rss_mib_quarters': _quarters(rss_samples),
        'rss_mib_series': [[round(t, 2), round(r / 2 ** 20, 1)] for t, r in rss_samples],
        'node': node_counts, 'stages_ms': stages, 'wall_s': wall,
        'per_frame_latency_ms': [round(v, 2) for v in latencies]}


def _quarters(rss_samples: list) -> list[float]:
    """RSS (MiB) at the samples nearest 25, 50, 75 and 100 % of the run."""
    if not rss_samples:
        return []
    t = np.array([s[0] for s in rss_samples])
    return [rss_samples[int(np.argmin(np.abs(t - q * t[-1])))][1] / 2 ** 20
            for q in (0.25, 0.5, 0.75, 1.0)]


# ---------------------------------------------------------------------- report
def report_lines(r: dict[str, Any]) -> list[str]:
    """Format one task's results as text lines."""
    node = r['node']
    lines = [f"{r['task']} ({r['mode']}): {r['wall_s']:.0f} s at {r['input_rate_hz']:.2f} Hz "
             f"in, drive of {r['drive_frames']} frames looped, publisher profile "
             f"{'on' if r['publisher_profile'] else 'off'}, velocity topic "
             f"{'on' if r.get('velocity_topic', True) else 'off'} (node's velocity source: "
             f"{r.get('velocity_source') or '?'}); load average "
             f"{r['load_before'][0]:.2f} before, {r['load_after'][0]:.2f} after "
             f"({r['cpus']} CPUs)"
             + (f"; -p {' '.join(r['params'])}" if r.get('params') else ''),
             f"  frames in {r['frames_in']}, out {r['frames_out']} "
             f"({100 * r['out_ratio']:.1f} %), output {r['output_rate_hz']:.2f} fps, not "
             f"returned {r['frames_not_returned']} (node: {node.get('dropped_frames', '?')} "
             f"dropped by its queue, {node.get('fallback_frames', '?')} single-frame "
             f"fallbacks, {node.get('resets', '?')} resets)"
             + ('; not returned within 2 frames of a seam of the loop '
                f"{r['not_returned_at']['near_seams']}, elsewhere "
                f"{r['not_returned_at']['elsewhere']}" if 'not_returned_at' in r else ''),
             '  lost in transit (stamp gaps): ' + ', '.join(
                 f"{s} {node.get(f'missing_{s}', '?')}" for s in _STREAMS)]
    ego = r.get('egomotion', {})
    if 'lidar_odometry_registered' in ego:
        lines.append(f"  LiDAR odometry: {ego['lidar_odometry_registered']} sweeps registered, "
                     f"{ego.get('lidar_odometry_skipped', '?')} left unregistered "
                     '(worker behind), '
                     f"{ego.get('lidar_odometry_failures', '?')} failed"
                     + (f"; a registration {ego['lidar_odometry_ms']} ms "
                        f"({ego.get('lidar_odometry_cpu_ms', '?')} ms CPU), median"
                        if 'lidar_odometry_ms' in ego
                        and ego.get('lidar_odometry_registered') not in ('0', 0) else '')
                     + (f"; the newest registered velocity {ego['lidar_velocity_age_ms']} ms "
                        'older than the frame (90th percentile, last 100 frames)'
                        if ego.get('lidar_velocity_age_ms') not in (None, '0') else ''))
    if ego.get('refine', 'none') != 'none':
        lines.append(f"  photometric refinement ({ego['refine']}): fits taken / tried "
                     f"{ego.get('refine_accepted', '?')}, median correction "
                     f"{ego.get('refine_deg', '?')} deg")
    lat = r['latency_ms']
    if lat:
        lines.append(f"  latency ms (input published -> output received, this process's "
                     f"monotonic clock): p50 {lat['p50']:.1f}, p90 {lat['p90']:.1f}, "
                     f"p99 {lat['p99']:.1f}, max {lat['max']:.1f}")
    nl = r['node_latency_ms']
    if all(v is not None for v in nl.values()):
        lines.append(f'  node latency ms (image callback -> published, node clock, last 1000 '
                     f"frames): p50 {nl['p50']:.1f}, p90 {nl['p90']:.1f}, p99 {nl['p99']:.1f}")
    g = r['latency_growth']
    if g:
        lines.append(f"  latency growth: {g['slope_ms_per_min']:+.1f} ms/min, p50 first third "
                     f"{g['first_third_p50_ms']:.1f} ms, last third {g['last_third_p50_ms']:.1f}"
                     f" ms: {'flat' if g['flat'] else 'GROWS'}")
    rss = r['rss_growth']
    if 'machine_busy_cores' in r:
        lines.append(f"  CPU over the run: node {r['node_cpu_per_wall']:.2f}, this process "
                     f"(player and recorder) {r['player_cpu_per_wall']:.2f}, whole machine "
                     f"{r['machine_busy_cores']:.2f} of {r['cpus']} cores busy, "
                     f"{r.get('machine_stolen_cores', 0.0):.2f} taken by the host (steal)")
    lines.append(f"  node CPU {r['node_cpu_per_wall']:.2f} s/s (1.0 = one core), peak RSS "
                 f"{r['node_peak_rss_mib']:.0f} MiB"
                 + (f", RSS after {rss['warmup_s']:.0f} s warm-up: trend "
                    f"{100 * rss['trend']:+.1f} % (last tenth vs first; <= 5 %: "
                    f"{'yes' if rss['ok'] else 'NO'}), {rss['slope_mib_per_min']:+.2f} MiB/min, "
                    f"peak {100 * rss['growth']:+.1f} % ({rss['warmup_rss_mib']:.0f} -> "
                    f"{rss['max_rss_mib']:.0f} MiB)"
                    if rss else '')
                 + (' (RSS at 25/50/75/100 % of the run: ' + ' / '.join(
                     f'{q:.0f}' for q in r['rss_mib_quarters']) + ' MiB)'
                    if r['rss_mib_quarters'] else ''))
    if r['stages_ms']:
        lines.append('  stages, ms (running medians of the last 200 frames, /diagnostics):')
        labels = dict(STAGES)
        for name, ms in r['stages_ms'].items():
            lines.append(f'    {labels[name]:44s} {ms:8.2f}')
    return lines


def run(args: argparse.Namespace) -> int:
    """Run ``bench node`` for the chosen task(s), print the reports, write the JSON."""
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.tools.bench import default_drive
    drive = args.data if args.data is not None else default_drive()
    if not drive.is_dir():
        raise ConfigError(f'drive {drive} not found')
    tasks = TASKS if args.task == 'all' else (args.task,)
    results = []
    for task in tasks:
        print(f'== bench node: {task}, {args.seconds:g} s at {args.rate:g} Hz, {drive} ==',
              flush=True)
        result = bench_task(task, drive, seconds=args.seconds, rate_hz=args.rate,
                            mode=args.mode, frames=args.frames, node_timeout=args.node_timeout,
                            publisher_profile=args.publisher_profile == 'on',
                            velocity=args.velocity == 'on', params=args.params)
        results.append(result)
        for line in report_lines(result):
            print(line, flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + '\n')
    return 0
