"""Exception classes of flexarm.

Every error that flexarm raises on purpose is a subclass of :class:`FlexarmError`, so a caller
can catch them all with one ``except`` clause; the command line turns each of them into a one-
or two-line message and exit status 2 (bad input) or 1 (a simulation that failed).

Each message says what was wrong, where (file, line, field, time) and what is accepted.
"""

from __future__ import annotations

__all__ = [
    "FlexarmError",
    "ParameterError",
    "InputFileError",
    "WorkspaceError",
    "PathError",
    "ScenarioError",
    "SimulationError",
    "StudyError",
    "EstimatorError",
    "ControllerError",
    "ClusterError",
    "FlexarmWarning",
]


class FlexarmError(Exception):
    """Base class of all errors raised by flexarm."""

    #: Exit status of the command line for this kind of error (2: bad input).
    exit_status = 2


class ParameterError(FlexarmError, ValueError):
    """A parameter value violates its rule (names the field, the value and the rule)."""


class InputFileError(FlexarmError, ValueError):
    """An input file (TOML parameters, CSV path) is missing, unreadable or malformed."""


class WorkspaceError(FlexarmError, ValueError):
    """A tcp point lies outside the reachable annulus ``|l1 - l2| <= |P| <= l1 + l2``."""


class PathError(FlexarmError, ValueError):
    """A path is malformed: not increasing in time, outside the workspace or over its limits."""


class ScenarioError(FlexarmError, ValueError):
    """An unknown scenario name or an invalid scenario option."""


class SimulationError(FlexarmError, RuntimeError):
    """A simulation diverged (non-finite state or a joint deflection far beyond physical)."""

    exit_status = 1


class StudyError(FlexarmError, ValueError):
    """A batch study cannot be run as asked (e.g. its directory holds a different study)."""


class EstimatorError(FlexarmError, ValueError):
    """An estimator cannot be loaded, or returned something that is not an estimate."""


class ControllerError(FlexarmError, ValueError):
    """A controller cannot be loaded, or failed in the loop (names it, the sample and the problem)."""


class ClusterError(FlexarmError, RuntimeError):
    """The workers stopped serving a batch: a Dask cluster without worker for too long, its
    scheduler lost, a task that kills every worker it runs on, local worker processes that keep
    dying (finished runs stay recorded)."""

    exit_status = 1


class FlexarmWarning(UserWarning):
    """Something flexarm repaired on its own and the user should know (e.g. a damaged batch
    record that is computed again); the command line prints it as ``flexarm CMD: warning: ...``."""
