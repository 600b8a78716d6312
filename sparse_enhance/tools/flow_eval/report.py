"""The flow-eval report: the text table, the Fig. 3-like figure and the JSON encoding."""

import math
from pathlib import Path
from typing import Any

import numpy as np

from sparse_enhance.tools.flow_eval.drive import load_drive
from sparse_enhance.tools.flow_eval.loop import run_front_end
from sparse_enhance.tools.flow_eval.masks import SHADOW_MARGIN_PX, SHADOW_RATIO
from sparse_enhance.tools.flow_eval.reference import REFERENCE_FB_TOL_PX


_LEGEND_REAL = (
    'masks (the same pixels for every row): valid = where ours (5 sweeps, b 3) has a flow;',
    '  road = valid on the LiDAR road plane; static = road minus the surroundings of',
    '  LiDAR-detected moving vehicles; lit = static minus the shadowed pixels of frame t;',
    f'  sunlit = static minus every pixel within {SHADOW_MARGIN_PX:.0f} px (full resolution) '
    'of a shadow in frame t or k',
    f'  (shadow: grey < {SHADOW_RATIO:.2f} x the median grey of static in t). Why: the '
    "traffic's shadows move over",
    '  the road and no static-scene warp can follow them; sunlit keeps the road pixels whose',
    '  appearance only the camera motion changes.',
    'd ref = median |flow - reference flow| (px) on sunlit where the reference (DIS medium to',
    f'  the finest scale, variational refinement, clean frames) passes a {REFERENCE_FB_TOL_PX} px '
    'forward-backward check.')


def format_table(result: dict) -> str:
    """Render the rows as a text table."""
    synthetic = result['synthetic']
    road = any('psnr_road' in row for row in result['rows'].values())
    width = max(24, *(len(name) for name in result['rows']))
    head = f'{"row":{width}s} {"PSNR valid":>10s} {"static":>8s} {"cover":>6s} {"ms/frame":>9s}'
    if road:
        head += f' {"road":>8s} {"lit":>8s} {"sunlit":>8s} {"d ref":>6s}'
    if synthetic:
        head += f' {"EPE pts":>8s} {"EPE stat":>8s}'
    lines = [head]
    for name, row in result['rows'].items():
        def fmt(value: 'float | None', spec: str = '10.2f') -> str:
            if value is None:
                return format('-', '>' + spec.split('.')[0] + 's')
            return format(value, spec)
        line = (f'{name:{width}s} {fmt(row.get("psnr_valid"))} '
                f'{fmt(row.get("psnr_static"), "8.2f")} {fmt(row.get("coverage"), "6.3f")} '
                f'{fmt(row.get("time_ms_median"), "9.2f")}')
        if road:
            line += (f' {fmt(row.get("psnr_road"), "8.2f")}'
                     f' {fmt(row.get("psnr_static_lit"), "8.2f")}'
                     f' {fmt(row.get("psnr_static_sunlit"), "8.2f")}'
                     f' {fmt(row.get("epe_refdiff_sunlit_median"), "6.3f")}')
        if synthetic:
            line += (f' {fmt(row.get("epe_points_median"), "8.3f")}'
                     f' {fmt(row.get("epe_static_median"), "8.3f")}')
        if 'psnr_valid_confident' in row:
            line += (f'  conf>=.5: {row["psnr_valid_confident"]:.2f} dB vs '
                     f'{row["psnr_valid_confident_without"]:.2f} without blend, keeps '
                     f'{row["confident_fraction_of_valid"]:.2f}')
        lines.append(line)
    if road:
        lines.extend(_LEGEND_REAL)
    lines.append(f'velocity model of the ours rows: {result["velocity_model"]} '
                 '(KittiDrive.velocity_model)')
    lines.append('ego-motion error vs ' + ('ground truth' if synthetic else 'OXTS pose')
                 + f' (IMU at {result["imu_rate_hz"]:.0f} Hz), per frame pair span:')
    for mode, spans in result['egomotion_errors'].items():
        for span, e in spans.items():
            if e['pairs']:
                lines.append(f'  {mode:22s} span {span}: rot {e["rot_deg_median"]:.3f} deg '
                             f'(max {e["rot_deg_max"]:.3f}), trans {e["trans_m_median"]:.3f} m '
                             f'(max {e["trans_m_max"]:.3f}) = {e["trans_pct_median"]:.1f}% of '
                             f'{e["distance_m_median"]:.2f} m')
    return '\n'.join(lines)


def write_figure(path: Path, drive_path: Path, degrade: str, egomotion: str) -> None:
    """Write a Fig. 3-like PNG: (a) one sweep, (b) five sweeps, (c) b = 1 warp, (d) b = 5.

    Args:
        path: Output PNG.
        drive_path: The drive.
        degrade: Degradation (sets the resolution).
        egomotion: Ego-motion mode.
    """
    import cv2
    from sparse_enhance.core.warp import backward_warp
    drive = load_drive(drive_path, degrade)
    n = len(drive.camera_ns)
    t = min(max(n // 2, 5), n - 2)
    panels = []
    for sweeps, block, title in ((1, 1, '(a) one sweep projected'),
                                 (5, 1, '(b) five merged sweeps'),
                                 (5, 1, '(c) warped t+1, no blocks'),
                                 (5, 5, '(d) warped t+1, 5x5 blocks')):
        results, _ = run_front_end(drive, {'egomotion': egomotion, 'num_sweeps': sweeps,
                                           'block_size': block}, [t], 'none')
        result, sparse = results[(t, t + 1)]
        image = drive.clean[t].copy()
        if title.startswith(('(a)', '(b)')):
            image[sparse > 0] = (255, 0, 0)
        else:
            image, _ = backward_warp(drive.clean[t + 1], np.asarray(result.flow),
                                     np.asarray(result.valid))
        panel = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        if panel.shape[1] < 600:
            panel = cv2.resize(panel, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        cv2.rectangle(panel, (0, 0), (460, 42), (0, 0, 0), -1)
        cv2.putText(panel, title, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        panels.append(panel)
    grid = np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:])])
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), grid)


def json_default(value: Any) -> Any:
    """Encode numpy scalars as numbers and infinities as null (``json.dumps(default=...)``)."""
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and math.isinf(value):
        return None
    raise TypeError(f'not JSON serialisable: {type(value)}')
