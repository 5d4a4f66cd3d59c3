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
as rcl applies it (checked against rclpy in test/test_param_files.py): every section that matches
the node (``/**``; ``/*`` for a node in the root namespace; its fully qualified name, the leading
``/`` optional, also nested under namespaces such as ``/:`` or ``/ns:``) contributes, a later section overrides an earlier one *per parameter* whatever
its kind, and files given later override earlier files. Values are YAML scalars (bool, int,
float, string) or lists of one such type, as rcl accepts them. Errors are :class:`ParamFileError`
naming the file, the section and the parameter; names rcl refuses (a nested name beginning with
``/``, ``//``, a section name ending in ``/`` such as ``/:`` itself) are errors here too. Wildcards
other than a whole ``/**`` or ``/*`` section (``/**/safety_gate``) are refused, though rcl takes them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

PARAMS_KEY = "ros__parameters"
_SCALARS = (bool, int, float, str)


class ParamFileError(ValueError):
    """A parameter file that rcl would refuse; the message names the file, the section and the parameter."""


def _fqn(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def read_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """(node name pattern, flat parameters) of every section of the file, in file order."""
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ParamFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ParamFileError(f"{path}: not a text file: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ParamFileError(f"{path}: not YAML: {_yaml_problem(exc)}") from exc
    if not isinstance(doc, dict) or not doc:
        raise ParamFileError(f"{path}: not a ROS parameter file (expected '<node>: {PARAMS_KEY}: ...')")
    sections: list[tuple[str, dict[str, Any]]] = []

    def walk(node: dict, prefix: str) -> None:
        for key, value in node.items():
            key = str(key)
            if prefix and key.startswith("/"):  # rcl: "Couldn't parse params file"
                raise ParamFileError(f"{path}: {prefix}: the nested name {key!r} must not begin with '/' "
                                     "(rcl refuses the file)")
            # rcl joins a namespace and a nested name with one '/': "/" + "safety_gate" is "/safety_gate"
            name = f"{prefix.rstrip('/')}/{key}" if prefix else _fqn(key)
            if "//" in name:
                raise ParamFileError(f"{path}: {name}: '//' in a node name (rcl refuses the file)")
            if not isinstance(value, dict):
                raise ParamFileError(f"{path}: {name}: expected a mapping with {PARAMS_KEY!r}, got "
                                     f"{type(value).__name__}")
            if PARAMS_KEY in value:
                if name.endswith("/"):  # "/:" itself, "/safety_gate/:"
                    raise ParamFileError(f"{path}: {name}: a node name must not end with '/' (rcl refuses the "
                                         f"file; for every node write '/**')")
                extra = [k for k in value if k != PARAMS_KEY]
                if extra:
                    raise ParamFileError(f"{path}: {name}: unexpected key(s) {extra} next to {PARAMS_KEY!r}")
                params = value[PARAMS_KEY]
                if params is None:
                    params = {}
                if not isinstance(params, dict):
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


def _flatten(params: dict, path: Path, section: str, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, path, section, name + "."))
        else:
            out[name] = _check_value(value, path, section, name)
    return out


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


def _matches(pattern: str, node_fqn: str) -> bool:
    """Whether a section applies to a node."""
    if pattern == "/**":
        return True
    if pattern == "/*":
        return node_fqn.count("/") == 1
    if "*" in pattern:
        raise ParamFileError(f"section {pattern!r}: only the wildcards '/**' and '/*' are supported here")
    return pattern == node_fqn


def node_parameters(paths: str | Path | list[str | Path], node: str) -> dict[str, Any]:
    """The flat parameters that node ``node`` (e.g. ``/safety_gate``) gets from the parameter file(s)."""
    node_fqn = _fqn(node)
    out: dict[str, Any] = {}
    for path in [paths] if isinstance(paths, (str, Path)) else list(paths):
        for pattern, params in read_sections(path):  # in file order: later sections win, per parameter
            try:
                if _matches(pattern, node_fqn):
                    out.update(params)
            except ParamFileError as exc:
                raise ParamFileError(f"{path}: {exc}") from None
    return out


__all__ = ["PARAMS_KEY", "ParamFileError", "node_parameters", "read_sections"]
