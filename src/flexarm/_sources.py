"""The hash of the kernels' C sources (``csrc/``): setup.py embeds it in the compiled module,
:mod:`flexarm._kernel` compares it with the sources of a source checkout.

Standard library only: setup.py loads this file by path, before flexarm is importable.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

#: The files that make the compiled module (their names and contents are hashed).
SUFFIXES = (".c", ".h")


def source_files(csrc: Path) -> list[Path]:
    """The C sources and headers in ``csrc``, sorted by name."""
    return sorted(f for f in csrc.iterdir() if f.suffix in SUFFIXES and f.is_file())


def source_hash(csrc: Path) -> str:
    """SHA-256 (hex) over the names and contents of :func:`source_files`."""
    h = hashlib.sha256()
    for f in source_files(csrc):
        h.update(f.name.encode() + b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()
