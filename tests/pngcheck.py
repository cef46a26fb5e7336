"""Checks that a file is a valid PNG image with non-trivial content (shared by tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def assert_png(path, min_size=(300, 400)) -> np.ndarray:
    """Assert ``path`` is a PNG (signature, decodable by Pillow) of at least ``min_size``
    (rows, columns) pixels, with drawn content: more than 2 % of the pixels not background
    and more than 20 distinct colours (lines, text, several curves). Returns the RGB array."""
    from PIL import Image

    path = Path(path)
    assert path.exists(), f"{path} was not written"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG file"
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"))
    h, w, _ = rgb.shape
    assert h >= min_size[0] and w >= min_size[1], (h, w)
    background = np.all(rgb == rgb[0, 0], axis=2)
    assert 1 - background.mean() > 0.02, f"{path}: almost blank"
    colours = np.unique(rgb.reshape(-1, 3), axis=0)
    assert len(colours) > 20, f"{path}: only {len(colours)} colours"
    return rgb
