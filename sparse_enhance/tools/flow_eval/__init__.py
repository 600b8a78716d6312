"""``sparse-enhance flow-eval``: accuracy, coverage and speed of the depth flow (paper Table 4).

Protocol. For every evaluated frame t and temporal frame k in {t-1, t+1}: each row's flow
(ours: from depth and ego-motion; OpenCV DIS and Farneback: from the *degraded* frames, as a
user would run them) warps the clean frame k of the working resolution onto frame t
(bilinear, :func:`sparse_enhance.core.warp.backward_warp`); where a row has no flow the
unwarped frame k stands in. The PSNR against the clean frame t is pooled (one MSE) over all
pairs, on the same pixel masks for every row:

* ``valid``: pixels where the reference configuration of ours (5 sweeps, block 3) has a flow;
* ``static``: the static part of ``valid``. Synthetic drives: not on a moving vehicle (ground
  truth). Real drive: ``road`` minus the surroundings of moving vehicles. ``road``: pixels
  whose nearest point of the current sweep (7 x 7 blocks at full resolution, 3 x 3 at the
  SR resolution) lies on the road surface (a plane fitted to the points 1.2 to 2.3 m below
  the Velodyne, +-0.2 m). The road does not move, but the shadows of the (slow, dense)
  traffic on it do, so :func:`moving_mask` removes the pixels around and below vehicles the
  LiDAR sees moving (sweeps t-2 / t+2 registered with the OXTS pose). Both masks come from
  the LiDAR and the pose source only, independently of every flow evaluated; they cover
  the road, not all of the static scene. ``static_lit`` (diagnostic) further drops the
  shadowed pixels of ``static`` (grey below 3/4 of the static road's median): the shadows
  of the moving traffic move over the static road;
* ``static_sunlit`` (real drives; :func:`sunlit_mask`): the pixels of ``static`` that are
  sunlit in *both* frame t and frame k. A shadow pixel is one whose grey level (mean of
  R, G, B of the clean frame) is below 3/4 of the median grey of the static road in frame t
  (``road`` minus the moving surroundings, *before* the reference's ``valid`` cuts it); the
  shadow pixels of frame t and of frame k are united and dilated by 12 px at full
  resolution (3 px at the SR resolution), and ``static_sunlit`` is ``static`` minus that.
  Why: on drive 0052 the low sun makes the dense, slow traffic cast long shadows onto the
  road; :func:`moving_mask` covers only part of them, and they are 38% of ``static``. A
  moving shadow changes the road's brightness between t and k where no static-scene warp
  (ours or any other that is right about the road) can follow it, so on ``static`` the
  warp is penalised for the shadows' motion, not for its own errors. Excluding the
  surroundings of a shadow in either frame (t: where it is now; k: where it was or will
  be; the margin: penumbra and the shadow's motion) leaves the road pixels whose
  appearance only the camera's motion changes. The shadows come from the clean frames t
  and k and the LiDAR/pose masks only, never from a flow (an earlier version took the
  threshold's median over ``static``, i.e. after the reference's ``valid``, which on drive
  0052 at the SR resolution let moving shadow into three frame pairs), and the mask is the
  same for every row;
* synthetic drives also give the end-point error (EPE) against the ground-truth flow, on
  ``points`` (static pixels where the reference has a LiDAR point, b = 1) and on ``static``;
* real drives give each row's median ``|flow - reference flow|`` (``d ref``,
  ``epe_refdiff_sunlit_median``) on ``sunlit_ref``: the ``static_sunlit`` pixels where a
  careful photometric flow of the clean frames (:func:`reference_flow`: DIS to the finest
  scale with variational refinement) passes a forward-backward check. The road has no
  ground truth; this says how close the depth flow comes to what the images show there.

The working resolution is the degraded one: 1/4 for ``--degrade sr`` (ours then uses the
scaled intrinsics), full for the others. "Clean" is the frame before blur or noise at that
resolution. Confidence rows blend the warp with the unwarped frame by the confidence
(``c * warped + (1 - c) * unwarped``) on the same masks, and also give the PSNR of the
confident pixels (c >= 0.5) alone with the fraction they keep.

Modules: ``drive`` (the drive loaded once, its ego-motion stream), ``egomotion`` (every
ego-motion mode's pose error), ``reference`` (ground-truth and photometric reference flows),
``masks`` (the masks above), ``scoring`` (a row's pooled warp PSNR, EPE, coverage, time),
``loop`` (:func:`evaluate`: the rows run and scored), ``report`` (table, figure, JSON).
"""

import argparse
import json
from pathlib import Path

from sparse_enhance.tools.flow_eval.drive import DEGRADES
from sparse_enhance.tools.flow_eval.loop import evaluate
from sparse_enhance.tools.flow_eval.report import format_table, json_default, write_figure

HELP = 'Evaluate the depth flow front-end: warp PSNR, EPE, coverage and time vs image flow.'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the flow-eval arguments."""
    parser.add_argument('data', type=Path, help='KITTI drive folder (real or synthetic)')
    parser.add_argument('--degrade', choices=DEGRADES, default='none',
                        help='degradation of the input frames (default none)')
    parser.add_argument('--json', type=Path, help='write the figures to this JSON file')
    parser.add_argument('--figure', type=Path, help='write a Fig. 3-like PNG here')
    parser.add_argument('--egomotion', choices=('paper', 'velocity', 'pose'),
                        default='velocity',
                        help='ego-motion of the reference and of the sweep/block rows '
                             '(default velocity; every mode gets its own row anyway)')
    parser.add_argument('--frames', type=int, default=None,
                        help='evaluate at most this many frames t (default all usable)')
    parser.add_argument('--quick', action='store_true',
                        help='only the reference, confidence, DIS ultrafast and no-warp rows')
    parser.add_argument('--rows', nargs='+', metavar='TEXT', default=None,
                        help='only the front-end rows whose name holds one of these texts '
                             '(with the reference row and the bounds; e.g. --rows v=lidar)')


def run(args: argparse.Namespace) -> int:
    """Run flow-eval from parsed arguments."""
    from tqdm import tqdm
    result = evaluate(args.data, degrade=args.degrade, egomotion=args.egomotion,
                      frames=args.frames, quick=args.quick, only=args.rows,
                      progress=lambda it: tqdm(it, desc='flow-eval', leave=False))
    print(f'{result["data"]}: {result["pairs"]} frame pairs, degrade={result["degrade"]}, '
          f'{result["size"][0]}x{result["size"][1]}; masks (fraction of the image): '
          + ', '.join(f'{k} {v:.3f}' for k, v in result['mask_fraction_of_image'].items()))
    print(format_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=json_default) + '\n')
    if args.figure:
        write_figure(args.figure, args.data, args.degrade, args.egomotion)
    return 0
