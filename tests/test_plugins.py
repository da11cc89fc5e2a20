"""Plugins: loading ``module:callable`` from the current directory, and the guard around them."""

from __future__ import annotations

import sys

import pytest

from flexarm import plugins
from flexarm.errors import ControllerError, EstimatorError, FlexarmError, ParameterError

BUILTINS = {"one": lambda: 1}


def load(spec):
    return plugins.load(spec, kind="thing", builtins=BUILTINS, error=EstimatorError)


def test_builtin_callable_and_module_attribute():
    assert load("one")[0] == "one"
    f = lambda: 2  # noqa: E731
    assert load(f) == ("<lambda>", f)
    name, obj = load("os.path:join")
    assert (name, obj) == ("os.path:join", __import__("os").path.join)


def test_module_in_the_current_directory_is_found(tmp_path, monkeypatch):
    (tmp_path / "flexarm_plugin_cwd_probe.py").write_text("def make():\n    return 42\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    name, make = load("flexarm_plugin_cwd_probe:make")
    assert make() == 42
    assert str(tmp_path) not in sys.path  # the search path is left as it was


@pytest.mark.parametrize("spec, match", [
    ("nope", "unknown thing 'nope'; accepted: one or module:callable"),
    ("no_such_module_xyz:f", "cannot import module 'no_such_module_xyz'"),
    ("os:no_such_attr", "has no attribute 'no_such_attr'"),
    ("os:sep", "is a str, not callable"),
    (":f", "expected 'module:callable'"),
    (3, "must be a name"),
])
def test_bad_specs(spec, match):
    with pytest.raises(EstimatorError, match=match):
        load(spec)


def test_a_module_that_fails_on_import_is_named(tmp_path, monkeypatch):
    (tmp_path / "flexarm_plugin_broken_probe.py").write_text("raise RuntimeError('boom')\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(EstimatorError, match="RuntimeError: boom"):
        load("flexarm_plugin_broken_probe:f")


@pytest.mark.parametrize("code, match", [(0, r"sys.exit\(0\)"), (3, r"sys.exit\(3\)"), ("bye", "sys.exit\\('bye'\\)")])
def test_guard_turns_sys_exit_into_the_named_error(code, match):
    with pytest.raises(ControllerError, match=f"controller 'c' called {match}"):
        with plugins.guard("controller 'c'", ControllerError):
            sys.exit(code)


def test_guard_names_exceptions_and_passes_flexarm_errors_and_ctrl_c():
    with pytest.raises(ControllerError, match="controller 'c' raised ZeroDivisionError") as info:
        with plugins.guard("controller 'c'", ControllerError):
            1 / 0
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    with pytest.raises(ParameterError):
        with plugins.guard("controller 'c'", ControllerError):
            raise ParameterError("own")
    with pytest.raises(KeyboardInterrupt):
        with plugins.guard("controller 'c'", ControllerError):
            raise KeyboardInterrupt
    assert issubclass(ControllerError, FlexarmError)


