"""The network inputs, assembled once for the node, training and evaluation. No ROS.

Every caller that feeds a network goes through this module: the Enhancer (ROS node,
``sparse-enhance process``, demo), the training samples (data/training.py, cached as ``.npz``)
and the training / evaluation tensors (tools/train.py, tools/evaluate.py). So a network sees at
inference exactly the values it was trained on, quantisation included: flow confidence is
stored as uint8 (x 255, rounded) and sparse depth as float16 of metres / ``DEPTH_SCALE_M``, in
the cached samples and at inference alike.

Two steps:

1. :func:`quantize_inputs` turns the front-end's arrays of one frame (float confidence in
   [0, 1], sparse depth in metres or None) into a :class:`NetworkInputs` of the stored dtypes
   (the arrays of a cached training sample, under the same keys).
2. :func:`input_tensors` turns one or more such inputs (a :class:`NetworkInputs` or a mapping
   with its keys, e.g. a loaded sample or a crop of one) into the float32 keyword tensors of
   the network input contract (sparse_enhance/nets/__init__.py), batched in the given order.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
from sparse_enhance.config import PRIOR_TASKS
import torch

#: Depth normalisation of the network input contract: the depth input is metres / 80.
DEPTH_SCALE_M = 80.0
#: Confidence quantisation: stored as round(confidence x 255) in uint8.
CONFIDENCE_SCALE = 255


@dataclass(frozen=True)
class NetworkInputs:
    """The quantised network inputs of one frame t (h x w: the degraded input size).

    The arrays of a cached training sample (data/training.py) minus its target; T temporal
    slots (2: t-1, t+1 centered, or t-1, t-2 causal).

    Attributes:
        current: (h, w, 3) uint8 RGB, the degraded frame t.
        warped: (T, h, w, 3) uint8, the temporal frames backward-warped onto frame t.
        unwarped: (T, h, w, 3) uint8, the same temporal frames, not warped.
        mask: (T, h, w) bool, validity of each warp.
        confidence: (T, h, w) uint8, flow confidence x 255 (0 where the mask is false).
        depth: (h, w) float16, sparse depth of frame t in metres / ``DEPTH_SCALE_M``, 0 where
            no point projects.
        prior: (h, w, 3) uint8, what the network reads as frame t instead of ``current``
            (:func:`frame_prior`: the deblur task's blind deconvolution), or None (``current``
            itself). ``current`` stays the degraded frame: the empty slots of a missing
            frame, the flows and the input scores read it.
    """

    current: np.ndarray
    warped: np.ndarray
    unwarped: np.ndarray
    mask: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray
    prior: Optional[np.ndarray] = None

    @property
    def network_current(self) -> np.ndarray:
        """Return the frame-t image the network reads: ``prior`` where there is one."""
        return self.current if self.prior is None else self.prior

    def arrays(self) -> dict[str, np.ndarray]:
        """Return the arrays under their sample keys (the ``.npz`` keys of a cached sample)."""
        out = {'current': self.current, 'unwarped': self.unwarped, 'warped': self.warped,
               'mask': self.mask, 'confidence': self.confidence, 'depth': self.depth}
        if self.prior is not None:
            out['prior'] = self.prior
        return out


def frame_prior(task: str, current: np.ndarray) -> Optional[np.ndarray]:
    """Return what a ``task`` network reads as frame t instead of the degraded frame, or None.

    Deblurring: frame t deconvolved with its estimated Gaussian blur
    (core/deconvolve.py: ``blind_deconvolve``), the same function for the node, the training
    samples and the evaluation. Other tasks: None (the degraded frame itself).
    """
    if task not in PRIOR_TASKS:
        return None
    from sparse_enhance.core.deconvolve import blind_deconvolve
    return blind_deconvolve(np.asarray(current, np.uint8))


def quantize_confidence(confidence: np.ndarray) -> np.ndarray:
    """Quantise flow confidence as it is stored: round(clip(c, 0, 1) x 255) in uint8.

    Args:
        confidence: (...) float confidence in [0, 1] (or bool).

    Returns:
        (...) uint8.
    """
    scaled = np.asarray(confidence, np.float32) * np.float32(CONFIDENCE_SCALE)
    np.clip(scaled, 0.0, CONFIDENCE_SCALE, out=scaled)   # no uint8 wrap-around above 1
    return np.round(scaled, out=scaled).astype(np.uint8)


def quantize_depth(depth_m: Optional[np.ndarray], shape: Sequence[int]) -> np.ndarray:
    """Quantise sparse depth as it is stored: float16 of metres / ``DEPTH_SCALE_M``.

    Args:
        depth_m: (h, w) float depth of frame t in metres, 0 where none; None: no depth.
        shape: (h, w), the shape of the zero depth returned for None.

    Returns:
        (h, w) float16.
    """
    if depth_m is None:
        return np.zeros(tuple(shape), np.float16)
    return (np.asarray(depth_m, np.float32) / DEPTH_SCALE_M).astype(np.float16)


def quantize_inputs(current: np.ndarray, warped: np.ndarray, unwarped: np.ndarray,
                    mask: np.ndarray, confidence: np.ndarray,
                    depth_m: Optional[np.ndarray],
                    prior: Optional[np.ndarray] = None) -> NetworkInputs:
    """Build the quantised inputs of one frame from the front-end's arrays.

    Args:
        current: (h, w, 3) uint8 RGB frame t.
        warped: (T, h, w, 3) uint8 temporal frames warped onto frame t.
        unwarped: (T, h, w, 3) uint8 temporal frames.
        mask: (T, h, w) bool (or 0 / 1) validity of the warps.
        confidence: (T, h, w) float flow confidence in [0, 1].
        depth_m: (h, w) float32 sparse depth of frame t in metres (0 where none), or None.
        prior: (h, w, 3) uint8 :func:`frame_prior` of frame t, or None.

    Returns:
        The :class:`NetworkInputs` (fresh arrays where a dtype changes; uint8 images as given).

    Raises:
        ValueError: The shapes disagree.
    """
    h, w = current.shape[:2]
    slots = len(warped)
    if (current.shape != (h, w, 3) or warped.shape != (slots, h, w, 3)
            or unwarped.shape != warped.shape or np.shape(mask) != (slots, h, w)
            or np.shape(confidence) != (slots, h, w)
            or (depth_m is not None and np.shape(depth_m) != (h, w))
            or (prior is not None and np.shape(prior) != (h, w, 3))):
        raise ValueError(
            f'network input shapes disagree: current {current.shape}, warped {warped.shape}, '
            f'unwarped {unwarped.shape}, mask {np.shape(mask)}, confidence '
            f'{np.shape(confidence)}, depth {None if depth_m is None else np.shape(depth_m)}, '
            f'prior {None if prior is None else np.shape(prior)}')
    return NetworkInputs(
        current=np.asarray(current, np.uint8), warped=np.asarray(warped, np.uint8),
        unwarped=np.asarray(unwarped, np.uint8), mask=np.asarray(mask, bool),
        confidence=quantize_confidence(confidence), depth=quantize_depth(depth_m, (h, w)),
        prior=None if prior is None else np.asarray(prior, np.uint8))


InputItem = Union[NetworkInputs, Mapping[str, np.ndarray]]


def _get(item: InputItem, key: str) -> Any:
    if isinstance(item, Mapping):
        return item.get(key)
    return getattr(item, key)


def _stack(items: Sequence[InputItem], key: str) -> np.ndarray:
    if key == 'current':
        # The network's frame t: the prior where the inputs carry one (all or none of them).
        priors = [_get(item, 'prior') is not None for item in items]
        if any(priors) and not all(priors):
            raise ValueError('a batch mixes inputs with and without a frame prior')
        key = 'prior' if all(priors) else key
    arrays = [_get(item, key) for item in items]
    if len(arrays) == 1:
        # Message buffers are read-only; torch wants a writeable array (copy only then).
        return np.require(arrays[0][None], requirements=['C', 'W'])
    return np.stack(arrays)


def image_tensor(images: np.ndarray, device: Any = 'cpu') -> torch.Tensor:
    """Return (..., h, w, 3) uint8 images as a (..., 3, h, w) float32 tensor in [0, 1].

    The uint8 array moves to ``device`` first (a quarter of the bytes), then converts.
    """
    t = torch.from_numpy(np.require(images, requirements=['C', 'W'])).to(device)
    return t.movedim(-1, -3).float() / 255.0


def input_tensors(items: Union[InputItem, Sequence[InputItem]],
                  device: Any = 'cpu') -> dict[str, torch.Tensor]:
    """Return the network's keyword tensors for one frame's inputs or a batch of them.

    Args:
        items: One :class:`NetworkInputs` (or a mapping with its keys and dtypes, such as a
            loaded sample or a crop), or a sequence of them (the batch, in order; all of one
            shape).
        device: Torch device of the tensors.

    Returns:
        ``current`` (B, 3, h, w; the ``prior`` where the inputs have one), ``warped`` /
        ``unwarped`` (B, T, 3, h, w), ``mask`` / ``confidence`` (B, T, 1, h, w) and ``depth``
        (B, 1, h, w), float32 (images and confidence in [0, 1], mask 0 / 1, depth metres /
        ``DEPTH_SCALE_M``), on ``device``.
    """
    if isinstance(items, (NetworkInputs, Mapping)):
        items = [items]

    def tensor(key: str) -> torch.Tensor:
        return torch.from_numpy(_stack(items, key)).to(device)

    return {
        'current': image_tensor(_stack(items, 'current'), device),
        'warped': image_tensor(_stack(items, 'warped'), device),
        'unwarped': image_tensor(_stack(items, 'unwarped'), device),
        'mask': tensor('mask').float()[:, :, None],
        'confidence': tensor('confidence').float()[:, :, None] / CONFIDENCE_SCALE,
        'depth': tensor('depth').float()[:, None],
    }
