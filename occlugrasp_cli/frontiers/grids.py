"""A 3-D grid's memory as one flat array: a gather by one index array instead of three.

numpy's indexing by three index arrays costs several times a gather by one; the map's grids are
views of a padded C-order block, whose elements sit at ``i·s₀ + j·s₁ + k·s₂`` of their memory.
"""

from __future__ import annotations

from typing import Any

from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

__all__ = ["flat_strides", "flat_view"]


def flat_strides(a: NDArray[Any]) -> tuple[int, ...] | None:
    """The strides of ``a`` in elements, when all are positive whole elements (a view of a C-order
    block, as the map's grids are); else None."""
    if any(s <= 0 or s % a.itemsize for s in a.strides):
        return None
    return tuple(s // a.itemsize for s in a.strides)


def flat_view(a: NDArray[Any], strides: tuple[int, ...]) -> NDArray[Any]:
    """A read-only 1-D view of the memory from ``a``'s first element to its last, so that element
    ``a[i, j, k]`` is at ``i·s₀ + j·s₁ + k·s₂`` for its ``strides`` in elements
    (:func:`flat_strides`); the memory between two elements of a view is its buffer's."""
    span = 1 + sum((n - 1) * s for n, s in zip(a.shape, strides, strict=True))
    return as_strided(a, shape=(span,), strides=(a.itemsize,), writeable=False)
