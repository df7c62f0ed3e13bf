"""Read-only arrays for the frozen result and target types of the core.

A frozen dataclass only stops attribute assignment; its numpy fields stay
writable unless their flag is cleared. :func:`frozen_copy` is the one place
that makes an array safe to hand out from such a value (optimize, radial,
tsai results; the cached geometry of :mod:`camcal_ros.core.targets`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["frozen_copy"]


def frozen_copy(array) -> np.ndarray:
    """A float64 copy of ``array`` (any shape) with ``writeable=False``.

    The copy detaches the result from the caller's buffer, so neither side can
    change the other's values later.
    """
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array
