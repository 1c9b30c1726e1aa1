import math

import numpy as np
import pytest

from occlugrasp_cli import checks
from occlugrasp_cli.errors import RobotError


@pytest.mark.parametrize("value", [1, 0.5, np.float32(2.0), np.int64(3)])
def test_number_accepts_reals_within_bounds(value: object) -> None:
    assert checks.number(value, "x", RobotError, gt=0) == float(value)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [True, "1", None, math.nan, math.inf, -math.inf, 0, -1])
def test_number_refuses_non_numbers_and_out_of_range(value: object) -> None:
    with pytest.raises(RobotError, match=r"^IK option x must be a finite number > 0 \[m\], got "):
        checks.number(value, "IK option x", RobotError, gt=0, unit="m")


def test_number_infinity_only_where_allowed() -> None:
    assert checks.number(math.inf, "x", RobotError, ge=0, finite=False) == math.inf
    with pytest.raises(RobotError, match="inf allowed"):
        checks.number(math.nan, "x", RobotError, ge=0, finite=False)


def test_number_two_sided_bounds_are_shown_as_an_interval() -> None:
    assert checks.number(1, "f", RobotError, ge=0, le=1) == 1.0
    with pytest.raises(RobotError, match=r"must be a finite number in \[0, 1\], got 1.5"):
        checks.number(1.5, "f", RobotError, ge=0, le=1)
    with pytest.raises(RobotError, match=r"in \(0, 1\)"):
        checks.number(1, "f", RobotError, gt=0, lt=1)


@pytest.mark.parametrize("value", [True, 1.0, "2", -1])
def test_integer_refuses_bools_floats_and_small_values(value: object) -> None:
    with pytest.raises(RobotError, match="must be an integer >= 0, got"):
        checks.integer(value, "n", RobotError, ge=0)


def test_integer_accepts_numpy_integers() -> None:
    assert checks.integer(np.int32(4), "n", RobotError, ge=1, le=4) == 4
    assert type(checks.integer(np.int32(4), "n", RobotError)) is int


def test_flag_choice_and_name() -> None:
    assert checks.flag(False, "b", RobotError) is False
    with pytest.raises(RobotError, match="must be true or false, got 1"):
        checks.flag(1, "b", RobotError)
    assert checks.choice("bfgs", "h", ("exact", "bfgs"), RobotError) == "bfgs"
    with pytest.raises(RobotError, match="must be one of exact, bfgs, got 'x'"):
        checks.choice("x", "h", ("exact", "bfgs"), RobotError)
    with pytest.raises(RobotError, match="must be a non-empty name"):
        checks.name(" a", "topic", RobotError)


def test_huge_integers_are_numbers_beyond_every_finite_bound() -> None:
    huge = 10**400
    with pytest.raises(RobotError, match=r"must be a finite number > 0, got 1\d{19}… \(401 characters\)"):
        checks.number(huge, "x", RobotError, gt=0)
    assert checks.number(huge, "x", RobotError, gt=0, finite=False) == math.inf
    with pytest.raises(RobotError, match=r"must be an integer in \[0, 9007199254740991\]"):
        checks.integer(2**60, "seed", RobotError, ge=0, le=2**53 - 1)
