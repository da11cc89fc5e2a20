"""flexarm: simulator of a two-degrees-of-freedom flexible-joint industrial manipulator.

The front door::

    import flexarm
    ds = flexarm.simulate(flexarm.scenario("sim1", "A", seed=0))

returns an ``xarray.Dataset`` with the reference, the true motion and what the robot's sensors
measure (docs/model.md section 10). Importing flexarm compiles nothing; the simulation kernel compiles on
first use and is cached on disk. The estimators, the learning code and the batch machinery
(:mod:`flexarm.estimators`, :mod:`flexarm.learning`, :mod:`flexarm.batch`,
:mod:`flexarm.schedulers`, with :func:`score`, :func:`ilc`, :class:`LearningLaw`) and the
dataset modules (:mod:`flexarm.io`, :mod:`flexarm.metrics`) are imported on first use, and
xarray only where a dataset is made or read: a simulation's stages before its dataset, and a
batch's summary rows, need none of them. The ``ds.flexarm`` accessor is registered whenever
xarray is imported.
"""

#: The package version (also recorded in every output).
__version__ = "0.1.0"

import sys as _sys  # noqa: E402
from importlib import import_module as _import_module  # noqa: E402
from importlib.abc import Loader as _Loader  # noqa: E402
from importlib.abc import MetaPathFinder as _MetaPathFinder  # noqa: E402
from importlib.util import find_spec as _find_spec  # noqa: E402

from . import accelerometer, controllers, dynamics, effects, errors, kinematics, paths, plugins  # noqa: E402
from .accelerometer import Mounting  # noqa: E402
from .corrections import Corrections  # noqa: E402
from .dynamics import ModelComplexity  # noqa: E402
from .errors import FlexarmError  # noqa: E402
from .linearize import linearize  # noqa: E402
from .parameters import ControllerParameters, RobotParameters  # noqa: E402
from .paths import Path, PathLimits  # noqa: E402
from .scenariofile import scenario_from_dataset, scenario_from_toml  # noqa: E402
from .scenarios import Scenario, scenario  # noqa: E402
from .simulation import simulate  # noqa: E402
from .stepping import Simulator  # noqa: E402

#: Public names imported on first use (PEP 562), by the module that holds them (None: the name
#: is that submodule): a run needs none of them, and the estimators and the learning code import
#: scipy.optimize and scipy.signal, batch and schedulers the process-pool machinery, io and
#: metrics work on datasets (xarray).
_LAZY = {
    "batch": None,
    "estimators": None,
    "io": None,
    "metrics": None,
    "learning": None,
    "schedulers": None,
    "score": "estimators",
    "ilc": "learning",
    "LearningLaw": "learning",
}


def __getattr__(name: str) -> object:
    """A lazy public name of :data:`_LAZY`: its module imported now, the name kept here."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = _import_module(f".{_LAZY[name] or name}", __name__)
    value = module if _LAZY[name] is None else getattr(module, name)
    globals()[name] = value
    return value


class _AccessorWithXarray(_MetaPathFinder):
    """Registers the ``ds.flexarm`` accessor (:mod:`flexarm.accessor`) as soon as xarray is
    imported, by whom and in whichever order: xarray and pandas take half a second to import,
    and the simulation does not need them (only its last stage, :mod:`flexarm.dataset`), so
    importing flexarm does not import xarray. A finder of ``xarray`` only, first in
    ``sys.meta_path``: it lets the other finders find xarray and hands back their spec with a
    loader that runs xarray's own, then imports the accessor (and takes itself out)."""

    def __init__(self) -> None:
        self._finding = False

    def find_spec(self, name: str, path: object = None, target: object = None) -> object:
        if name != "xarray" or self._finding:
            return None
        self._finding = True
        try:
            spec = _find_spec(name)
        finally:
            self._finding = False
        if spec is not None and spec.loader is not None:
            spec.loader = _ThenAccessor(spec.loader, self)
        return spec


class _ThenAccessor(_Loader):
    """xarray's loader, then the accessor (:class:`_AccessorWithXarray`)."""

    def __init__(self, loader: _Loader, finder: _AccessorWithXarray) -> None:
        self.loader, self.finder = loader, finder

    def create_module(self, spec: object) -> object:
        return self.loader.create_module(spec)

    def exec_module(self, module: object) -> None:
        module.__spec__.loader = module.__loader__ = self.loader  # xarray's, for its resources
        self.loader.exec_module(module)
        if self.finder in _sys.meta_path:
            _sys.meta_path.remove(self.finder)
        _import_module(".accessor", __name__)


if "xarray" in _sys.modules:
    _import_module(".accessor", __name__)
else:
    _sys.meta_path.insert(0, _AccessorWithXarray())


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "__version__",
    "simulate",
    "Simulator",
    "Corrections",
    "ilc",
    "LearningLaw",
    "score",
    "estimators",
    "linearize",
    "scenario",
    "scenario_from_toml",
    "scenario_from_dataset",
    "Scenario",
    "RobotParameters",
    "ControllerParameters",
    "ModelComplexity",
    "Mounting",
    "Path",
    "PathLimits",
    "FlexarmError",
    "accelerometer",
    "batch",
    "controllers",
    "dynamics",
    "effects",
    "errors",
    "io",
    "kinematics",
    "learning",
    "metrics",
    "paths",
    "plugins",
    "schedulers",
]
