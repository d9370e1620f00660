"""One numba cache stamp for all topology kernel modules.

Numba's on-disk cache (``cache=True``) keys every compiled function by a hash of *its own*
source file.  The topology searches inline functions from sibling modules
(:mod:`dtrepro._topology_frames`, :mod:`dtrepro._topology_graphs`), so an edit there would
leave the searches' cached machine code stale.  Importing this module (the kernel modules
do so before defining any compiled function) makes the stamp of every function in
``KERNEL_FILES`` the hash of all those files together: editing any of them recompiles them
all, once, and nothing else in numba's caching changes (same cache directories).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from numba.core import caching

KERNEL_FILES = (
    "_topology_cache.py",
    "_topology_frames.py",
    "_topology_graphs.py",
    "_topology_dcmst.py",
    "_topology_maximal.py",
)
_HERE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def kernel_set_stamp() -> bytes:
    """SHA-256 over the source of every topology kernel module, in ``KERNEL_FILES`` order."""
    digest = hashlib.sha256()
    for name in KERNEL_FILES:
        path = _HERE / name
        digest.update(path.read_bytes() if path.exists() else name.encode())
    return digest.digest()


class _KernelSetStamp:
    """Locator mixin: functions of the kernel files get :func:`kernel_set_stamp`."""

    @classmethod
    def from_function(cls, py_func, py_file):
        path = Path(py_file).resolve()
        if path.parent != _HERE or path.name not in KERNEL_FILES:
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        return kernel_set_stamp()


class _UserProvidedKernelLocator(_KernelSetStamp, caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR`` set: numba's own choice, with the shared stamp."""


class _InTreeKernelLocator(_KernelSetStamp, caching.InTreeCacheLocator):
    """``__pycache__`` next to the sources: numba's own choice, with the shared stamp."""


def _register() -> None:
    locators = getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None)
    if locators is None or _InTreeKernelLocator in locators:  # pragma: no cover
        return
    for ours, theirs in ((_UserProvidedKernelLocator, caching.UserProvidedCacheLocator),
                         (_InTreeKernelLocator, caching.InTreeCacheLocator)):
        locators.insert(locators.index(theirs) if theirs in locators else 0, ours)


_register()
