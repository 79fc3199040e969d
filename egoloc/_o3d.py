"""The one place that imports Open3D.

open3d-cpu 0.20.0 links against libusb-1.0.so.0 at import time even though EgoLoc never touches a
RealSense device. Debian's libusb-1.0-0 may be absent, so the copy shipped in the `libusb-package`
wheel is loaded first with RTLD_GLOBAL, which satisfies the dynamic linker. Open3D is the `synth`
extra: without it, a one-line error names the install command.
"""
from __future__ import annotations

import ctypes
import functools


@functools.lru_cache(maxsize=1)
def open3d():
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path:
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except Exception:  # pragma: no cover - best effort, the import below reports the real error
        pass
    try:
        import open3d as o3d
    except ImportError as e:  # the synth extra (open3d-cpu) or the user's own Open3D build
        from .errors import missing_dependency

        raise missing_dependency(e) from None
    return o3d
