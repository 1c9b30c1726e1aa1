"""Joint limits of an arm: position bounds and speed bounds, checked and clamped in batches."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.errors import RobotError

__all__ = ["JointLimits"]


def _frozen(values: ArrayLike, what: str) -> NDArray[np.float64]:
    array = np.array(values, dtype=float)
    if array.ndim != 1:
        raise RobotError(f"joint limits: {what} must be one value per joint, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Position and velocity limits of n joints, in the arm's joint order.

    Attributes:
        lower: (n,) lowest position [rad]; -inf for continuous joints.
        upper: (n,) highest position [rad]; +inf for continuous joints.
        velocity: (n,) highest speed [rad/s].
        names: (n,) joint names used in messages; may be empty, then joints are called by index.

    The arrays are read-only copies.
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    velocity: NDArray[np.float64]
    names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        lower = _frozen(self.lower, "lower")
        upper = _frozen(self.upper, "upper")
        velocity = _frozen(self.velocity, "velocity")
        n = len(lower)
        if len(upper) != n or len(velocity) != n:
            raise RobotError(
                "joint limits: lower, upper and velocity differ in length "
                f"({n}, {len(upper)}, {len(velocity)})"
            )
        names = tuple(str(name) for name in self.names)
        if names and len(names) != n:
            raise RobotError(f"joint limits: {len(names)} names for {n} joints")
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(~(lower <= upper)):
            raise RobotError("joint limits: every lower limit must be a number not above its upper limit")
        if np.any(~(velocity >= 0)):
            raise RobotError("joint limits: velocity limits must not be negative")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "velocity", velocity)
        object.__setattr__(self, "names", names)

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return len(self.lower)

    @property
    def continuous(self) -> NDArray[np.bool_]:
        """(n,) True where the joint has no position limit (both bounds infinite)."""
        return np.isinf(self.lower) & np.isinf(self.upper)

    def _angles(self, q: ArrayLike, *, batch: bool) -> NDArray[np.float64]:
        angles = np.asarray(q, dtype=float)
        n = self.n_joints
        shapes_ok = angles.shape == (n,) or (batch and angles.ndim == 2 and angles.shape[1] == n)
        if not shapes_ok:
            wanted = f"({n},) or (N, {n})" if batch else f"({n},)"
            raise RobotError(f"expected joint angles of shape {wanted}, got shape {angles.shape}")
        return angles

    def contains(self, q: ArrayLike) -> bool:
        """Whether every configuration lies inside the limits (bounds included; NaN is outside).

        Args:
            q: (n,) or (N, n) joint angles [rad].
        """
        angles = self._angles(q, batch=True)
        return bool(np.all((angles >= self.lower) & (angles <= self.upper)))

    def violations(self, q: ArrayLike) -> list[str]:
        """One message per joint outside its limits, in joint order; empty when ``q`` is inside.

        Args:
            q: (n,) joint angles [rad].

        Example: ``["panda_joint4 = 0.100 rad is above its upper limit -0.070"]``.
        """
        angles = self._angles(q, batch=False)
        messages = []
        for i, value in enumerate(angles):
            name = self.names[i] if self.names else f"joint {i}"
            if np.isnan(value):
                messages.append(f"{name} is not a number")
            elif value > self.upper[i]:
                messages.append(f"{name} = {value:.3f} rad is above its upper limit {self.upper[i]:.3f}")
            elif value < self.lower[i]:
                messages.append(f"{name} = {value:.3f} rad is below its lower limit {self.lower[i]:.3f}")
        return messages

    def sample(self, rng: np.random.Generator, size: int | None = None) -> NDArray[np.float64]:
        """Joint angles drawn uniformly within the limits, continuous joints over [-π, π]:
        (n,) [rad], or (size, n) with ``size``."""
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        return rng.uniform(lo, hi, size=None if size is None else (size, len(lo)))

    def clip(self, q: ArrayLike, margin: float = 1e-4) -> NDArray[np.float64]:
        """Joint angles clamped to ``margin`` inside the limits (continuous joints are left alone).

        Args:
            q: (n,) or (N, n) joint angles [rad].
            margin: distance kept from each finite bound [rad]; a joint whose range is narrower
                than two margins is clamped to the middle of its range.

        Returns:
            Array of the shape of ``q`` [rad]; a new array.
        """
        if margin < 0:
            raise RobotError(f"clip margin must not be negative, got {margin}")
        angles = self._angles(q, batch=True)
        low = self.lower + margin
        high = self.upper - margin
        narrow = low > high  # never true for a continuous joint (-inf > inf is false)
        if np.any(narrow):
            middle = 0.5 * (self.lower[narrow] + self.upper[narrow])
            low[narrow] = middle
            high[narrow] = middle
        return np.clip(angles, low, high)
