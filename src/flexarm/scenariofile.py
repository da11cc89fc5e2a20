"""The scenario file: a complete :class:`~flexarm.scenarios.Scenario` as commented TOML, and back.

Written by :meth:`Scenario.to_toml` and ``flexarm info --toml``; read by
:func:`scenario_from_toml` and ``flexarm run --config``. The file follows the dataclasses
generically, so a field added to :class:`Scenario` or to one of its settings classes is in the
file without a change here:

- a plain field of the scenario (``name``, ``seed``, ``drift``, ...) is a top-level key;
- ``path`` is a name ``"A"``-``"D"``, a CSV file, or a table ``[path]`` of
  :func:`flexarm.paths.path_spec` (``kind = "cartesian"``, ``points``, ``durations``, ...);
- a settings object (``robot``, ``controller``, ``complexity``, each effect, ``model_error``,
  ``mounting``, ``limits``) is a table of its fields; a table of a field that may be ``None``
  (an effect) has a key ``on``: ``false`` means off (``None``), and the parameters written
  beside it are then checked but not used.

Keys and tables left out keep the values of the registered scenario that ``name`` names (with
``version``); ``name = "custom"`` starts from :class:`Scenario`'s defaults. A table of an effect
that is off in that scenario switches it on (from the effect's defaults) unless it says
``on = false``. The comments (units and meanings) come from the fields' own documentation:
the ``Attributes`` section of each class's docstring, or the parameter sets' field metadata.

The same data, as JSON, is the ``settings`` attribute of every run's dataset
(:func:`scenario_from_dataset` reads it back).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import types
import typing
from pathlib import Path as FilePath
from typing import Any

from . import __version__
from .errors import FlexarmError, InputFileError, shown
from .parameters import check_nesting, parse_toml, read_text_file
from .paths import get_path, path_spec
from .scenarios import _FIELD_TYPES, _OPTIONAL, REGISTRY, Scenario, _apply_overrides, _lookup

__all__ = [
    "to_toml",
    "scenario_data",
    "scenario_from_toml",
    "scenario_from_data",
    "scenario_from_dataset",
    "field_docs",
    "CUSTOM",
]

#: The ``name`` of a scenario that starts from :class:`Scenario`'s defaults, not the registry.
CUSTOM = "custom"
#: The key of an optional table that says whether the setting is on.
ON = "on"
#: Keys of the scenario itself that choose the starting point rather than change it.
_START = ("name", "version", "path")


# -- documentation of the fields (the comments of the file) -----------------------------------


def field_docs(cls: type) -> dict[str, str]:
    """One-line description (with the unit in brackets) of every field of a dataclass.

    Taken from the field's metadata (``doc`` and ``unit``, as the parameter sets have them) or
    else from the numpydoc ``Attributes`` section of the class docstring (``name : type`` lines,
    several names may share one entry). A field without either gets ``""``.
    """
    documented = _docstring_attributes(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if "doc" in f.metadata:
            out[f.name] = f"{f.metadata['doc']} [{f.metadata['unit']}]"
        else:
            out[f.name] = documented.get(f.name, "")
    return out


def _docstring_attributes(cls: type) -> dict[str, str]:
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    heading = [i for i, line in enumerate(lines[:-1]) if line.strip() == "Attributes"
               and set(lines[i + 1].strip()) == {"-"}]
    if not heading:
        return {}
    out: dict[str, str] = {}
    names: list[str] = []
    body = lines[heading[0] + 2:]
    for i, line in enumerate(body):
        if not line.strip():
            continue
        if not line.startswith((" ", "\t")):
            if i + 1 < len(body) and set(body[i + 1].strip()) == {"-"}:
                break  # the next section
            names = [n.strip() for n in line.split(" : ")[0].split(",")]
            continue
        for n in names:
            text = out.get(n, "")
            out[n] = (text + " " + line.strip()).strip().replace("``", "")
    return out


def _summary_line(cls: type) -> str:
    return inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].replace("\n", " ").replace("``", "")


# -- writing ----------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _table(obj: Any) -> dict[str, Any]:
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def scenario_data(sc: Scenario) -> dict[str, Any]:
    """The scenario as plain data (str, int, float, bool, lists, dicts): the scenario file's content.

    ``path`` is left out for a path assembled from segments by hand (it has no
    :func:`~flexarm.paths.path_spec`); every effect's table is complete, off ones included.
    """
    data: dict[str, Any] = {}
    for f in dataclasses.fields(Scenario):
        value = getattr(sc, f.name)
        if f.name == "path":
            spec = path_spec(value)
            if spec is not None:
                data["path"] = spec
        elif f.name in _FIELD_TYPES:
            cls = _FIELD_TYPES[f.name]
            table = {ON: value is not None} if f.name in _OPTIONAL else {}
            table.update(_table(value if value is not None else cls()))
            data[f.name] = table
        else:
            data[f.name] = _plain(value)
    return data


def to_toml(sc: Scenario) -> str:
    """The scenario as a complete, commented TOML scenario file (see the module docstring)."""
    import tomlkit  # writes comments and TOML's quoting; only the writer needs it

    data = scenario_data(sc)
    docs = field_docs(Scenario)
    spec = REGISTRY.get(f"{sc.name}-v{sc.version}")
    doc = tomlkit.document()
    for line in (
        f"flexarm scenario file (flexarm {__version__}): every setting of one run.",
        "Run it: flexarm run --config FILE.toml --out run.nc (command-line options override it);",
        'in Python: flexarm.scenario_from_toml("FILE.toml"). Format: docs/formats.md.',
        "Units in [brackets]. Keys or tables left out keep the values of the scenario 'name';",
        "an effect's table switches it on unless it says on = false.",
    ):
        doc.add(tomlkit.comment(line))
    if spec is not None:
        doc.add(tomlkit.comment(f"{sc.name}: {spec.description}"))
    if "path" not in data:
        doc.add(tomlkit.comment(f"path: {sc.path.name!r} was built from segments in Python and has "
                                "no file form; give it when loading (path=... or --path)."))
    doc.add(tomlkit.nl())
    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    _add_keys(doc, top, docs)
    for key, value in data.items():
        if not isinstance(value, dict):
            continue
        cls = _FIELD_TYPES.get(key)
        table = tomlkit.table()
        table.add(tomlkit.comment(docs.get(key, "")))
        if cls is not None:
            table.add(tomlkit.comment(_summary_line(cls)))
        entry_docs = field_docs(cls) if cls is not None else {}
        entry_docs[ON] = "true: on; false: off (the values below are then not used)"
        _add_keys(table, value, entry_docs)
        doc.add(key, table)
    return tomlkit.dumps(doc)


def _add_keys(container: Any, values: dict[str, Any], docs: dict[str, str]) -> None:
    """Add ``key = value`` lines with their documentation as aligned end-of-line comments."""
    import tomlkit

    items = {k: tomlkit.item(v) for k, v in values.items()}
    width = max((len(k) + 3 + len(item.as_string()) for k, item in items.items()), default=0)
    for k, item in items.items():
        container.add(k, item)
        if docs.get(k):
            item.comment(docs[k])
            item.trivia.comment_ws = " " * (width - len(k) - 3 - len(item.as_string()) + 2)


# -- reading ----------------------------------------------------------------------------------


def scenario_from_toml(source: str | os.PathLike, *, path: Any = None, **overrides: Any) -> Scenario:
    """Build the scenario a scenario file describes.

    Parameters
    ----------
    source : path-like or str
        A file (an ``os.PathLike``, or a str ending in ``.toml``) or the TOML text itself. A
        relative CSV path file in it is taken relative to the file's directory.
    path : str, dict or Path, optional
        The path, replacing the file's (needed when the file has none).
    **overrides
        Any option of :func:`flexarm.scenario` (``seed=``, ``ts=``, ``robot=``, ...), applied
        after the file.

    Raises
    ------
    InputFileError
        Missing or unreadable file, invalid TOML, unknown tables or keys, values of the wrong
        type, no path (file, table and key named).
    ParameterError, PathError, ScenarioError
        A value that breaks its rule (file and table named).
    """
    if isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source
                                           and source.lower().endswith(".toml")):
        file = FilePath(source)
        text, where, base_dir = read_text_file(file, "scenario file"), str(file), file.parent
    else:
        text, where, base_dir = str(source), "scenario file", None
    sc = scenario_from_data(parse_toml(text, where), where=where, base_dir=base_dir, path=path)
    return _apply_overrides(sc, overrides) if overrides else sc


def scenario_from_dataset(ds: Any) -> Scenario:
    """The scenario a run's dataset was made with (its ``settings`` attribute), e.g. to score it.

    Raises
    ------
    InputFileError
        The dataset has no usable ``settings`` (not a flexarm run, or one from before
        scenario files), or its path cannot be rebuilt (a CSV file that has moved).
    """
    where = f"run of scenario {ds.attrs.get('scenario', '?')}, path {ds.attrs.get('path', '?')}"
    try:
        data = json.loads(ds.attrs["settings"])
    except (KeyError, TypeError, ValueError):
        raise InputFileError(f"{where}: no 'settings' attribute with the run's scenario "
                             "(is it a flexarm run?)") from None
    except RecursionError:  # nested thousands deep: refused as too deep
        data = None
    return scenario_from_data(check_nesting(data, f"{where}, settings"), where=f"{where}, settings")


def scenario_from_data(data: dict[str, Any], *, where: str = "scenario data",
                       base_dir: str | os.PathLike | None = None, path: Any = None) -> Scenario:
    """Build a scenario from plain data as :func:`scenario_data` gives it (or a part of it).

    ``where`` starts every error message (a file name); ``base_dir`` is the directory relative
    CSV path files are taken from; ``path`` replaces the data's path. Raises as
    :func:`scenario_from_toml`.
    """
    if not isinstance(data, dict):
        raise InputFileError(f"{where}: must be a table of scenario settings, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(Scenario)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise InputFileError(f"{where}: unknown key(s) or table(s) {', '.join(unknown)}; "
                             f"accepted: {', '.join(names)}")
    hints = typing.get_type_hints(Scenario)
    base = _start(data, where, base_dir, path, hints)
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key in _START:
            continue
        if key in _FIELD_TYPES:
            changes[key] = _read_table(value, key, getattr(base, key), where)
        else:
            changes[key] = _convert(value, hints[key], f"{where}: {key}")
    return _build(lambda: dataclasses.replace(base, **changes), where)


def _start(data: dict[str, Any], where: str, base_dir: Any, path: Any, hints: dict[str, Any]) -> Scenario:
    """The scenario the data starts from: the registry entry (or custom defaults) on its path."""
    if "name" not in data:
        raise InputFileError(f"{where}: key 'name' missing: the scenario the file starts from "
                             f"({', '.join(sorted({s.name for s in REGISTRY.values()}))} or {CUSTOM!r})")
    name = _convert(data["name"], str, f"{where}: name")
    if path is not None:
        base_dir = None  # a path given by the caller is relative to the current directory
    else:
        if "path" not in data:
            raise InputFileError(f"{where}: no path: give one in the file (path = \"A\", a CSV "
                                 "file or a [path] table) or when loading it (path=..., --path)")
        path = data["path"]
        if not isinstance(path, (str, dict)):
            raise InputFileError(f"{where}: path = {shown(path)}: must be a name A-D, a CSV file or a table")
    the_path = _build(lambda: get_path(path, base_dir=base_dir), where)
    version = _convert(data["version"], hints["version"], f"{where}: version") if "version" in data else None
    if name == CUSTOM:
        return Scenario(CUSTOM, the_path, **({} if version is None else {"version": version}))
    spec = _build(lambda: _lookup(name if version is None else f"{name}-v{version}"), where)
    return Scenario(spec.name, the_path, version=spec.version, **spec.settings)


def _read_table(value: Any, key: str, current: Any, where: str) -> Any:
    """A settings object from its table, starting from ``current`` (or the class defaults)."""
    cls = _FIELD_TYPES[key]
    if not isinstance(value, dict):
        raise InputFileError(f"{where}: {key} must be a table [{key}], got {shown(value)}")
    table = dict(value)
    optional = key in _OPTIONAL
    on = _convert(table.pop(ON), bool, f"{where}: [{key}] {ON}") if optional and ON in table else True
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        accepted = ([ON] if optional else []) + names
        raise InputFileError(f"{where}: unknown key(s) {', '.join(unknown)} in [{key}]; "
                             f"accepted: {', '.join(accepted)}")
    changes = {k: _convert(v, hints[k], f"{where}: [{key}] {k}") for k, v in table.items()}
    start = current if current is not None else cls()
    obj = _build(lambda: dataclasses.replace(start, **changes), f"{where}: [{key}]")
    return obj if on else None


def _build(make: Any, where: str) -> Any:
    """``make()``, with the place prefixed to a flexarm error's message (same error class)."""
    try:
        return make()
    except FlexarmError as exc:
        raise type(exc)(f"{where}: {exc}") from None


def _convert(value: Any, hint: Any, label: str) -> Any:
    """``value`` as the annotated type (lists to tuples, ints to floats), or a one-line error."""
    ok, out = _match(value, hint)
    if not ok:
        raise InputFileError(f"{label} = {shown(value)}: must be {_describe(hint)}")
    return out


def _match(value: Any, hint: Any) -> tuple[bool, Any]:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(hint):
            ok, out = _match(value, option)
            if ok:
                return True, out
        return False, None
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            return False, None
        kinds = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(kinds) != len(value):
            return False, None
        matched = [_match(v, k) for v, k in zip(value, kinds)]
        return all(ok for ok, _ in matched), tuple(out for _, out in matched)
    if hint is bool:
        return isinstance(value, bool), value
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return ok, float(value) if ok else None
    if hint is str:
        return isinstance(value, str), value
    return False, None


#: How a value of each plain type is named in a message: (one, several).
_TYPE_NAMES = {bool: ("true or false", "booleans"), int: ("an integer", "integers"),
               float: ("a number", "numbers"), str: ("a string", "strings")}


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint) if h is not type(None))
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_TYPE_NAMES.get(args[0], ('', 'values'))[1]}"
        plural = _TYPE_NAMES[args[0]][1] if len(set(args)) == 1 and args[0] in _TYPE_NAMES else "values"
        return f"a pair [a, b] of {plural}" if len(args) == 2 else f"a list of {len(args)} {plural}"
    return _TYPE_NAMES.get(hint, (getattr(hint, "__name__", str(hint)),))[0]
