"""Reading colours off rendered images, for the tests of the maps."""

import numpy as np
from matplotlib.colors import to_rgb


def rgb(colour: str) -> np.ndarray:
    """A matplotlib colour as the uint8 RGB that Agg paints it."""
    return np.round(np.array(to_rgb(colour)) * 255).astype(np.uint8)


def share(img: np.ndarray, colour: str) -> float:
    """The fraction of an [H, W, 3] image's pixels that are exactly ``colour``."""
    return float((img == rgb(colour)).all(axis=-1).mean())
