"""Builds the compiled kernels, flexarm._native, from csrc/ (the rest of the build is pyproject.toml).

The flags: -O3 (measured against -O2 on 2026-12-24: closed_loop 9.0 against 9.7 ms, the deflection
ODE 0.83 against 0.94 ms for sim1 on path A, where numba's kernels took 9.2 and 0.81 ms; its
vectorisation computes the same elementwise operations, and no sum is reordered without
-ffast-math); -ffp-contract=off, so that no multiply-add is fused (each operation of the C
sources is one IEEE operation, the same bits as the readable code where it does the same
operations); no -march=native and no -ffast-math: the same machine code on every x86-64 CPU,
IEEE semantics. The module is built for the limited API of Python 3.11 (one abi3 wheel for
every later Python). The hash of csrc/ is compiled in (FLEXARM_SOURCE_HASH): flexarm refuses to
run kernels older than the sources of its checkout.
"""

import importlib.util
from pathlib import Path

from setuptools import Extension, setup

ROOT = Path(__file__).resolve().parent
CSRC = ROOT / "csrc"

_spec = importlib.util.spec_from_file_location("_flexarm_sources", ROOT / "src" / "flexarm" / "_sources.py")
_sources = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_sources)

files = _sources.source_files(CSRC)
setup(
    ext_modules=[
        Extension(
            "flexarm._native",
            sources=[str(f.relative_to(ROOT)) for f in files if f.suffix == ".c"],
            depends=[str(f.relative_to(ROOT)) for f in files if f.suffix == ".h"],
            include_dirs=["csrc"],
            define_macros=[
                ("Py_LIMITED_API", "0x030B0000"),
                ("FLEXARM_SOURCE_HASH", f'"{_sources.source_hash(CSRC)}"'),
            ],
            extra_compile_args=["-O3", "-ffp-contract=off", "-std=gnu11"],
            libraries=["m"],
            py_limited_api=True,
        )
    ],
    options={"bdist_wheel": {"py_limited_api": "cp311"}},
)
