"""Metrics of a flow: the warp's PSNR on every mask, EPE, coverage and time, pooled per row."""

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sparse_enhance.metrics import psnr_from_mse
from sparse_enhance.tools.flow_eval.drive import Drive
from sparse_enhance.tools.flow_eval.masks import PairMasks


@dataclass
class Accumulator:
    """Pooled squared errors and EPEs of one row on each mask."""

    sse: dict = field(default_factory=dict)
    count: dict = field(default_factory=dict)
    epe: dict = field(default_factory=dict)
    coverage: list = field(default_factory=list)
    times_ms: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def add_psnr(self, name: str, error: np.ndarray, mask: np.ndarray) -> None:
        """Pool the squared (H, W, C) errors on the (H, W) mask into the mask ``name``."""
        self.sse[name] = self.sse.get(name, 0.0) + float(np.square(error[mask]).sum())
        self.count[name] = self.count.get(name, 0) + int(mask.sum()) * error.shape[-1]

    def psnr(self, name: str) -> 'float | None':
        """Return the pooled PSNR (dB) on a mask, None when it had no pixel."""
        if not self.count.get(name):
            return None
        mse = self.sse[name] / self.count[name]
        return psnr_from_mse(mse)

    def summary(self) -> dict:
        """Return the row's figures: PSNR per mask, EPE median / mean, coverage, times."""
        out: dict[str, Any] = {f'psnr_{m}': self.psnr(m) for m in self.sse}
        for name, values in self.epe.items():
            values = np.concatenate(values) if values else np.zeros(0)
            out[f'epe_{name}_median'] = float(np.median(values)) if values.size else None
            out[f'epe_{name}_mean'] = float(np.mean(values)) if values.size else None
        out['coverage'] = float(np.mean(self.coverage)) if self.coverage else None
        if self.times_ms:
            out['time_ms_median'] = float(np.median(self.times_ms))
            out['time_ms_p90'] = float(np.percentile(self.times_ms, 90))
        out.update(self.extra)
        return out


class Scoreboard:
    """The rows' accumulators, in the order they were first scored, on the pairs' masks.

    Args:
        drive: The drive (clean frames of the working resolution).
        masks: ``{(t, k): masks}`` of :func:`sparse_enhance.tools.flow_eval.masks.pair_masks`.
    """

    def __init__(self, drive: Drive, masks: dict[tuple[int, int], PairMasks]) -> None:
        self.drive = drive
        self.masks = masks
        self.accs: dict[str, Accumulator] = {}

    def score(self, name: str, flow: np.ndarray, valid: np.ndarray, t: int, k: int,
              confidence: 'np.ndarray | None' = None) -> None:
        """Warp clean frame k onto t with one row's flow and pool its errors on the masks.

        Args:
            name: The row.
            flow: (H, W, 2) float flow of t -> k.
            valid: (H, W) bool where the row has a flow (elsewhere the unwarped frame k).
            t: Frame index.
            k: Temporal frame index.
            confidence: (H, W) float in [0, 1]: blend the warp with the unwarped frame.
        """
        from sparse_enhance.core.warp import backward_warp
        acc = self.accs.setdefault(name, Accumulator())
        clean_t = self.drive.clean[t].astype(np.float32)
        clean_k = self.drive.clean[k]
        warped, ok = backward_warp(clean_k, flow, valid)
        image = np.where(ok[..., None], warped, clean_k).astype(np.float32)
        if confidence is not None:
            c = confidence[..., None]
            image = c * image + (1.0 - c) * clean_k.astype(np.float32)
        error = image - clean_t
        m = self.masks[(t, k)]
        acc.add_psnr('valid', error, m['valid'])
        acc.add_psnr('static', error, m['static'])
        for extra in ('road', 'static_lit', 'static_sunlit'):
            if extra in m:
                acc.add_psnr(extra, error, m[extra])
        if confidence is not None:
            sure = confidence >= 0.5
            acc.add_psnr('valid_confident', error, m['valid'] & sure)
            acc.add_psnr('static_confident', error, m['static'] & sure)
            plain = (np.where(ok[..., None], warped, clean_k).astype(np.float32) - clean_t)
            acc.add_psnr('valid_confident_without', plain, m['valid'] & sure)
            acc.extra.setdefault('_kept', []).append(
                float((m['valid'] & sure).sum()) / max(int(m['valid'].sum()), 1))
        acc.coverage.append(float(np.mean(ok)))
        if 'ref_flow' in m:
            acc.epe.setdefault('refdiff_sunlit', []).append(
                flow_difference(flow, ok, m['ref_flow'], m['sunlit_ref']))
        if 'gt_flow' in m:
            epe = np.linalg.norm(flow - m['gt_flow'], axis=-1)
            for mask_name in ('points', 'static'):
                acc.epe.setdefault(mask_name, []).append(epe[m[mask_name] & ok])

    def set_times(self, name: str, times_ms: list[float]) -> None:
        """Give a scored row its per-frame times (ms)."""
        self.accs[name].times_ms = times_ms

    def table(self) -> dict[str, dict[str, Any]]:
        """Return row -> summary (PSNR per mask, EPE, coverage, time, confident fraction)."""
        table = {}
        for name, acc in self.accs.items():
            summary = acc.summary()
            kept = summary.pop('_kept', None)
            if kept:
                summary['confident_fraction_of_valid'] = float(np.mean(kept))
            table[name] = summary
        return table

    def mask_fractions(self, pairs: list[tuple[int, int]]) -> dict[str, float]:
        """Return each mask's mean fraction of the image over the pairs."""
        masks = self.masks
        return {name: float(np.mean([masks[p][name].mean() for p in pairs]))
                for name in ('valid', 'static', 'road', 'static_lit', 'static_sunlit',
                             'sunlit_ref', 'points')
                if name in masks[pairs[0]]}


def flow_difference(flow: np.ndarray, valid: np.ndarray, reference: np.ndarray,
                    mask: np.ndarray) -> np.ndarray:
    """Return ``|flow - reference|`` (pixels) on the pixels of ``mask`` where ``valid``.

    Args:
        flow: (H, W, 2) float flow of a row.
        valid: (H, W) bool where the row has a flow.
        reference: (H, W, 2) float reference flow.
        mask: (H, W) bool pixels to compare on (the caller includes the reference's
            reliability).

    Returns:
        (n,) float64 end-point differences, one per compared pixel.
    """
    keep = np.asarray(mask, bool) & np.asarray(valid, bool)
    diff = np.asarray(flow, np.float64)[keep] - np.asarray(reference, np.float64)[keep]
    return np.linalg.norm(diff, axis=-1)
