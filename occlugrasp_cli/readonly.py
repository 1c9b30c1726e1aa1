"""Read-only attributes: one line per attribute instead of a property that returns ``self._name``.

::

    class DepthRenderer:
        intrinsics = ReadOnly[Intrinsics]("The camera.")  # reads self._intrinsics

        def __init__(self, intrinsics: Intrinsics) -> None:
            self._intrinsics = intrinsics

Assigning to the attribute raises ``AttributeError``, as for a property without a setter.
"""

from __future__ import annotations

from typing import Any, Generic, TypeVar, overload

__all__ = ["ReadOnly"]

T = TypeVar("T")


class ReadOnly(Generic[T]):
    """A read-only attribute ``name`` of a class whose instances keep its value in ``_name``."""

    def __init__(self, doc: str) -> None:
        self.__doc__ = doc
        self._slot = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self._slot = f"_{name}"

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> ReadOnly[T]: ...

    @overload
    def __get__(self, obj: object, owner: type | None = None) -> T: ...

    def __get__(self, obj: object | None, owner: type | None = None) -> Any:
        return self if obj is None else getattr(obj, self._slot)

    def __set__(self, obj: object, value: T) -> None:
        raise AttributeError(f"{self._slot[1:]} is read-only")
