"""Figure checks by content, not file size: what is drawn in a PNG or GIF read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colors as mcolors
from matplotlib import image as mimage


def read_rgb(path: Path) -> np.ndarray:
    """The image's RGB pixels, floats in [0, 1], shape (h, w, 3)."""
    img = mimage.imread(path)
    if img.dtype != np.float32 and img.dtype != np.float64:
        img = img / 255.0
    return np.asarray(img[..., :3], dtype=float)


def colour_fraction(rgb: np.ndarray, colour: str, tol: float = 0.08) -> float:
    """Fraction of pixels within ``tol`` (per channel) of a matplotlib colour."""
    want = np.array(mcolors.to_rgb(colour))
    return float(np.mean(np.all(np.abs(rgb - want) <= tol, axis=-1)))


def assert_drawn(path: Path, line_colours=("C0",), min_ink=0.01) -> np.ndarray:
    """The PNG is a real figure: not blank (some ``min_ink`` of its pixels are not
    white), and each of ``line_colours`` (the default cycle's C0, C1, ...) was drawn."""
    rgb = read_rgb(path)
    assert rgb.shape[0] > 100 and rgb.shape[1] > 100, rgb.shape
    ink = float(np.mean(np.any(rgb < 0.95, axis=-1)))
    assert ink >= min_ink, f"{path.name}: {ink:.4f} of the pixels drawn"
    for c in line_colours:
        assert colour_fraction(rgb, c) > 1e-4, f"{path.name}: no {c} line drawn"
    return rgb


def distinct_colours(rgb: np.ndarray) -> int:
    """Number of distinct colours (to 1/32 per channel)."""
    q = np.round(rgb * 32).astype(int).reshape(-1, 3)
    return len(np.unique(q, axis=0))
