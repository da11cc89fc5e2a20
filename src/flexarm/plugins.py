"""Users' code in the loop: loading ``module:callable`` plugins and running them under a guard.

Estimators (:mod:`flexarm.estimators`) and controllers are plugins: a built-in name, a
``"module:callable"`` string or a Python callable. :func:`load` resolves one; modules are looked
up on ``sys.path`` with the current directory first, as ``python -m`` does, so a file
``mine.py`` beside the command line is found as ``mine:fn``. :func:`guard` runs a plugin's code
so that whatever goes wrong inside it (an exception, or a ``sys.exit``) becomes the caller's
one-line :class:`~flexarm.errors.FlexarmError` naming the plugin; Ctrl-C
(``KeyboardInterrupt``) still interrupts as usual.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import TypeVar

from .errors import FlexarmError, describe, shown

__all__ = ["load", "guard"]

T = TypeVar("T")


def load(
    spec: str | T,
    *,
    kind: str,
    builtins: Mapping[str, T],
    error: type[FlexarmError],
) -> tuple[str, T]:
    """``(name, plugin)`` for a built-in name, a ``"module:attr"`` string or a callable.

    Parameters
    ----------
    spec : str or callable
        A key of ``builtins``, ``"module:attr"`` (``attr`` may be dotted), or the plugin itself.
    kind : str
        What a plugin is, for messages (``"estimator"``, ``"controller"``).
    builtins : mapping
        The built-in plugins by name.
    error : FlexarmError subclass
        The error to raise.

    Raises
    ------
    error
        An unknown name, a malformed spec, a module that cannot be imported (the import's
        own message is included), a missing attribute, or one that is not callable.
    """
    if callable(spec):
        return getattr(spec, "__name__", None) or shown(spec), spec
    if not isinstance(spec, str):
        raise error(f"{kind} {shown(spec)}: must be a name, 'module:callable' or a callable")
    if spec in builtins:
        return spec, builtins[spec]
    if ":" not in spec:
        raise error(f"unknown {kind} {spec!r}; accepted: {', '.join(builtins)} or module:callable")
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise error(f"{kind} {spec!r}: expected 'module:callable'")
    try:
        with _cwd_on_path():
            module = importlib.import_module(module_name)
    except (Exception, SystemExit) as exc:  # ImportError, or what the module raises (or exits) on import
        why = f"sys.exit({shown(exc.code)})" if isinstance(exc, SystemExit) else describe(exc)
        raise error(f"{kind} {spec!r}: cannot import module {module_name!r} ({why}); {_where()}") from None
    obj: object = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise error(f"{kind} {spec!r}: module {module_name!r} has no attribute {attr!r}") from None
    if not callable(obj):
        raise error(f"{kind} {spec!r}: {attr!r} is a {type(obj).__name__}, not callable")
    return spec, obj  # type: ignore[return-value]


def _where() -> str:
    """Where an import was looked for, and on a worker how to make a module importable."""
    from .schedulers import IMPORT_HINT, worker_name

    worker = worker_name()
    if worker is None:
        return "looked in the current directory and on sys.path"
    return f"this happened on {worker}: {IMPORT_HINT}"


@contextlib.contextmanager
def _cwd_on_path() -> Iterator[None]:
    """The current directory first on ``sys.path`` while importing (as ``python -m`` has it)."""
    cwd = os.getcwd()
    if cwd in sys.path or "" in sys.path:
        yield
        return
    sys.path.insert(0, cwd)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.path.remove(cwd)


class guard:
    """Run a plugin's code; anything it raises becomes ``error`` naming ``what``.

    A context manager (``with guard(what, error): ...``). A
    :class:`~flexarm.errors.FlexarmError` passes unchanged; ``SystemExit`` (a plugin calling
    ``sys.exit``) and any other ``Exception`` become ``error(f"{what} ...")`` (the original
    chained); ``KeyboardInterrupt`` and other ``BaseException`` pass, so Ctrl-C interrupts.

    ``what`` may be a string or a function returning one, called only when something went
    wrong; a guard holds no state of its own, so a loop can make one and enter it at every
    call (the controller loop does, once per sample).

    Examples
    --------
    >>> with guard("estimator 'mine'", EstimatorError):  # doctest: +SKIP
    ...     est = f(inp)
    """

    __slots__ = ("what", "error")

    def __init__(self, what: str | Callable[[], str], error: type[FlexarmError]) -> None:
        self.what = what
        self.error = error

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: object) -> bool:
        if exc is None or isinstance(exc, FlexarmError) or not isinstance(exc, (Exception, SystemExit)):
            return False
        what = self.what() if callable(self.what) else self.what
        if isinstance(exc, SystemExit):
            raise self.error(f"{what} called sys.exit({shown(exc.code)})") from exc
        raise self.error(f"{what} raised {describe(exc)}") from exc
