"""Measure one cross-process hop of a camera-sized Image over Fast DDS, with/without our profile.

A ``ping`` process publishes rgb8 Images at a fixed rate, stamped with the wall clock; an ``echo``
process (started by ping, with the same environment, on the same host and clock) answers each
one with a small String carrying its one-way latency (receive time minus stamp, so it includes
rclpy serialisation and deserialisation); ping counts frames that never came back. Each
configuration runs in fresh processes because Fast DDS reads its XML profile once per process.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

HELP = 'Measure cross-process Image transport (ms per hop, losses) with and without the profile.'

_PING, _PONG = 'sparse_enhance_bench_ping', 'sparse_enhance_bench_pong'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bench-transport options to a parser."""
    parser.add_argument('--frames', type=int, default=30, help='images sent per configuration')
    parser.add_argument('--width', type=int, default=1242)
    parser.add_argument('--height', type=int, default=375)
    parser.add_argument('--rate', type=float, default=10.0, help='send rate in Hz')
    parser.add_argument('--qos', default='reliable', choices=('reliable', 'best_effort',
                                                              'sensor_data'),
                        help='QoS of the echo subscriber (the publisher is reliable)')
    parser.add_argument('--profile', default='both', choices=('on', 'off', 'both'),
                        help='run with the shipped Fast DDS profile, without it, or both')
    parser.add_argument('--json', default=None, help='also write the results to this file')


def run(args: argparse.Namespace) -> int:
    """Run the configured measurements in child processes and print one line per result."""
    from sparse_enhance.ros.transport import transport_env
    results = []
    for enabled in {'on': [True], 'off': [False], 'both': [False, True]}[args.profile]:
        # Child processes start from a copy of this environment, with or without the profile.
        result = measure(enabled=enabled, frames=args.frames, width=args.width,
                         height=args.height, rate=args.rate, qos=args.qos,
                         env=transport_env(enabled=enabled))
        results.append(result)
        print(f"profile={'on ' if enabled else 'off'} qos={args.qos} {args.width}x{args.height} "
              f"rgb8 @ {args.rate:g} Hz: hop p50 {result['hop_ms_p50']:.2f} ms, "
              f"p90 {result['hop_ms_p90']:.2f} ms, lost {result['lost']}/{result['sent']}")
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(results, f, indent=2)
    return 0


def measure(*, enabled: bool, frames: int, width: int, height: int, rate: float, qos: str,
            env: dict[str, str], timeout_s: float = 120.0) -> dict:
    """Run one ping/echo pair in fresh processes.

    Args:
        enabled: Whether env carries the shipped profile (recorded in the result).
        frames: Images to send.
        width: Image width in pixels.
        height: Image height in pixels.
        rate: Send rate in Hz.
        qos: QoS name of the echo subscriber (sparse_enhance.ros.rosutil.QOS_CHOICES).
        env: Environment of both processes.
        timeout_s: Wall-clock limit of the pair.

    Returns:
        Dict with profile, sent, received, lost, hop_ms_p50, hop_ms_p90, hop_ms (all samples).

    Raises:
        RuntimeError: If the ping process fails.
    """
    cmd = [sys.executable, '-m', 'sparse_enhance.tools.bench_transport', '--role', 'ping',
           '--frames', str(frames), '--width', str(width), '--height', str(height),
           '--rate', str(rate), '--qos', qos]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    if out.returncode != 0:
        raise RuntimeError(f'transport ping failed: {out.stderr.strip()[-2000:]}')
    result = json.loads(out.stdout.strip().splitlines()[-1])
    result['profile'] = bool(enabled)
    return result


def _image(width: int, height: int, index: int):
    from sensor_msgs.msg import Image
    msg = Image(height=height, width=width, encoding='rgb8', is_bigendian=0, step=3 * width)
    msg.data = bytes([index % 256]) * (3 * width * height)
    msg.header.frame_id = str(index)
    return msg


def _spin_until(executor, predicate, deadline_s: float) -> bool:
    end = time.monotonic() + deadline_s
    while not predicate():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


def _role_echo(qos: str) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from sparse_enhance.ros.rosutil import qos_from_string
    rclpy.init(args=[])
    node = rclpy.create_node('bench_transport_echo')
    pub = node.create_publisher(String, _PONG, qos_from_string('reliable', 50))

    def on_ping(msg: Image) -> None:
        now = time.time_ns()
        sent = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        pub.publish(String(data=f'{msg.header.frame_id} {(now - sent) / 1e6:.4f}'))

    node.create_subscription(Image, _PING, on_ping, qos_from_string(qos, 10))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok() and os.getppid() != 1:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - a signal can shut the context down mid-spin
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _role_ping(frames: int, width: int, height: int, rate: float, qos: str) -> int:
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from sparse_enhance.ros.rosutil import qos_from_string
    echo = subprocess.Popen([sys.executable, '-m', 'sparse_enhance.tools.bench_transport',
                             '--role', 'echo', '--qos', qos])
    rclpy.init(args=[])
    node = rclpy.create_node('bench_transport_ping')
    hops: dict[int, float] = {}

    def on_pong(msg: String) -> None:
        index, latency_ms = msg.data.split()
        if int(index) >= 0:
            hops[int(index)] = float(latency_ms)

    pub = node.create_publisher(Image, _PING, qos_from_string('reliable', 10))
    sub = node.create_subscription(String, _PONG, on_pong, qos_from_string('reliable', 50))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        if not _spin_until(executor, lambda: pub.get_subscription_count() > 0
                           and sub.get_publisher_count() > 0, 60.0):
            raise RuntimeError('echo process never matched')
        # Warm-up frame: the first large sample also pays for segment mapping and fragments.
        warm = _image(width, height, 255)
        warm.header.frame_id = '-1'
        pub.publish(warm)
        _spin_until(executor, lambda: False, 1.0)
        messages = [_image(width, height, i) for i in range(frames)]
        period = 1.0 / rate
        start = time.monotonic()
        for i, msg in enumerate(messages):
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
            pub.publish(msg)
            _spin_until(executor, lambda: time.monotonic() >= start + (i + 1) * period, 10.0)
        _spin_until(executor, lambda: len(hops) == frames, 5.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        echo.send_signal(signal.SIGINT)
        echo.wait(timeout=30)
    values = np.array(sorted(hops.values()) or [float('nan')])
    print(json.dumps({'sent': frames, 'received': len(hops), 'lost': frames - len(hops),
                      'hop_ms_p50': float(np.percentile(values, 50)),
                      'hop_ms_p90': float(np.percentile(values, 90)),
                      'hop_ms': [round(hops[i], 3) for i in sorted(hops)],
                      'qos': qos, 'width': width, 'height': height, 'rate_hz': rate,
                      'profiles_file': os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')}))
    return 0


def _main() -> int:
    parser = argparse.ArgumentParser(description=HELP)
    parser.add_argument('--role', choices=('ping', 'echo'), required=True)
    parser.add_argument('--frames', type=int, default=30)
    parser.add_argument('--width', type=int, default=1242)
    parser.add_argument('--height', type=int, default=375)
    parser.add_argument('--rate', type=float, default=10.0)
    parser.add_argument('--qos', default='reliable')
    args = parser.parse_args()
    if args.role == 'echo':
        return _role_echo(args.qos)
    return _role_ping(args.frames, args.width, args.height, args.rate, args.qos)


if __name__ == '__main__':
    sys.exit(_main())
