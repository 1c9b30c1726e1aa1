"""occlugrasp: active exploration and grasping behind occlusions (Kahn et al., ICRA 2015).

The library under the ``occlugrasp`` command. Importing it makes ``import open3d`` work after a
plain pip install: open3d links ``libusb-1.0.so.0``, which a fresh machine lacks, so the copy
shipped in the ``libusb-package`` wheel is loaded into the global symbol namespace first.
"""

from __future__ import annotations

import ctypes

__version__ = "0.1.0"


def _preload_libusb() -> None:
    try:
        import libusb_package
    except ImportError:  # pragma: no cover - a broken install; open3d will say what is missing
        return
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_preload_libusb()

__all__ = ["__version__"]
