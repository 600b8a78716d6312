"""``sparse-enhance replay BAG``: play a rosbag2 into the ROS graph, record, and report."""

import argparse
import json

HELP = 'Play a rosbag2 into the live ROS graph (like ros2 bag play), record topics, report.'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the replay options to a parser."""
    parser.add_argument('bag', help='rosbag2 folder (MCAP or sqlite3) or a bare .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--loop', action='store_true', help='play again and again (Ctrl-C ends)')
    parser.add_argument('--loops', type=int, default=None,
                        help='play this many passes (default 1; --loop: until Ctrl-C)')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag')
    parser.add_argument('--clock', action='store_true', help='publish /clock with the bag time')
    parser.add_argument('--remap', action='append', default=[], metavar='A:=B',
                        help='publish bag topic A as B (repeatable)')
    parser.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                        help='play only these bag topics')
    parser.add_argument('--record', nargs='+', default=[], metavar='TOPIC',
                        help='record these topics while playing')
    parser.add_argument('--out', default=None, metavar='OUT_BAG',
                        help='write the recorded topics into this new bag')
    parser.add_argument('--wait-for', default=None, metavar='NODE_OUTPUT',
                        help='wait until this topic has a publisher before playing, record it, '
                             'and wait for its last messages after playing')
    parser.add_argument('--wait-timeout', type=float, default=60.0,
                        help='seconds to wait for --wait-for and for the outputs to drain')
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'),
                        help='storage of --out')
    parser.add_argument('--json', default=None, metavar='F', help='also write the report here')
    parser.add_argument('--no-quality', action='store_true', help='skip PSNR / SSIM')


def run(args: argparse.Namespace) -> int:
    """Play, record, report."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from sparse_enhance.ros.player import parse_remaps, Player
    from sparse_enhance.ros.recorder import Recorder
    from sparse_enhance.ros.replay_report import build_report, report_lines
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.ros.transport import apply_transport_profile

    if args.out and not (args.record or args.wait_for):
        raise ConfigError('--out needs --record TOPIC... (or --wait-for)')
    record = list(dict.fromkeys(args.record + ([args.wait_for] if args.wait_for else [])))
    remap = parse_remaps(args.remap)
    loops = args.loops if args.loops is not None else (None if args.loop else 1)
    apply_transport_profile()
    context = rclpy.Context()
    rclpy.init(args=[], context=context)  # our argv is not ROS arguments ('A:=B' remaps!)
    node = rclpy.create_node('sparse_enhance_replay', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    stop = threading.Event()
    try:
        player = Player(node, args.bag, topics=args.topics, remap=remap, rate=args.rate,
                        start_offset=args.start_offset, clock=args.clock, warn=_warn)
        recorder = None
        if record:
            types = _record_types(node, player.info, record, args.wait_timeout)
            recorder = Recorder(node, types)
        if args.wait_for:
            if not _wait(lambda: node.count_publishers(args.wait_for) > 0, args.wait_timeout):
                raise ConfigError(f'no publisher on {args.wait_for} after {args.wait_timeout} s')
            player.wait_for_subscribers(player.publishers, min(args.wait_timeout, 10.0))
        try:
            player.play(loops=loops, stop=stop, progress=True)
        except KeyboardInterrupt:
            stop.set()
        drained = None
        if recorder is not None:
            # The node may still be working through its queue: wait for a quiet period of
            # outputs of the played frames (a periodic topic such as /diagnostics never idles).
            sent = {s for stamps in player.played.sent_ns.values() for s in stamps}
            if args.wait_for:
                import time
                since = time.time_ns()
                # Done once every played frame is back; else after a quiet period longer than
                # the node's longest t+1 wait (lookahead_max, 5 s) for the last frame.
                drained = recorder.wait_for(
                    lambda: _all_back(recorder.messages.get(args.wait_for, []),
                                      player.played.sent_ns)
                    or _quiet_for(recorder.messages.get(args.wait_for, []), 10.0, since),
                    args.wait_timeout)
                # The frames' companions (camera_info) follow their image: let them land.
                recorder.wait_idle(0.5, 5.0, stamps=sent)
            else:
                drained = recorder.wait_idle(1.0, args.wait_timeout, stamps=sent)
            if not drained:
                _warn(f'outputs still arriving after --wait-timeout {args.wait_timeout:g} s; '
                      'the report may miss the last ones')
            # A periodic topic goes on while the report is scored: keep what the report counts.
            recorder.stop()
        report = build_report(args.bag, player.played, recorder, rate=args.rate,
                              quality=not args.no_quality)
        report['drained'] = drained
        for line in report_lines(report):
            print(line)
        if args.out and recorder is not None:
            recorder.write_bag(args.out, storage=args.storage)
            print(f'recorded bag: {args.out}')
        if args.json:
            with open(args.json, 'w') as f:
                json.dump(report, f, indent=2)
    finally:
        executor.shutdown(timeout_sec=5.0)
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


def _warn(message: str) -> None:
    import sys
    print(f'sparse-enhance replay: warning: {message}', file=sys.stderr)


def _wait(predicate, timeout_s: float) -> bool:
    import time
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _all_back(outputs: list, sent_ns: dict) -> bool:
    """Return whether the outputs hold every stamp of the played topic they answer.

    Args:
        outputs: ``(stamp_ns, ...)`` messages recorded on the node's output topic.
        sent_ns: Played topic -> stamps sent; the answered one shares the most stamps.
    """
    got = {m[0] for m in outputs}
    if not got:
        return False
    best = max(sent_ns.values(), key=lambda stamps: len(got.intersection(stamps)), default=())
    return set(best) <= got


def _quiet_for(outputs: list, seconds: float, since_ns: int) -> bool:
    """Return whether no output arrived for ``seconds`` (receive times, ns) since since_ns."""
    import time
    last = max(outputs[-1][1] if outputs else 0, since_ns)
    return time.time_ns() - last > seconds * 1e9


def _record_types(node, info, topics, timeout_s: float) -> dict:
    from sparse_enhance.errors import ConfigError
    types = {t: info[t].msgtype for t in topics if t in info}

    def discovered() -> bool:
        for name, kinds in node.get_topic_names_and_types():
            if name in topics and name not in types and kinds:
                types[name] = kinds[0]
        return len(types) == len(topics)

    if not _wait(discovered, timeout_s):
        missing = sorted(set(topics) - set(types))
        raise ConfigError(f'cannot find the type of {", ".join(missing)} (no publisher after '
                          f'{timeout_s} s)')
    return types
