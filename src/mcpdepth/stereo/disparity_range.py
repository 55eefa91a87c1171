"""A stereo network's disparity range at a size other than the one it was trained at.

Both families read ``config.max_disparity`` at forward time and no weight depends on it (the cost volume's
levels are a loop-free dimension of 3D convolutions, the GEV's classifier is a 3D convolution), so the same
weights can search a longer range. On pairs ``k`` times the trained height every disparity is ``k`` times
longer; the range that covers the same angles (and so the same near field) is ``k`` times the trained one.
Measured in ``docs/results.md`` section (o) with ``benchmarks/stereo_scale.py``.
"""

from __future__ import annotations

import dataclasses
import math
from contextlib import contextmanager
from typing import Iterator

from torch import nn

from .config import SIZE_MULTIPLE
from .igev_config import IGEV_DISPARITY_MULTIPLE


def disparity_multiple(config) -> int:
    """What ``max_disparity`` must be a multiple of for this config's family (PSMNet 16, IGEV 32)."""
    return IGEV_DISPARITY_MULTIPLE if getattr(config, "arch", "psmnet") == "igev" else SIZE_MULTIPLE


def scaled_disparity_range(config, rows: int) -> int:
    """The range (px, a multiple of :func:`disparity_multiple`) at ``rows``-row pairs that covers the angles
    ``config.max_disparity`` covered at ``config.trained_pair_height`` (never less than the config's range).

    Without a recorded trained height the config's range is returned unchanged.
    """
    trained = getattr(config, "trained_pair_height", None)
    base = int(config.max_disparity)
    if not trained or rows <= 0:
        return base
    m = disparity_multiple(config)
    return max(base, int(math.ceil(base * rows / trained / m)) * m)


@contextmanager
def disparity_range(model: nn.Module, max_disparity: int) -> Iterator[nn.Module]:
    """Run ``model`` with ``max_disparity`` hypotheses inside the ``with`` block, then restore its config.

    ValueError (from the config's own check) when ``max_disparity`` is no valid range for the family.
    """
    original = model.config
    if int(max_disparity) == int(original.max_disparity):
        yield model
        return
    model.config = dataclasses.replace(original, max_disparity=int(max_disparity))
    try:
        yield model
    finally:
        model.config = original
