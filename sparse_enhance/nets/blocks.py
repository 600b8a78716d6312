"""Building blocks shared by every enhancement network: the temporal front-end and the base class.

The front-end follows Sec. 3.2 of Feng et al. (WACV 2023): for each temporal frame k the warped
frame WF_k, the unwarped frame F_k and the current frame F_t are concatenated (here together
with the warp's validity mask and the flow confidence) and pass through one convolution that
gives the temporal features of frame k; the current frame's features are extracted on their
own. The task back-ends (sr.py, deblur.py, denoise.py) consume these features.
"""

import contextlib
from typing import Any, Iterator, Optional

import numpy as np
from sparse_enhance.nets.input_modes import input_channels, INPUT_MODES, split_inputs
import torch
from torch import nn
import torch.nn.functional as F


#: What can switch the temporal blend per pixel (EnhancementNet's ``blend_gate``).
BLEND_GATES = ('mask', 'confidence')


def conv3x3(in_channels: int, out_channels: int) -> nn.Conv2d:
    """Return a 3x3 convolution with 'same' zero padding and a bias.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.

    Returns:
        The convolution module, (B, in, H, W) -> (B, out, H, W).
    """
    return nn.Conv2d(in_channels, out_channels, 3, padding=1)


class ResBlock(nn.Module):
    """EDSR residual block without batch norm: x + conv(relu(conv(x))).

    Args:
        channels: Channels in and out.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = conv3x3(channels, channels)
        self.conv2 = conv3x3(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the block to (B, C, H, W) features; returns the same shape."""
        return x + self.conv2(F.relu(self.conv1(x)))


class RecurrentBackend(nn.Module):
    """Recurrent back-end shared by SR (RBPN-like) and deblurring (ESTRNN-like).

    ``hidden = cell(hidden, feat)`` over the temporal frames, then
    ``reconstruct(hidden + current)``; subclasses set ``cell`` and ``reconstruct``.
    """

    cell: nn.Module
    reconstruct: nn.Module

    def forward(self, current: torch.Tensor, temporal: list[torch.Tensor]) -> torch.Tensor:
        """Fold T temporal (B, F, h, w) features into the current ones; returns (B, F, h, w)."""
        hidden = current
        for feat in temporal:
            hidden = self.cell(hidden, feat)
        return self.reconstruct(hidden + current)


class ResidualDenseBlock(nn.Module):
    """Residual dense block as in ESTRNN's RDB cell (Zhong et al., ECCV 2020).

    Each of the ``num_layers`` 3x3 convolutions sees the concatenation of the block input and all
    earlier layers' outputs; a 1x1 convolution fuses them back to ``channels`` and the block
    input is added.

    Args:
        channels: Channels in and out.
        growth: Channels each dense layer adds (default 16).
        num_layers: Dense layers (default 3).
    """

    def __init__(self, channels: int, growth: int = 16, num_layers: int = 3) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            conv3x3(channels + i * growth, growth) for i in range(num_layers))
        self.fuse = nn.Conv2d(channels + num_layers * growth, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the block to (B, C, H, W) features; returns the same shape."""
        feats = [x]
        for layer in self.layers:
            feats.append(F.relu(layer(torch.cat(feats, dim=1))))
        return x + self.fuse(torch.cat(feats, dim=1))


#: Set within graph_export(): the front-end and the blend give the plain reference graph.
_GRAPH_EXPORT = [False]


@contextlib.contextmanager
def graph_export() -> Iterator[None]:
    """Within this context the networks are written as plain ops for a graph compiler.

    For OpenVINO, which fuses them and picks its own layouts: pack_padded as torch.cat +
    reflect F.pad (its buffer's slice assignments would become scatter updates) and the
    full-resolution blend in NCHW (not on channels-innermost views). The same values within
    float32 rounding; eager torch and jit keep the fast forms. The front-end's patch
    embeddings stay per part (:func:`patch_embed`) in both: one convolution of the padded
    concatenation made OpenVINO run the full-resolution concatenation and reflect padding in
    its reference code (denoise Ours-M 53.4 against 50.5 ms a frame on an AVX2 CPU,
    docs/results.md).
    """
    previous, _GRAPH_EXPORT[0] = _GRAPH_EXPORT[0], True
    try:
        yield
    finally:
        _GRAPH_EXPORT[0] = previous


def pack_padded(parts: list[torch.Tensor], multiple: int) -> torch.Tensor:
    """Concatenate (N, c_i, H, W) tensors along channels, reflect-padded to a multiple, NHWC.

    One pass writes every part into a channels_last buffer whose height and width are rounded
    up to ``multiple``; the extra bottom rows and right columns mirror the image (reflect
    padding, as ``F.pad(mode='reflect')``). This replaces cat + pad + the channels_last
    conversion, three full-resolution copies that cost more than the convolutions at 1/4 scale.

    Args:
        parts: Tensors (N, c_i, H, W) of one dtype and device.
        multiple: Pad H and W up to a multiple of this (1: no padding).

    Returns:
        (N, sum c_i, Hp, Wp) tensor with channels_last strides.
    """
    batch, _, height, width = parts[0].shape
    channels = sum(p.shape[1] for p in parts)
    pad_h, pad_w = (-height) % multiple, (-width) % multiple
    if _GRAPH_EXPORT[0]:
        packed = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        if pad_h or pad_w:
            packed = F.pad(packed, (0, pad_w, 0, pad_h), mode='reflect')
        return packed
    buf = parts[0].new_empty((batch, height + pad_h, width + pad_w, channels))
    start = 0
    for part in parts:
        buf[:, :height, :width, start:start + part.shape[1]] = part.permute(0, 2, 3, 1)
        start += part.shape[1]
    for i in range(pad_h):
        buf[:, height + i, :width] = buf[:, height - 2 - i, :width]
    for j in range(pad_w):
        buf[:, :, width + j] = buf[:, :, width - 2 - j]
    return buf.permute(0, 3, 1, 2)


def _cubic(x: np.ndarray, a: float = -0.75) -> np.ndarray:
    """Keys' cubic convolution kernel with PyTorch's a = -0.75."""
    x = np.abs(x)
    near = ((a + 2) * x - (a + 3)) * x * x + 1
    far = ((a * x - 5 * a) * x + 8 * a) * x - 4 * a
    return np.where(x <= 1, near, np.where(x < 2, far, 0.0))


def _linear(x: np.ndarray) -> np.ndarray:
    """Return the linear interpolation kernel (a tent of half-width 1) at x."""
    return np.maximum(0.0, 1.0 - np.abs(x))


class _Phases(nn.Module):
    """Upscaling by an integer factor s as a fixed convolution, in phase (depth) form.

    ``PixelShuffle(s)(phases(x))`` is the interpolation of ``x`` with a separable kernel,
    sampled as PyTorch's ``align_corners=False`` modes sample it (border pixels replicated, as
    PyTorch clamps); the phase form lets a network add its own phases before a single pixel
    shuffle, several times faster on a CPU than PyTorch's or OpenVINO's interpolation.

    Args:
        factor: The upscale factor s.
        channels: Channels of the input.
        kernel: The 1-D interpolation kernel, of ``|x|`` < ``radius``.
        radius: The kernel's support, in source pixels.
    """

    def __init__(self, factor: int, channels: int, kernel: Any, radius: int) -> None:
        super().__init__()
        self.factor = factor
        self.channels = channels
        # Phases lie within +-(0.5 - 0.5 / s) of a source pixel and the kernel's support is
        # |x| < radius, so source offsets -radius..radius cover every non-zero tap.
        offsets = np.arange(-radius, radius + 1)
        phases = (np.arange(factor) + 0.5) / factor - 0.5
        taps = kernel(phases[:, None] - offsets[None, :])  # (s, 2r+1), rows sum to 1
        weights = taps[:, None, :, None] * taps[None, :, None, :]  # (s, s, 2r+1, 2r+1)
        weights = weights.reshape(factor * factor, 1, 2 * radius + 1, 2 * radius + 1)
        weight = torch.from_numpy(np.tile(weights, (channels, 1, 1, 1))).float()
        self.radius = radius
        self.register_buffer('weight', weight, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map (B, C, h, w) to its (B, C * s * s, h, w) phases (PixelShuffle order)."""
        r = self.radius
        x = F.pad(x, (r, r, r, r), mode='replicate')
        return F.conv2d(x, self.weight, groups=self.channels)


class BicubicPhases(_Phases):
    """Bicubic upscaling by an integer factor s in phase form.

    ``PixelShuffle(s)(BicubicPhases(s)(x))`` equals
    ``F.interpolate(x, scale_factor=s, mode='bicubic', align_corners=False)``.

    Args:
        factor: The upscale factor s.
        channels: Image channels (default 3).
    """

    def __init__(self, factor: int, channels: int = 3) -> None:
        super().__init__(factor, channels, _cubic, 2)


class BilinearPhases(_Phases):
    """Bilinear upscaling by an integer factor s in phase form.

    ``PixelShuffle(s)(BilinearPhases(s, c)(x))`` equals
    ``F.interpolate(x, scale_factor=s, mode='bilinear', align_corners=False)``.

    Args:
        factor: The upscale factor s.
        channels: Channels of the input.
    """

    def __init__(self, factor: int, channels: int) -> None:
        super().__init__(factor, channels, _linear, 1)


#: The sharpening band of the deblur network (``sharpen``): ``x - G_sigma x``, a Gaussian of
#: this sigma (px) and radius ceil(3 sigma), the blur of the unsharp-masking baseline
#: (tools/live_eval.py: amount 8, sigma 1 is the best unsharp mask of a grid on training frames
#: blurred with sigma 2).
SHARPEN_SIGMA = 1.0
#: The sharpening amount per unit of the gate: the zero-initialised gate reaches the tuned
#: unsharp mask's amount (8) at 1.
SHARPEN_GAIN = 8.0


class UnsharpBand(nn.Module):
    """The high band ``x - G x`` of a frame: a separable Gaussian, reflect-padded.

    The padding is cv2's default border (``BORDER_REFLECT_101`` = torch's ``'reflect'``), so
    ``x - UnsharpBand()(x)`` equals ``cv2.GaussianBlur(x, (2r + 1, 2r + 1), sigma)`` per channel
    (replicate padding where a side is not longer than the radius).

    Args:
        channels: Image channels (default 3).
        sigma: The Gaussian's sigma in px (default :data:`SHARPEN_SIGMA`).
    """

    def __init__(self, channels: int = 3, sigma: float = SHARPEN_SIGMA) -> None:
        super().__init__()
        self.channels = channels
        self.radius = int(np.ceil(3 * sigma))
        offsets = np.arange(-self.radius, self.radius + 1, dtype=np.float64)
        taps = np.exp(-0.5 * (offsets / sigma) ** 2)
        taps = torch.from_numpy(taps / taps.sum()).float().repeat(channels, 1)  # (C, K)
        self.register_buffer('row_taps', taps[:, None, None, :], persistent=False)
        self.register_buffer('column_taps', taps[:, None, :, None], persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map (B, C, H, W) to its (B, C, H, W) high band."""
        r = self.radius
        mode = 'reflect' if min(x.shape[-2], x.shape[-1]) > r else 'replicate'
        blurred = F.conv2d(F.pad(x, (r, r, r, r), mode=mode), self.row_taps,
                           groups=self.channels)
        blurred = F.conv2d(blurred, self.column_taps, groups=self.channels)
        return x - blurred


def patch_embed(parts: list[torch.Tensor], weight: torch.Tensor, bias: Optional[torch.Tensor],
                scale: int) -> torch.Tensor:
    """Convolve concat(parts) with a scale x scale kernel at stride scale, reflect-padded.

    Equals ``F.conv2d(F.pad(torch.cat(parts, 1), (0, pw, 0, ph), mode='reflect'), weight,
    bias, stride=scale)`` with H and W padded up to a multiple of ``scale``, within float32
    rounding, without the full-resolution concatenation and padding: the convolution is linear
    in its input channels, so each part is convolved with its slice of the weight and the
    results summed, the full blocks straight from the (contiguous) part, and only the last
    partial block row and column from small reflect-padded strips.

    Args:
        parts: Tensors (N, c_i, H, W) of one dtype and device.
        weight: (F, sum c_i, scale, scale) kernel.
        bias: (F,) bias or None.
        scale: Kernel size and stride (> 1).

    Returns:
        (N, F, ceil(H / scale), ceil(W / scale)) features.
    """
    height, width = parts[0].shape[-2], parts[0].shape[-1]
    pad_h, pad_w = (-height) % scale, (-width) % scale
    rows, cols = height // scale, width // scale
    if not rows or not cols:    # smaller than one block: the plain expression
        return F.conv2d(F.pad(torch.cat(parts, dim=1), (0, pad_w, 0, pad_h), mode='reflect'),
                        weight, bias, stride=scale)
    out = bottom = right = None
    start = 0
    for part in parts:
        w = weight[:, start:start + part.shape[1]]
        start += part.shape[1]
        y = F.conv2d(part, w, stride=scale)
        out = y if out is None else out + y
        if pad_h:
            # The last block row: its real rows and the block above (the reflection's source).
            strip = F.pad(part[..., (rows - 1) * scale:, :], (0, pad_w, 0, pad_h),
                          mode='reflect')
            y = F.conv2d(strip, w, stride=scale)[..., -1:, :]
            bottom = y if bottom is None else bottom + y
        if pad_w:
            strip = F.pad(part[..., :rows * scale, (cols - 1) * scale:], (0, pad_w, 0, 0),
                          mode='reflect')
            y = F.conv2d(strip, w, stride=scale)[..., -1:]
            right = y if right is None else right + y
    if right is not None:
        out = torch.cat([out, right], dim=3)
    if bottom is not None:
        out = torch.cat([out, bottom], dim=2)
    if bias is not None:
        out = out + bias[:, None, None]
    return out


class TemporalFrontEnd(nn.Module):
    """The shared front-end: one convolution per temporal branch, shared over temporal frames.

    The branch input concat(frame-k channels, frame-t channels) is convolved as the sum of a
    convolution of each part (the same linear map), so the frame-t part is computed once. With
    ``scale`` > 1 the convolutions are scale x scale patch embeddings at stride ``scale`` (a
    pixel-unshuffle followed by a 1x1 convolution, without the slow unshuffle copy), so that the
    whole network runs at 1/scale resolution; they take the input parts unconcatenated and
    unpadded (:func:`patch_embed`).

    Args:
        shared_channels: Channels of frame t in every branch input.
        frame_channels: Channels per temporal frame (0: branches see frame t only).
        features: Feature channels out.
        scale: Stride (1 for SR, which already runs at low resolution).
    """

    def __init__(self, shared_channels: int, frame_channels: int, features: int,
                 scale: int) -> None:
        super().__init__()
        self.scale = scale
        kernel = 3 if scale == 1 else scale
        padding = 1 if scale == 1 else 0

        def make(channels: int) -> nn.Conv2d:
            return nn.Conv2d(channels, features, kernel, stride=scale, padding=padding)

        self.features = features
        # One convolution of frame t gives both its own features and its part of every branch.
        self.head = nn.Conv2d(shared_channels, 2 * features, kernel, stride=scale,
                              padding=padding)
        self.frame = make(frame_channels) if frame_channels else None

    def _conv(self, conv: nn.Conv2d, parts: list[torch.Tensor]) -> torch.Tensor:
        if self.scale == 1:
            return conv(pack_padded(parts, self.scale))
        return patch_embed(parts, conv.weight, conv.bias, self.scale)

    def forward(self, shared: list[torch.Tensor], frames: Optional[list[torch.Tensor]],
                num_temporal: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Extract current-frame and temporal features.

        Args:
            shared: Parts (B, c_i, H, W) of frame t (the current frame, plus depth for
                VEFusion); give the current features and the frame-t part of every branch.
            frames: Parts (B * T, c_i, H, W) of the per-temporal-frame input, or None.
            num_temporal: T.

        Returns:
            (B, F, ceil(H/scale), ceil(W/scale)) current features and T temporal features of
            that shape.
        """
        head = self._conv(self.head, shared)
        current_feat = F.relu(head[:, :self.features])
        shared_feat = head[:, self.features:]
        if self.frame is None or frames is None:
            return current_feat, [F.relu(shared_feat)] * num_temporal
        frame_feat = self._conv(self.frame, frames)
        frame_feat = frame_feat.reshape(-1, num_temporal, *frame_feat.shape[1:])
        return current_feat, [F.relu(frame_feat[:, k] + shared_feat)
                              for k in range(num_temporal)]


class EnhancementNet(nn.Module):
    """Base of the three task networks: front-end, task back-end, zero-initialised residual tail.

    The output is ``baseline + residual`` where the baseline is the current frame (deblur,
    denoise) or its bicubic 4x upscale (SR) and the residual is predicted by the back-end at
    1/``scale`` of the input resolution and brought to the output resolution with a pixel
    shuffle by ``scale * upscale``. The tail convolution starts at zero, so an untrained network
    returns the baseline exactly; this makes short training runs converge from a sane start.

    Subclasses set ``self.backend`` (a module mapping (current_feat, [temporal_feat, ...]) to
    (B, features, h', w') features) after calling this constructor.

    Args:
        inputs: Input mode: 'flow' (ours and DIS-flow), 'depth' (VEFusion) or 'none'
            (single-frame); see input_modes.py.
        features: Feature channels of the back-end.
        scale: Space-to-depth factor of the front-end (1 or a power of 2).
        upscale: Output / input size ratio (4 for SR, 1 otherwise).
        num_temporal: Temporal frames T the network iterates over (default 2).
        temporal_blend: 'flow' mode at upscale 1 only: the tail also predicts one weight map
            a_k per temporal frame (at 1/scale, bilinearly upsampled) and the output adds
            sum_k a_k * mask_k * (WF_k - F_t), a per-pixel blend of the aligned frames (zero at
            initialisation), which a small net at 1/4 resolution cannot easily learn through
            its patch embedding.
        blend_gate: What switches the blend per pixel: ``'mask'`` (the warp validity; the
            default, as the first shipped weights were trained) or ``'confidence'`` (the
            flow confidence, 0 where invalid, so that pixels the confidence cues reject, such
            as moving objects, and low-confidence filled pixels blend less).
        sharpen: upscale 1 only: the output also adds ``SHARPEN_GAIN * g * (x - G x)`` of the
            current frame x (:class:`UnsharpBand`), a per-pixel unsharp mask at full
            resolution whose amount g the network predicts at 1/scale (its own
            zero-initialised convolution, bilinearly upsampled): the fine detail a back-end at
            1/scale does not easily restore through its pixel shuffle (default False).
    """

    def __init__(self, *, inputs: str, features: int, scale: int, upscale: int,
                 num_temporal: int = 2, temporal_blend: bool = False,
                 blend_gate: str = 'mask', sharpen: bool = False) -> None:
        super().__init__()
        if inputs not in INPUT_MODES:
            raise ValueError(f'inputs must be one of {INPUT_MODES}, got {inputs!r}')
        if num_temporal < 1:
            raise ValueError(f'num_temporal must be >= 1, got {num_temporal}')
        if blend_gate not in BLEND_GATES:
            raise ValueError(f'blend_gate must be one of {BLEND_GATES}, got {blend_gate!r}')
        self.blend_gate = blend_gate
        self.inputs = inputs
        self.features = features
        self.scale = scale
        self.upscale = upscale
        self.num_temporal = num_temporal
        self.temporal_blend = bool(temporal_blend) and inputs == 'flow' and upscale == 1
        if scale > 1 and upscale > 1:
            raise ValueError('scale and upscale cannot both exceed 1')
        self.front = TemporalFrontEnd(*input_channels(inputs), features, scale)
        self.phases = BicubicPhases(upscale) if upscale > 1 else None
        # The blend weights' bilinear upsampling, in phase form (one pixel shuffle).
        self.blend_phases = (BilinearPhases(scale, num_temporal)
                             if self.temporal_blend and scale > 1 else None)
        phases = (scale * upscale) ** 2
        extra = num_temporal if self.temporal_blend else 0
        self.tail = nn.Conv2d(features, 3 * phases + extra, 3, padding=1)
        self.shuffle = nn.PixelShuffle(scale * upscale)
        nn.init.zeros_(self.tail.weight)
        nn.init.zeros_(self.tail.bias)
        # The per-pixel unsharp mask: its own zero-initialised gate, so that it starts at no
        # sharpening and weights trained without it keep their outputs.
        self.sharpen = UnsharpBand() if sharpen and upscale == 1 else None
        if self.sharpen is not None:
            self.sharpen_gate = nn.Conv2d(features, 1, 3, padding=1)
            nn.init.zeros_(self.sharpen_gate.weight)
            nn.init.zeros_(self.sharpen_gate.bias)
            self.sharpen_phases = BilinearPhases(scale, 1) if scale > 1 else None

    def baseline(self, current: torch.Tensor) -> torch.Tensor:
        """Return what the network adds its residual to: (B, 3, H*upscale, W*upscale)."""
        if self.upscale == 1:
            return current
        return F.interpolate(current, scale_factor=self.upscale, mode='bicubic',
                             align_corners=False)

    def forward(self, current: torch.Tensor, warped: Optional[torch.Tensor] = None,
                unwarped: Optional[torch.Tensor] = None, mask: Optional[torch.Tensor] = None,
                confidence: Optional[torch.Tensor] = None,
                depth: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Enhance the current frame (input contract in sparse_enhance/nets/__init__.py).

        Args:
            current: (B, 3, h, w) float32 in [0, 1], the degraded current frame.
            warped: (B, T, 3, h, w) temporal frames backward-warped onto frame t.
            unwarped: (B, T, 3, h, w) the same temporal frames, not warped.
            mask: (B, T, 1, h, w) warp validity (1 where a flow exists).
            confidence: (B, T, 1, h, w) flow confidence in [0, 1].
            depth: (B, 1, h, w) sparse projected depth of frame t, metres / 80, 0 where none.

        Returns:
            (B, 3, h*upscale, w*upscale) float32; clamped to [0, 1] in eval mode.

        Raises:
            ValueError: An input this network's mode needs is missing or has the wrong shape.
        """
        shared, frames = split_inputs(self.inputs, self.num_temporal, current, warped, unwarped,
                                      mask, confidence, depth)
        current_feat, temporal = self.front(shared, frames, self.num_temporal)
        features = self.backend(current_feat, temporal)
        residual = self.tail(features)
        if self.phases is not None:
            # SR: the bicubic baseline is added in phase form, so one pixel shuffle makes both.
            out = self.shuffle(self.phases(current) + residual)
        else:
            out = self._restore(current, warped, mask, confidence, residual)
            if self.sharpen is not None:
                out = out + self.sharpened(current, features)
        if not self.training:
            out = out.clamp(0.0, 1.0)
        return out

    def sharpened(self, current: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Return ``SHARPEN_GAIN * g * (x - G x)`` (B, 3, h, w): g from ``features``, upsampled."""
        height, width = current.shape[-2], current.shape[-1]
        gate = self.sharpen_gate(features)
        if self.sharpen_phases is not None:
            gate = self.shuffle(self.sharpen_phases(gate))
        return (SHARPEN_GAIN * gate[..., :height, :width]) * self.sharpen(current)

    def _restore(self, current: torch.Tensor, warped: Optional[torch.Tensor],
                 mask: Optional[torch.Tensor], confidence: Optional[torch.Tensor],
                 residual: torch.Tensor) -> torch.Tensor:
        """Return current + the pixel-shuffled residual (+ the temporal blend), full size.

        The full-resolution sums run on channels-innermost views (B, h, w, 3): the frames come
        that way from uint8 images (nets/inputs.py), and broadcasting the one-channel gates
        over the image channels there is several times cheaper than over NCHW strides; the
        values are those of the NCHW expression, the result a (B, 3, h, w) view.
        """
        height, width = current.shape[-2], current.shape[-1]
        phases = 3 * self.scale ** 2
        base = self.shuffle(residual[:, :phases])[..., :height, :width]
        gate = None
        if self.temporal_blend:
            # One weight per block and frame, smoothly upsampled: the mask and the
            # confidence-aware weights still switch the blend per pixel.
            weights = residual[:, phases:]
            if self.blend_phases is not None:
                # = F.interpolate(weights, scale_factor=scale, mode='bilinear'), at a fraction
                # of its cost (OpenVINO's interpolation was the graph's costliest node).
                weights = self.shuffle(self.blend_phases(weights))
            weights = weights[..., :height, :width]
            switch = confidence if self.blend_gate == 'confidence' else mask
            gate = weights[:, :, None] * switch.to(current.dtype)  # (B, T, 1, h, w)
        if _GRAPH_EXPORT[0]:
            # The NCHW expression (the reference): a graph compiler picks its own layouts.
            out = current + base
            if gate is not None:
                out = out + (gate * (warped - current[:, None])).sum(dim=1)
            return out
        current_hwc = current.permute(0, 2, 3, 1)
        out = current_hwc + base.permute(0, 2, 3, 1)
        if gate is not None:
            diff = warped.permute(0, 1, 3, 4, 2) - current_hwc[:, None]
            out = out + (gate.permute(0, 1, 3, 4, 2) * diff).sum(dim=1)
        return out.permute(0, 3, 1, 2)
