"""Exception classes of flexarm.

Every error that flexarm raises on purpose is a subclass of :class:`FlexarmError`, so a caller
can catch them all with one ``except`` clause; the command line turns each of them into a one-
or two-line message and exit status 2 (bad input) or 1 (a simulation that failed).

Each message says what was wrong, where (file, line, field, time) and what is accepted.
"""

from __future__ import annotations

import reprlib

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
    "shown",
    "describe",
    "one_line",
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


#: How much of a refused value a message echoes: a few elements of a sequence, a few levels of
#: nesting, the start of a long string (reprlib's abbreviations, "..." for the rest). A message
#: is one line that says what was wrong; a list of a million masses echoed in full made it 5 MB.
_SHOWN = reprlib.Repr()
_SHOWN.maxlevel = 3
_SHOWN.maxtuple = _SHOWN.maxlist = _SHOWN.maxarray = _SHOWN.maxdict = _SHOWN.maxset = 4
_SHOWN.maxfrozenset = _SHOWN.maxdeque = 4
_SHOWN.maxstring, _SHOWN.maxlong, _SHOWN.maxother = 160, 40, 160

#: The longest text of someone else's exception that a message quotes [characters].
_MESSAGE_CHARS = 300


def shown(value: object) -> str:
    """``repr(value)`` abbreviated for a one-line message (what every message that echoes a value uses).

    Examples
    --------
    >>> shown([1.0] * 1_000_000)
    '[1.0, 1.0, 1.0, 1.0, ...]'
    """
    try:
        text = _SHOWN.repr(value)
    except Exception:  # noqa: BLE001 (a value whose repr raises is still refused with a message)
        return f"<{type(value).__name__} object>"
    return " ".join(text.split()) if "\n" in text else text  # NumPy's repr of a 2-d array has lines


def describe(exc: BaseException) -> str:
    """``"Type: message"`` of someone else's exception on one line (a plugin's, a library's).

    The message's lines are joined with " | " and cut to a few hundred characters; an
    exception whose ``__str__`` itself raises is named by its type.
    """
    try:
        text = str(exc)
    except Exception:  # noqa: BLE001
        text = "(its message cannot be shown: its __str__ raised)"
    if not isinstance(text, str):  # pragma: no cover (str() returns a str)
        text = ""
    text = one_line(text)
    if len(text) > _MESSAGE_CHARS:
        text = text[: _MESSAGE_CHARS - 3] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def one_line(text: str) -> str:
    """``text`` on one line: its lines stripped and joined with " | " (a message quoting another's)."""
    return " | ".join(line.strip() for line in text.splitlines() if line.strip())
