"""Where numba keeps flexarm's compiled functions: its disk cache, or a directory of this process.

numba's ``cache=True`` looks for a writable place when a function is decorated: beside the
source (``__pycache__``), then the user's cache directory (``~/.cache``). A read-only install
run without a writable home has neither, and numba raises "no locator available" at import
(``flexarm --help`` included). Imported before any of flexarm's compiled functions is
decorated, this module tries numba's own search once; where it finds nothing, the compiled
functions are kept in a temporary directory of this process (numba's ``NUMBA_CACHE_DIR``
setting, removed at exit): they compile in every process, which the first compile says
(:data:`NO_DISK_CACHE`), and ``NUMBA_CACHE_DIR`` set to a writable directory keeps them.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile

import numba
from numba import njit

__all__ = ["NO_DISK_CACHE", "NO_DISK_CACHE_HINT"]

#: Said with the compile notice when no disk cache could be found.
NO_DISK_CACHE_HINT = ("no writable cache directory, so they compile in every process; set NUMBA_CACHE_DIR "
                      "to a writable directory to keep them")


def _probe() -> None:  # pragma: no cover (never called: decorated to find numba's cache location)
    """A function of flexarm's package directory, decorated to run numba's search for a cache place."""


def _private_cache() -> bool:
    """Point numba's cache at a temporary directory if it has no place for flexarm's; whether it had to."""
    try:
        njit(cache=True)(_probe)
        return False
    except RuntimeError:  # "cannot cache function ...: no locator available for file ..."
        path = tempfile.mkdtemp(prefix="flexarm-numba-")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        numba.config.CACHE_DIR = path
        return True


#: Whether flexarm's compiled functions have no disk cache (kept for this process only).
NO_DISK_CACHE = _private_cache()
