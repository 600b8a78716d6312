"""The replay report: recorded frames paired with the played ones by stamp, and scored.

Each recorded frame is paired with the played frame of the same header stamp (latency,
output/input ratio); when the bag holds ``image_raw`` ground truth, recorded images are scored
against it (PSNR, SSIM).
"""

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sparse_enhance.config import TASKS
from sparse_enhance.metrics import psnr_ssim
from sparse_enhance.ros import msgconv
from sparse_enhance.ros.baginfo import bag_topics, header_stamp_ns, iter_raw, NS_PER_S
from sparse_enhance.ros.player import Played
from sparse_enhance.ros.recorder import Recorder


def _stats_ms(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, np.float64)
    return {'mean': float(a.mean()), 'p50': float(np.percentile(a, 50)),
            'p90': float(np.percentile(a, 90)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


def _task_of(topic: str) -> 'str | None':
    for task in TASKS:
        if f'image_{task}_input' in topic:
            return task
    return None


def build_report(bag: 'Path | str', played: Played, recorder: 'Recorder | None', *,
                 rate: float, quality: bool = True) -> dict[str, Any]:
    """Pair recorded frames with played ones by stamp and score them.

    For every recorded topic: the played topic sharing the most header stamps is its input;
    the report gives the output/input ratio, per-frame latency (receive time minus the send
    time of the input of the same stamp), output rate, and when the bag has an ``image_raw``
    topic and the recorded messages are images, PSNR / SSIM against
    ``degrade.target_for(image_raw, task)`` with the input's own score beside it (SR input:
    bicubic 4x upscale).

    Args:
        bag: The played bag (read again for ground truth).
        played: What the player sent.
        recorder: What was recorded (None: played counts only).
        rate: Playback rate (reported).
        quality: Compute PSNR / SSIM.

    Returns:
        A JSON-serialisable dict.
    """
    report: dict[str, Any] = {'bag': str(bag), 'rate': rate, 'loops': played.loops,
                              'wall_s': round(played.wall_s, 3), 'played': dict(played.counts),
                              'skipped': dict(played.skipped), 'recorded': {}, 'outputs': {}}
    if recorder is None:
        return report
    for topic, msgs in recorder.messages.items():
        report['recorded'][topic] = len(msgs)
        if not msgs:
            continue
        stamps = {s for s, _, _ in msgs}
        # Every camera topic of a converted bag shares the stamps: prefer a degraded input
        # (image_<task>_input) over other topics, and anything over the ground truth.
        out_task = _task_of(topic.replace('_enhanced', '_input'))
        best = max(played.sent_ns, key=lambda t: (
            len(stamps & set(played.sent_ns[t])), played.types.get(t) == recorder.types[topic],
            out_task is not None and _task_of(t) == out_task, '_input' in t,
            not t.endswith('/image_raw')), default=None)
        if best is None or not stamps & set(played.sent_ns[best]):
            continue
        # Pair each output with the latest unpaired send of its stamp before it (a looping
        # bag sends every stamp once per pass).
        sends = {st: sorted(times) for st, times in played.sent_ns[best].items()}
        used: set[tuple[int, int]] = set()
        pairs, firsts = [], {}
        for stamp, recv, raw in sorted(msgs, key=lambda m: m[1]):
            firsts.setdefault(stamp, raw)
            before = [t for t in sends.get(stamp, ()) if t <= recv and (stamp, t) not in used]
            if before:
                used.add((stamp, before[-1]))
                pairs.append((stamp, (recv - before[-1]) / 1e6))
        total_sent = sum(len(t) for t in sends.values())
        recvs = sorted(r for _, r, _ in msgs)
        span = (recvs[-1] - recvs[0]) / NS_PER_S if len(recvs) > 1 else 0.0
        entry: dict[str, Any] = {
            'input_topic': best, 'input_frames': played.counts.get(best, 0),
            'output_frames': len(msgs), 'matched': len(pairs),
            'ratio': len(pairs) / max(total_sent, 1),
            'latency_ms': _stats_ms([lat for _, lat in pairs]),
            'fps': (len(recvs) - 1) / span if span > 0 else 0.0,
            'frames': [{'stamp_ns': st, 'latency_ms': round(lat, 3)} for st, lat in pairs]}
        if quality and recorder.types[topic] == 'sensor_msgs/msg/Image':
            _add_quality(entry, bag, best, {st: firsts[st] for st, _ in pairs})
        report['outputs'][topic] = entry
    return report


def _add_quality(entry: dict[str, Any], bag: 'Path | str', input_topic: str,
                 outputs: dict[int, bytes]) -> None:
    from rosbags.typesys import get_typestore, Stores

    from sparse_enhance.data import degrade
    info = bag_topics(bag)
    raw_topics = [t for t in info if t.endswith('/image_raw')]
    if not raw_topics or input_topic in raw_topics:
        return
    store = get_typestore(Stores.ROS2_JAZZY)
    truth: dict[int, np.ndarray] = {}
    inputs: dict[int, np.ndarray] = {}
    for topic, msgtype, _, raw in iter_raw(bag, [raw_topics[0], input_topic]):
        stamp = header_stamp_ns(raw)
        if stamp not in outputs:
            continue
        image = msgconv.image_to_rgb(store.deserialize_cdr(raw, msgtype))
        (truth if topic == raw_topics[0] else inputs)[stamp] = image
    task = _task_of(input_topic)
    scores, input_scores = [], []
    by_stamp: dict[int, list[dict]] = {}
    for f in entry['frames']:
        by_stamp.setdefault(f['stamp_ns'], []).append(f)
    for stamp, raw in outputs.items():
        if stamp not in truth:
            continue
        out = msgconv.image_to_rgb(store.deserialize_cdr(raw, 'sensor_msgs/msg/Image'))
        # Without a task in the input's name: an output narrower than image_raw is an SR crop.
        t = task or ('sr' if out.shape[1] != truth[stamp].shape[1] else 'deblur')
        target = degrade.target_for(truth[stamp], t)
        if out.shape != target.shape:
            continue
        psnr, ssim = psnr_ssim(out, target)
        for frame in by_stamp[stamp]:
            frame.update(psnr=round(psnr, 3), ssim=round(ssim, 4))
        scores.append((psnr, ssim))
        if stamp in inputs:
            baseline = inputs[stamp]
            if baseline.shape != target.shape:
                scale = target.shape[1] // baseline.shape[1]
                baseline = degrade.upscale_bicubic(baseline, scale)
            if baseline.shape == target.shape:
                ip, iss = psnr_ssim(baseline, target)
                for frame in by_stamp[stamp]:
                    frame.update(input_psnr=round(ip, 3), input_ssim=round(iss, 4))
                input_scores.append((ip, iss))
    entry['task'] = task
    entry['ground_truth_topic'] = raw_topics[0]
    if scores:
        entry['psnr'] = float(np.mean([s[0] for s in scores]))
        entry['ssim'] = float(np.mean([s[1] for s in scores]))
    if input_scores:
        entry['input_psnr'] = float(np.mean([s[0] for s in input_scores]))
        entry['input_ssim'] = float(np.mean([s[1] for s in input_scores]))


def report_lines(report: dict[str, Any]) -> list[str]:
    """Format a report as text lines."""
    lines = [f"bag {report['bag']} at rate {report['rate']:g}: {report['loops']} pass(es), "
             f"{report['wall_s']:.2f} s"]
    for topic, n in sorted(report['played'].items()):
        lines.append(f'  played   {n:6d}  {topic}')
    for topic, why in sorted(report['skipped'].items()):
        lines.append(f'  skipped          {topic} ({why})')
    for topic, n in sorted(report['recorded'].items()):
        lines.append(f'  recorded {n:6d}  {topic}')
    for topic, e in report['outputs'].items():
        lat = e['latency_ms']
        lines.append(f"  {topic} <- {e['input_topic']}: {e['matched']}/{e['input_frames']} "
                     f"frames (ratio {e['ratio']:.2f}), {e['fps']:.2f} fps")
        if lat:
            lines.append(f"    latency ms: p50 {lat['p50']:.1f}, p90 {lat['p90']:.1f}, "
                         f"p99 {lat['p99']:.1f}, max {lat['max']:.1f}")
        if 'psnr' in e:
            base = (f" (input {e['input_psnr']:.2f} dB / {e['input_ssim']:.4f})"
                    if 'input_psnr' in e else '')
            lines.append(f"    vs {e['ground_truth_topic']}: PSNR {e['psnr']:.2f} dB, "
                         f"SSIM {e['ssim']:.4f}{base}")
    return lines
