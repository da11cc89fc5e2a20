"""flexarm: simulator of a two-degrees-of-freedom flexible-joint industrial manipulator.

The front door::

    import flexarm
    ds = flexarm.simulate(flexarm.scenario("sim1", "A", seed=0))

returns an ``xarray.Dataset`` with the reference, the true motion and what the robot's sensors
measure (docs/model.md section 10). Importing flexarm compiles nothing; the simulation kernel compiles on
first use and is cached on disk. The estimators, the learning code and the batch machinery
(:mod:`flexarm.estimators`, :mod:`flexarm.learning`, :mod:`flexarm.batch`,
:mod:`flexarm.schedulers`, with :func:`score`, :func:`ilc`, :class:`LearningLaw`) are imported
on first use: a run needs none of them.
"""

#: The package version (also recorded in every output).
__version__ = "0.1.0"

from importlib import import_module as _import_module  # noqa: E402

from . import accelerometer, controllers, dynamics, effects, errors, io, kinematics, metrics, paths, plugins  # noqa: E402
from . import accessor  # noqa: E402, F401 (registers the ds.flexarm accessor; no matplotlib)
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
#: scipy.optimize and scipy.signal, batch and schedulers the process-pool machinery.
_LAZY = {
    "batch": None,
    "estimators": None,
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
