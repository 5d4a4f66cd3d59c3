"""ROS 2 parameter files (``--params-file`` YAML) read without ROS, the way rcl applies them to a node.

One loader for the nodes' offline needs (the evaluation's safety gate, tests): a file maps node
names to ``ros__parameters``::

    /**:                       # every node
      ros__parameters:
        rss:
          ego:
            brake_min: 4.0     # -> parameter "rss.ego.brake_min"
    /safety_gate:              # this node only (also written "safety_gate:" or "/ns: safety_gate:")
      ros__parameters:
        rss:
          ego:
            brake_min: 3.0

:func:`node_parameters` returns the flat ``{dotted.name: value}`` that node ``/safety_gate`` gets,
as rclpy (Jazzy: rcl's YAML parser, then rclpy's matching) applies it, checked against rclpy and the
real safety_gate node in test/test_param_files.py:

* rcl keeps one *entry* per section name as written (nested names joined with one ``/``:
  ``/ns: safety_gate:`` is ``/ns/safety_gate``; ``safety_gate`` and ``/safety_gate`` are two
  entries), in the order each name first appears over all files; a name seen again (a later file)
  updates its entry's parameters in place, keeping the entry's place.
* An entry applies to the node when its name, with a leading ``/`` added if missing, matches the
  node's fully qualified name with each ``/*`` read as one namespace level or the node name and
  ``/**`` as any number of them (zero included): ``/**``, ``/**/safety_gate``, ``/**: safety_gate:``
  (the same), ``/*`` (a node in the root namespace), ``/*/safety_gate`` (not ``/safety_gate``).
* Every entry that applies contributes, in entry order, a later one overriding an earlier one *per
  parameter*, whatever its kind: specificity counts for nothing (``/**`` written after
  ``/safety_gate`` wins; a ``/safety_gate`` section in a later file does not beat a ``/**`` that an
  earlier file put after its own ``/safety_gate``).
* Within an entry (a section or parameter given twice, in one file or several), rcl keeps one value
  per type and rclpy takes the first type set in the order bool, integer, double, string, then
  arrays of them likewise: an integer and a later string leave the integer. YAML aliases are refused.

Values are YAML scalars (bool, int, float, string) or lists of one such type, as rcl accepts them.
Errors are :class:`ParamFileError` naming the file, the section and the parameter; names rcl
refuses are errors here too: a nested name beginning with ``/``, ``//``, a name ending in ``/``
(``/:`` itself), and a namespace or node name other than ``*``, ``**`` or letters, digits and ``_``
not beginning with a digit (``/safety_*``, ``/1ns/safety_gate``).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

PARAMS_KEY = "ros__parameters"
_SCALARS = (bool, int, float, str)
_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*", re.ASCII)  # rmw's node name / namespace token rules


class ParamFileError(ValueError):
    """A parameter file that rcl would refuse; the message names the file, the section and the parameter."""


def _fqn(name: str) -> str:
    return name if name.startswith("/") else "/" + name


class _Pairs:
    """A YAML mapping as rcl reads it: its (key, value) pairs in order, a key given twice kept twice."""

    def __init__(self, pairs) -> None:
        self.pairs = list(pairs)

    def keys(self) -> list:
        return [k for k, _ in self.pairs]


def _load(text: str):
    """The YAML document with every mapping a :class:`_Pairs`; a YAML alias (``*x``) raises, as rcl refuses it."""
    import yaml

    class Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                mark = self.peek_event().start_mark
                raise ParamFileError(f"line {mark.line + 1}: a YAML alias (rcl refuses the file: no aliases)")
            return super().compose_node(parent, index)

    def pairs(loader, node):
        out = []
        for k, v in node.value:
            key = loader.construct_object(k, deep=True)
            if isinstance(key, (list, _Pairs)):  # as SafeLoader: a list or a mapping is no key
                raise yaml.constructor.ConstructorError("while constructing a mapping", node.start_mark,
                                                        "found unhashable key", k.start_mark)
            out.append((key, loader.construct_object(v, deep=True)))
        return _Pairs(out)

    Loader.add_constructor("tag:yaml.org,2002:map", pairs)
    return yaml.load(text, Loader=Loader)  # noqa: S506 - SafeLoader's constructors, mappings as pairs


def read_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """(node name as rcl keeps it, flat parameters) of every section of the file, in file order.

    The name is the section's key, nested keys joined with one ``/`` (``/ns: safety_gate:`` gives
    ``/ns/safety_gate``); a top-level key keeps its leading ``/`` or its lack of one, as rcl does. A
    parameter given twice in a section has the value rcl keeps (:func:`_typed_values`).
    """
    return [(name, _values(_typed_values({}, pairs))) for name, pairs in _sections(path)]


def _sections(path: str | Path) -> list[tuple[str, list[tuple[str, Any]]]]:
    """(node name as rcl keeps it, flat (parameter, value) pairs in file order) of every section of the file."""
    import yaml

    path = Path(path)
    try:
        doc = _load(path.read_text())
    except ParamFileError as exc:
        raise ParamFileError(f"{path}: {exc}") from None
    except OSError as exc:
        raise ParamFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ParamFileError(f"{path}: not a text file: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ParamFileError(f"{path}: not YAML: {_yaml_problem(exc)}") from exc
    if not isinstance(doc, _Pairs) or not doc.pairs:
        raise ParamFileError(f"{path}: not a ROS parameter file (expected '<node>: {PARAMS_KEY}: ...')")
    sections: list[tuple[str, list[tuple[str, Any]]]] = []

    def walk(node: _Pairs, prefix: str) -> None:
        for key, value in node.pairs:
            key = str(key)
            if prefix and key.startswith("/"):  # rcl: "Couldn't parse params file"
                raise ParamFileError(f"{path}: {prefix}: the nested name {key!r} must not begin with '/' "
                                     "(rcl refuses the file)")
            # rcl joins a namespace and a nested name with one '/': "/" + "safety_gate" is "/safety_gate"
            name = f"{prefix.rstrip('/')}/{key}" if prefix else key
            if "//" in name:
                raise ParamFileError(f"{path}: {name}: '//' in a node name (rcl refuses the file)")
            if not isinstance(value, _Pairs):
                raise ParamFileError(f"{path}: {name}: expected a mapping with {PARAMS_KEY!r}, got "
                                     f"{type(value).__name__}")
            if PARAMS_KEY in value.keys():
                if name.endswith("/"):  # "/:" itself, "/safety_gate/:"
                    raise ParamFileError(f"{path}: {name}: a node name must not end with '/' (rcl refuses the "
                                         f"file; for every node write '/**')")
                extra = [k for k in value.keys() if k != PARAMS_KEY]
                problem = _name_problem(name)
                if problem is not None:
                    raise ParamFileError(f"{path}: {name}: {problem} (rcl refuses the file)")
                if extra:
                    raise ParamFileError(f"{path}: {name}: unexpected key(s) {extra} next to {PARAMS_KEY!r}")
                if len(value.pairs) > 1:
                    raise ParamFileError(f"{path}: {name}: {PARAMS_KEY} given twice (rcl refuses the file)")
                params = value.pairs[0][1]
                if params is None:
                    params = _Pairs([])
                if not isinstance(params, _Pairs):
                    raise ParamFileError(f"{path}: {name}: {PARAMS_KEY} must be a mapping")
                sections.append((name, _flatten(params, path, name)))
            else:
                walk(value, name)

    walk(doc, "")
    return sections


def _yaml_problem(exc) -> str:
    """A YAML error in one line: what is wrong and where (PyYAML's own message spans several lines)."""
    mark = getattr(exc, "problem_mark", None)
    what = " ".join(p for p in (getattr(exc, "context", None), getattr(exc, "problem", None)) if p)
    if not what:
        return " ".join(str(exc).split())
    return what + (f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else "")


def _flatten(params: _Pairs, path: Path, section: str, prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for key, value in params.pairs:
        name = f"{prefix}{key}"
        if isinstance(value, _Pairs):
            out += _flatten(value, path, section, name + ".")
        else:
            out.append((name, _check_value(value, path, section, name)))
    return out


def _kind(value) -> int:
    """rclpy's order of a parameter's typed slots: bool, integer, double, string, then arrays of them likewise."""
    if isinstance(value, list):
        return len(_SCALARS) + _kind(value[0])
    return next(k for k, t in enumerate(_SCALARS) if isinstance(value, t))  # bool before int: True is an int


def _typed_values(entry: dict[str, dict[int, Any]], pairs: list[tuple[str, Any]]) -> dict[str, dict[int, Any]]:
    """Set ``pairs`` into ``entry`` (parameter -> {kind: value}) as rcl sets them into an entry's variants: a value
    replaces the one of its own kind only (an integer after a string leaves both)."""
    for name, value in pairs:
        entry.setdefault(name, {})[_kind(value)] = value
    return entry


def _values(entry: dict[str, dict[int, Any]]) -> dict[str, Any]:
    """The value rclpy takes from each variant of an entry: its first kind set, in :func:`_kind`'s order."""
    return {name: kinds[min(kinds)] for name, kinds in entry.items()}


def _check_value(value, path: Path, section: str, name: str):
    where = f"{path}: {section}: parameter {name}"
    if isinstance(value, _SCALARS):
        return value
    if isinstance(value, list):
        if not value:
            raise ParamFileError(f"{where}: an empty list has no type (rcl refuses it)")
        kinds = {bool if isinstance(v, bool) else type(v) for v in value}
        if len(kinds) != 1 or not kinds <= set(_SCALARS):
            raise ParamFileError(f"{where}: a list must hold one type of bool, int, float or string, got "
                                 f"{sorted(k.__name__ for k in kinds)}")
        return list(value)
    raise ParamFileError(f"{where}: expected a bool, int, float, string or list of one of them, got "
                         f"{'null' if value is None else type(value).__name__}")


def _name_problem(name: str) -> str | None:
    """Why rcl refuses the section name ``name`` (its ``_validate_name``); None when it takes it."""
    if name in ("/**", "/*"):
        return None
    namespace, _, node = name.rpartition("/")
    for token in _fqn(namespace).split("/")[1:] if namespace else ():
        if token not in ("*", "**") and not _NAME_TOKEN.fullmatch(token):
            return (f"the namespace {token!r} is not '*', '**' or letters, digits and '_' not beginning with a "
                    "digit")
    if node not in ("*", "**") and not _NAME_TOKEN.fullmatch(node):
        return f"the node name {node!r} is not '*', '**' or letters, digits and '_' not beginning with a digit"
    return None


def _matches(name: str, node_fqn: str) -> bool:
    """Whether the entry ``name`` applies to the node ``node_fqn``: rclpy's rule, a leading '/' added, then
    each '/*' read as the regular expression '(/\\w+)' (so '/**' is '(/\\w+)*'), matched against the whole
    fully qualified node name. ``name`` holds only letters, digits, '_', '/' and whole '*' or '**' levels (:func:`_name_problem`)."""
    return re.fullmatch(_fqn(name).replace("/*", r"(/\w+)"), node_fqn, re.ASCII) is not None


def node_parameters(paths: str | Path | list[str | Path], node: str) -> dict[str, Any]:
    """The flat parameters that node ``node`` (e.g. ``/safety_gate``) gets from the parameter file(s)."""
    node_fqn = _fqn(node)
    entries: dict[str, dict[str, dict[int, Any]]] = {}  # rcl's: name -> variants, in order of first appearance
    for path in [paths] if isinstance(paths, (str, Path)) else list(paths):
        for name, pairs in _sections(path):
            _typed_values(entries.setdefault(name, {}), pairs)  # a name seen again keeps its entry's place
    out: dict[str, Any] = {}
    for name, entry in entries.items():  # in entry order: a later entry wins, per parameter
        if _matches(name, node_fqn):
            out.update(_values(entry))
    return out


__all__ = ["PARAMS_KEY", "ParamFileError", "node_parameters", "read_sections"]
