"""Where features may be taken on a frame of the spinning body: the body, without its limb or saturation."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, binary_erosion, binary_fill_holes

from monostereo.errors import InputError

__all__ = ["body_mask"]


def body_mask(image, *, background_dn: float = 8.0, limb_margin_px: int = 6, saturated_dn: float | None = None,
              saturation_margin_px: int = 3) -> np.ndarray:
    """Where features may be taken: the body (pixels above ``background_dn``, holes filled),
    eroded by ``limb_margin_px`` so that no feature sits on the silhouette, and without the
    saturated pixels (``>= saturated_dn``, grown by ``saturation_margin_px``).

    The limb is not a fixed body point: as the body turns, other surface points form it, so
    features on it would be tracked wrongly. A saturated patch is the same kind of trap: its
    edge follows the shading, which slides over the body as it turns under a fixed lamp.

    >>> img = np.zeros((9, 9), np.uint8); img[2:7, 2:7] = 100
    >>> int(body_mask(img, limb_margin_px=1).sum())
    9
    >>> img[4, 4] = 255
    >>> int(body_mask(img, limb_margin_px=1, saturated_dn=255, saturation_margin_px=0).sum())
    8
    """
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"image has shape {a.shape}: expected a single-band (rows, cols) frame")
    for name, v in (("limb_margin_px", limb_margin_px), ("saturation_margin_px", saturation_margin_px)):
        if not (isinstance(v, (int, np.integer)) and v >= 0):
            raise InputError(f"{name} = {v!r}: expected an integer >= 0 (pixels)")
    m = binary_fill_holes(a > background_dn)
    if limb_margin_px > 0:
        m = binary_erosion(m, iterations=int(limb_margin_px))
    if saturated_dn is not None:
        sat = a >= saturated_dn
        if saturation_margin_px > 0 and sat.any():
            sat = binary_dilation(sat, iterations=int(saturation_margin_px))
        m &= ~sat
    return m

