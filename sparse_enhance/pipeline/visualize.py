"""Views of the Enhancer's debug outputs (the node's debug topics)."""

import numpy as np


def flow_to_rgb(flow: np.ndarray, max_px: 'float | None' = None) -> np.ndarray:
    """Colour-code a flow for viewing: hue = direction, brightness = magnitude.

    Args:
        flow: (H, W, 2) float32 (dx, dy) in pixels.
        max_px: Magnitude shown at full brightness (default the 99th percentile).

    Returns:
        (H, W, 3) uint8 RGB; black where the flow is zero.
    """
    import cv2
    magnitude, angle = cv2.cartToPolar(flow[..., 0].astype(np.float32),
                                       flow[..., 1].astype(np.float32), angleInDegrees=True)
    top = max_px if max_px is not None else float(np.percentile(magnitude, 99))
    hsv = np.empty(flow.shape[:2] + (3,), np.uint8)
    hsv[..., 0] = (angle / 2).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(magnitude / max(top, 1e-6) * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
