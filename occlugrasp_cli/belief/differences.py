"""Central-difference gradients with every evaluation in one batched call."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FD_STEP", "central_difference"]

FD_STEP = 2.0**-14  # central-difference step [rad] (the original's)


def central_difference(
    f: Callable[[NDArray[np.float64]], NDArray[np.float64]], x: ArrayLike, step: float = FD_STEP
) -> tuple[float, NDArray[np.float64]]:
    """f(x) and its central-difference gradient, with every evaluation in one batched call.

    Args:
        f: maps a batch (B, k) of points to their values (B,).
        x: (k,) the point.
        step: h; ∂f/∂xᵢ ≈ (f(x + h·eᵢ) − f(x − h·eᵢ)) / 2h (error O(h²)).

    Returns:
        (f(x), gradient (k,)); f is called once with the 2k + 1 rows x, x + h·eᵢ, x − h·eᵢ.
    """
    x0 = np.asarray(x, dtype=float).ravel()
    k = len(x0)
    batch = np.repeat(x0[None], 2 * k + 1, axis=0)
    idx = np.arange(k)
    batch[1 + idx, idx] += step
    batch[1 + k + idx, idx] -= step
    values = np.asarray(f(batch), dtype=float)
    return float(values[0]), (values[1 : 1 + k] - values[1 + k :]) / (2 * step)
