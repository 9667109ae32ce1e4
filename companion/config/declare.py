"""One declaration per parameter: default, bounds, unit and description, from which a YAML file is validated
(by pydantic-core, the validation engine of pydantic v2), its errors are written and its documentation is
checked.

A settings class is a frozen dataclass; each field is declared once::

    @dataclass(frozen=True)
    class Timing:
        control_rate_hz: float = param(250.0, gt=0.0, le=1000.0, unit="Hz", doc="one telemetry period")
        mode: str = param("px4", choices=("px4", "ardupilot"), doc="...")
        q_diag: tuple[float, float] = param(REQUIRED, gt=0.0, doc="each item in the range")

``param`` without a default makes the key required. ``key="a.b"`` places a field elsewhere in its section's
YAML (``key=""`` on a nested dataclass flattens it into the parent). ``internal()`` marks a field that no
file sets (filled by the loader). A dataclass owned by code that must not import this module (the pure core)
is declared from outside with :func:`declare`.

:class:`Schema` builds the YAML shape from the declarations; :meth:`Schema.load` reads a file (and the file it
names as ``base:``, so that an override file holds only the keys that differ), applies ``--set key=value``,
validates everything at once and raises one :class:`ConfigError` naming, for every problem, the file, the YAML
line and column, the dotted key, the value and the allowed range (a misspelt key reports the unknown key and
the missing one together).

This file exists twice, byte for byte: ``companion/config/declare.py`` and ``sim_vehicle/declare.py`` (the
bundled vehicle never imports ``companion``); ``tests/test_config_declare.py`` checks that they are equal.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, get_args, get_origin

import yaml

class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()  # a param without a default: the key is required
BASE_KEY = "base"  # an override file names the file it is layered over
_PARAM = "declare.param"
_SECTION = "declare.section"
_INTERNAL = "declare.internal"


# --------------------------------------------------------------------------------------------- errors


@dataclass(frozen=True)
class Problem:
    file: str
    key: str
    value: Any
    problem: str
    allowed: str = ""
    line: int | None = None  # 1-based
    column: int | None = None

    def text(self, with_file: bool = True) -> str:
        where = f"{self.file}:{self.line}:{self.column}" if self.line is not None else self.file
        msg = f"{where}: " if with_file else ""
        msg += f"{self.key} = {self.value!r}: {self.problem}"
        if self.allowed:
            msg += f" (allowed: {self.allowed})"
        return msg


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, unknown or out of range.

    ``file``, ``key``, ``value``, ``problem``, ``allowed`` describe the first problem; ``problems`` holds all
    of them (one line: ``; `` between them)."""

    def __init__(self, file: str | Path, key: str = "", value: Any = None, problem: str = "", allowed: str = "",
                 *, problems: Iterable[Problem] = ()) -> None:
        probs = list(problems) or [Problem(str(file), key, value, problem, allowed)]
        first = probs[0]
        self.file, self.key, self.value, self.problem, self.allowed = (
            first.file, first.key, first.value, first.problem, first.allowed)
        self.problems = probs
        parts = [first.text()]
        for p in probs[1:]:
            parts.append(p.text(with_file=(p.file != first.file or p.line is not None)))
        super().__init__("; ".join(parts))


# ------------------------------------------------------------------------------------------ declaring


@dataclass(frozen=True)
class Param:
    """One parameter: default (or REQUIRED), bounds (for a vector: of each item), choices, unit, description."""

    default: Any = REQUIRED
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[str, ...] | None = None
    unit: str = ""
    doc: str = ""
    key: str | None = None
    what: str = ""  # what a string names ("a file path"), for messages

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


@dataclass(frozen=True)
class SectionSpec:
    """Where a nested dataclass lives in its parent's YAML (``key=""``: flattened into the parent)."""

    key: str | None = None
    doc: str = ""


class _Internal:
    pass


INTERNAL = _Internal()


def param(default: Any = REQUIRED, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
          lt: float | None = None, choices: Iterable[str] | None = None, unit: str = "", doc: str = "",
          key: str | None = None, what: str = "") -> Any:
    """A dataclass field declared as a configuration parameter (see the module docstring)."""
    p = Param(default, ge, gt, le, lt, tuple(choices) if choices is not None else None, unit, doc, key, what)
    if default is REQUIRED:
        return dataclasses.field(metadata={_PARAM: p})
    return dataclasses.field(default=default, metadata={_PARAM: p})


def section(cls: type, *, key: str | None = None, doc: str = "", required: bool = False) -> Any:
    """A nested settings dataclass (defaults from its own declarations unless ``required``)."""
    if required:
        return dataclasses.field(metadata={_SECTION: SectionSpec(key, doc)})
    return dataclasses.field(default_factory=cls, metadata={_SECTION: SectionSpec(key, doc)})


def internal(default: Any = None, **kw: Any) -> Any:
    """A field no file sets: the loader fills it (the file's path, a key read from a key file)."""
    return dataclasses.field(default=default, metadata={_INTERNAL: True}, **kw)


_DECLARED: dict[type, dict[str, Param | SectionSpec | _Internal]] = {}


def declare(cls: type, **fields: Param | SectionSpec | _Internal) -> type:
    """Declare the parameters of a dataclass that cannot carry them itself (the core's spec types)."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(fields) - names
    if unknown:
        raise TypeError(f"declare({cls.__name__}): no fields {sorted(unknown)}")
    _DECLARED[cls] = dict(fields)
    return cls


def _declaration(cls: type, f: dataclasses.Field) -> Param | SectionSpec | _Internal | None:
    table = _DECLARED.get(cls)
    if table is not None:
        return table.get(f.name)
    if f.metadata.get(_INTERNAL):
        return INTERNAL
    return f.metadata.get(_PARAM) or f.metadata.get(_SECTION)


# ------------------------------------------------------------------------------------ the YAML shape


@dataclass(frozen=True)
class Leaf:
    path: tuple[str, ...]  # where in the YAML file
    attrs: tuple[str, ...]  # where in the dataclass tree
    param: Param
    type: Any  # the Python annotation

    @property
    def dotted(self) -> str:
        return ".".join(self.path)

    def _kind(self) -> tuple[str, Any, bool, int | None]:
        """(base kind, item type, optional, vector length)."""
        t, optional = self.type, False
        if get_origin(t) in (typing.Union, types.UnionType):
            args = [a for a in get_args(t) if a is not type(None)]
            optional, t = True, args[0]
        if get_origin(t) is tuple:
            args = get_args(t)
            return "vector", args[0], optional, len(args)
        if get_origin(t) is Literal:
            return "choice", t, optional, None
        return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(t, "other"), t, optional, None

    @property
    def choices(self) -> tuple[str, ...] | None:
        if self.param.choices is not None:
            return self.param.choices
        kind, t, _, _ = self._kind()
        return tuple(get_args(t)) if kind == "choice" else None

    def range_text(self) -> str:
        p = self.param
        kind, item, _, _ = self._kind()
        if kind == "vector":
            kind = "integer" if item is int else "number"
        if kind not in ("number", "integer"):
            return ""
        fmt = (lambda b: str(int(b))) if kind == "integer" else (lambda b: repr(float(b)))
        lo, lo_open = (p.gt, True) if p.gt is not None else (p.ge, False)
        hi, hi_open = (p.lt, True) if p.lt is not None else (p.le, False)
        lo_s, lo_b = ("-inf", "(") if lo is None else (fmt(lo), "(" if lo_open else "[")
        hi_s, hi_b = ("inf", ")") if hi is None else (fmt(hi), ")" if hi_open else "]")
        return f"{lo_b}{lo_s}, {hi_s}{hi_b}"

    def allowed(self, sep: str = ", ") -> str:
        """The allowed values, as error messages (``sep`` ", ") and the documentation (" | ") write them."""
        kind, item, optional, n = self._kind()
        choices = self.choices
        if choices is not None:
            text = sep.join(choices)
        elif kind == "boolean":
            text = sep.join(("true", "false"))
        elif kind == "string":
            text = self.param.what or "a string"
        elif kind == "vector":
            text = (f"[x0, ..., x{n - 1}] with each x in {self.range_text()}" if sep == ", "
                    else f"{n} numbers, each in {self.range_text()}")
        else:
            text = self.range_text()
        return f"{text}{sep}null" if optional and sep != ", " else (f"{text}, or null" if optional else text)

    def core_schema(self) -> dict:
        """The pydantic-core schema of this key's value (strict: no string-to-number coercion)."""
        p = self.param
        kind, item, optional, n = self._kind()
        bounds = {k: v for k, v in (("ge", p.ge), ("gt", p.gt), ("le", p.le), ("lt", p.lt)) if v is not None}

        def number(t: Any) -> dict:
            if t is int:
                return {"type": "int", "strict": True, **bounds}
            return {"type": "float", "strict": True, "allow_inf_nan": False, **bounds}

        if self.choices is not None:
            schema: dict = {"type": "literal", "expected": list(self.choices)}
        elif kind == "vector":
            schema = {"type": "list", "items_schema": number(item), "min_length": n, "max_length": n, "strict": True}
        elif kind in ("number", "integer"):
            schema = number(item)
        elif kind in ("boolean", "string"):
            schema = {"type": {"boolean": "bool", "string": "str"}[kind], "strict": True}
        else:
            schema = {"type": "any"}
        return {"type": "nullable", "schema": schema} if optional else schema


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


class Schema:
    """The YAML shape of a dataclass tree: its leaves, their keys, and a validator for them."""

    def __init__(self, root: type, *, ignore: Iterable[str] = (), search: Iterable[str | Path] = ()) -> None:
        self.root = root
        self.search = tuple(Path(p) for p in search)  # folders a relative ``base:`` is also looked up in
        self.leaves: list[Leaf] = []
        self.ignored = tuple(ignore)  # top-level keys that belong to another reader
        self._walk(root, (), ())
        self.by_path = {lf.path: lf for lf in self.leaves}
        self.by_attr = {lf.attrs: lf for lf in self.leaves}
        if len(self.by_path) != len(self.leaves):
            raise TypeError(f"{root.__name__}: two parameters at one YAML key")
        self.tree: dict = {}
        for lf in self.leaves:
            node = self.tree
            for k in lf.path[:-1]:
                node = node.setdefault(k, {})
                if not isinstance(node, dict):
                    raise TypeError(f"{root.__name__}: {lf.dotted} is below a parameter")
            node[lf.path[-1]] = lf
        self._validator: Any = None

    def _walk(self, cls: type, path: tuple[str, ...], attrs: tuple[str, ...]) -> None:
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            decl = _declaration(cls, f)
            if decl is INTERNAL:
                continue
            t = hints[f.name]
            if dataclasses.is_dataclass(t):
                sec = decl if isinstance(decl, SectionSpec) else SectionSpec()
                key = f.name if sec.key is None else sec.key
                sub = path + tuple(k for k in key.split(".") if k)
                self._walk(t, sub, attrs + (f.name,))
                continue
            if not isinstance(decl, Param):
                raise TypeError(f"{cls.__name__}.{f.name}: not declared (param(), section() or internal())")
            key = f.name if decl.key is None else decl.key
            self.leaves.append(Leaf(path + tuple(key.split(".")), attrs + (f.name,), decl, t))

    # -- the pydantic-core validator, built on first use
    def _schema(self, node: dict) -> tuple[dict, bool]:
        """(typed-dict schema of one YAML mapping, whether every key under it is optional)."""
        fields: dict[str, Any] = {}
        all_optional = True
        for k, v in node.items():
            if isinstance(v, Leaf):
                schema = v.core_schema()
                if not v.param.required:
                    default = list(v.param.default) if isinstance(v.param.default, tuple) else v.param.default
                    schema = {"type": "default", "schema": schema, "default": default}
                fields[k] = {"type": "typed-dict-field", "schema": schema, "required": v.param.required}
                all_optional &= not v.param.required
            else:
                sub, opt = self._schema(v)
                if opt:  # an absent section is an empty one: every key its default
                    sub = {"type": "default", "schema": sub, "default_factory": dict, "validate_default": True}
                fields[k] = {"type": "typed-dict-field", "schema": sub, "required": not opt}
                all_optional &= opt
        return {"type": "typed-dict", "fields": fields, "extra_behavior": "forbid", "strict": True}, all_optional

    @property
    def validator(self) -> Any:
        if self._validator is None:
            from pydantic_core import SchemaValidator

            tree = dict(self.tree)
            for k in self.ignored:
                tree.setdefault(k, Leaf((k,), (), Param(None), Any))
            self._validator = SchemaValidator(self._schema(tree)[0])
        return self._validator

    # -- reading
    def known_keys(self, path: tuple[str, ...]) -> list[str]:
        node: Any = self.tree
        for k in path:
            node = node.get(k) if isinstance(node, dict) else None
        keys = sorted(node) if isinstance(node, dict) else []
        if not path:
            keys = sorted(set(keys) | set(self.ignored) | {BASE_KEY})
        return keys

    def defaults(self) -> Any:
        """The root dataclass built from the declared defaults alone (every key optional)."""
        return self.build({lf.path: lf.param.default for lf in self.leaves if not lf.param.required})

    def build(self, values: Mapping[tuple[str, ...], Any], cls: type | None = None, attrs: tuple[str, ...] = ()) -> Any:
        """The dataclass tree from validated leaf values (by YAML path)."""
        cls = cls or self.root
        by_attr = self.by_attr
        hints = _hints(cls)
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            a = attrs + (f.name,)
            t = hints[f.name]
            if dataclasses.is_dataclass(t) and _declaration(cls, f) is not INTERNAL:
                kw[f.name] = self.build(values, t, a)
            elif a in by_attr and by_attr[a].path in values:
                v = values[by_attr[a].path]
                kw[f.name] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)

    def load(self, path: str | Path | None, *, sets: Iterable[str] = (), data: Mapping | None = None,
             label: str = "") -> Any:
        """Validate ``path`` (layered over its ``base:``, then ``--set``) into the root dataclass.

        ``path`` None: the declared defaults with ``sets`` applied. Raises ConfigError."""
        doc = Document.read(path, self.search) if path is not None else Document.empty(label or "<defaults>")
        if data is not None:
            doc = Document(doc.file, dict(data), {})
        for s in sets:
            doc.apply_set(s)
        return self.validate(doc)

    def validate(self, doc: "Document") -> Any:
        from pydantic_core import ValidationError

        data = self._normalise(doc.data, self.tree)
        try:
            dump = self.validator.validate_python(data)
        except ValidationError as exc:
            raise ConfigError(doc.file, problems=self._problems(doc, exc)) from None
        values: dict[tuple[str, ...], Any] = {}
        for lf in self.leaves:
            node: Any = dump
            for k in lf.path:
                node = node[k]
            values[lf.path] = node
        return self.build(values)

    def _normalise(self, data: Any, node: dict) -> Any:
        """A section written as ``key:`` with nothing under it (null) is an empty section."""
        if not isinstance(data, dict):
            return data
        out = {}
        for k, v in data.items():
            if k == BASE_KEY and node is self.tree:
                continue
            sub = node.get(k)
            if isinstance(sub, dict):
                out[k] = self._normalise({} if v is None else v, sub)
            else:
                out[k] = v
        return out

    def _problems(self, doc: "Document", exc: Any) -> list[Problem]:
        out: list[tuple[int, Problem]] = []
        for e in exc.errors(include_url=False):
            loc = tuple(e["loc"])
            names = tuple(str(x) for x in loc if not isinstance(x, int))
            key = "".join(f"[{x}]" if isinstance(x, int) else (f".{x}" if i else str(x)) for i, x in enumerate(loc))
            leaf = self.by_path.get(names)
            kind, value = e["type"], e.get("input")
            rank = 2
            if kind == "extra_forbidden":
                problem, allowed, rank = "unknown key", ", ".join(self.known_keys(names[:-1])), 0
            elif kind == "missing":
                problem, value, rank = "required key is missing", None, 1
                allowed = leaf.allowed() if leaf else "a mapping of keys"
            elif kind in ("model_type", "dict_type"):
                problem, allowed = "must be a mapping", "a mapping of keys"
            elif leaf is None:
                problem, allowed = e["msg"], ""
            else:
                problem, allowed = _problem_text(kind, leaf, e), leaf.allowed()
            file, line, col = doc.locate(names if kind != "missing" else names[:-1])
            out.append((rank, Problem(file, key, value, problem, allowed, line, col)))
        out.sort(key=lambda rp: rp[0])
        return [p for _, p in out]


def _problem_text(kind: str, leaf: Leaf, e: Mapping) -> str:
    k, item, optional, n = leaf._kind()
    if leaf.choices is not None:
        return "unknown choice" if isinstance(e.get("input"), str) else "must be a string"
    if kind in ("list_type", "too_short", "too_long", "tuple_type"):
        return f"must be a list of {n} numbers"
    if kind == "finite_number":
        return "must be finite"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return "out of range"
    if kind.startswith("int") or (k == "vector" and item is int and kind.startswith("float")):
        return "must be an integer"
    if kind.startswith("float"):
        return "must be a number"
    if kind.startswith("bool"):
        return "must be a boolean"
    if kind.startswith("string"):
        what = leaf.param.what or "a string"
        return f"must be {what} or null" if optional else f"must be {what}"
    return str(e.get("msg", kind))


# -------------------------------------------------------------------------------- files and layering


class Document:
    """A YAML mapping with where each key came from (file, line, column), layered over its ``base:``."""

    def __init__(self, file: str, data: dict, marks: dict) -> None:
        self.file = file
        self.data = data
        self.marks = marks  # key path -> (file, line, column): line and column 1-based, None for --set

    @classmethod
    def empty(cls, label: str) -> "Document":
        return cls(label, {}, {})

    @classmethod
    def read(cls, path: str | Path, search: tuple[Path, ...] = (), _seen: tuple[str, ...] = ()) -> "Document":
        """Read ``path``; a relative ``base:`` is looked up in its folder, then in the ``search`` folders."""
        path = Path(path)
        f = str(path)
        data, marks = read_yaml_mapping(path)
        doc = cls(f, data, {k: (f, *v) for k, v in marks.items()})
        base = data.get(BASE_KEY)
        if base is None:
            return doc
        if not isinstance(base, str) or not base.strip():
            raise ConfigError(f, BASE_KEY, base, "must be a file path", "a YAML file of the same kind, relative to "
                              "this file's folder, that this file is layered over")
        bp = Path(base) if Path(base).is_absolute() else path.parent / base
        for folder in search:
            if not bp.exists() and not Path(base).is_absolute() and (folder / base).exists():
                bp = folder / base
        if str(bp.resolve()) in _seen + (str(path.resolve()),):
            raise ConfigError(f, BASE_KEY, base, "files name each other as base", "a chain of files without a loop")
        try:
            under = cls.read(bp, search, _seen + (str(path.resolve()),))
        except ConfigError as exc:
            if exc.key != "<file>":
                raise
            raise ConfigError(f, BASE_KEY, base, f"the base file {str(bp)!r}: {exc.problem}",
                              "a YAML file of the same kind, relative to this file's folder or "
                              + ", ".join(map(str, search or ("-",)))) from None
        under.layer(doc)
        under.file = f
        return under

    def layer(self, top: "Document") -> None:
        """Put ``top``'s keys over these (mappings merge key by key; anything else replaces)."""

        def merge(dst: dict, src: dict, path: tuple[str, ...]) -> None:
            for k, v in src.items():
                p = path + (k,)
                if isinstance(v, dict) and isinstance(dst.get(k), dict):
                    merge(dst[k], v, p)
                else:
                    dst[k] = v
                    for q in [q for q in self.marks if q[: len(p)] == p]:
                        del self.marks[q]

        merge(self.data, top.data, ())
        self.marks.update(top.marks)

    def apply_set(self, assignment: str) -> None:
        """``key.path=value``: the value is read as YAML (1.5, true, null, [1, 2], text)."""
        label = f"--set {assignment}"
        key, sep, text = assignment.partition("=")
        names = tuple(key.strip().split("."))
        if not sep or not all(names):
            raise ConfigError(label, key, assignment, "not a key.path=value assignment", "key.path=value")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            raise ConfigError(label, key, text, f"not a YAML value: {_yaml_problem(exc)}", "a YAML scalar or list")
        node = self.data
        for i, k in enumerate(names[:-1]):
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(label, ".".join(names[: i + 1]), nxt, "is not a section", "a key.path into sections")
            node = nxt
        node[names[-1]] = value
        for q in [q for q in self.marks if q[: len(names)] == names]:
            del self.marks[q]
        self.marks[names] = (label, None, None)

    def locate(self, path: tuple[str, ...]) -> tuple[str, int | None, int | None]:
        """The file, line and column of ``path`` (or of the nearest section above it that has one)."""
        for i in range(len(path), 0, -1):
            m = self.marks.get(path[:i])
            if m is not None:
                return m
        return self.file, None, None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """One line for a YAML parse error: where (1-based line and column) and what."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if mark is not None and problem:
        return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
    first = str(exc).splitlines()
    return first[0] if first else "parse error"


def read_yaml_mapping(path: str | Path) -> tuple[dict, dict]:
    """A YAML file (``yaml.safe_load`` rules) whose top level is a mapping, and the line and column (1-based)
    of every key in it, by key path."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(path, "<file>", str(path), "file not found", "an existing, readable YAML file") from None
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror or exc}",
                          "an existing, readable YAML file") from None
    try:
        loader = yaml.SafeLoader(text)
        try:
            node = loader.get_single_node()
            data = loader.construct_document(node) if node is not None else None
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        raise ConfigError(path, "<file>", str(path), f"not valid YAML: {_yaml_problem(exc)}", "YAML (safe_load)") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, "<top>", type(data).__name__, "top level must be a mapping", "a mapping of keys")
    marks: dict = {}

    def walk(n: Any, p: tuple) -> None:
        if isinstance(n, yaml.MappingNode):
            for kn, vn in n.value:
                if isinstance(kn, yaml.ScalarNode):
                    q = p + (kn.value,)
                    marks[q] = (kn.start_mark.line + 1, kn.start_mark.column + 1)
                    walk(vn, q)

    if node is not None:
        walk(node, ())
    return data, marks


def load_yaml_mapping(path: str | Path) -> dict:
    """Read a YAML file with ``yaml.safe_load`` and require a mapping at the top."""
    return read_yaml_mapping(path)[0]


# ------------------------------------------------------------------------------------- documentation


def doc_head(leaf: Leaf) -> str:
    """What the comment of a key must say: ``[unit] allowed`` (``allowed`` alone without a unit)."""
    return f"[{leaf.param.unit}] {leaf.allowed(' | ')}" if leaf.param.unit else leaf.allowed(" | ")


def _split_comment(rest: str) -> tuple[str, str | None]:
    """``value  # comment`` -> (value, comment); a # inside quotes is part of the value."""
    quote = None
    for i, ch in enumerate(rest):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or rest[i - 1] in " \t"):
            return rest[:i].rstrip(), rest[i + 1:].strip()
    return rest.rstrip(), None


def key_lines(text: str) -> list[tuple[int, tuple[str, ...], str, str | None]]:
    """(line index, key path, value text, comment) of every ``key: value`` line of a block-style YAML file."""
    import re

    out = []
    stack: list[tuple[int, str]] = []
    for i, line in enumerate(text.splitlines()):
        m = re.match(r"^(\s*)([A-Za-z_][\w-]*):(\s.*|)$", line)
        if not m:
            continue
        indent = len(m.group(1))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = tuple(k for _, k in stack) + (m.group(2),)
        value, comment = _split_comment(m.group(3))
        out.append((i, path, value.strip(), comment))
        stack.append((indent, m.group(2)))
    return out


def undocumented(schema: Schema, text: str, *, complete: bool) -> list[str]:
    """Keys of ``text`` whose comment lacks ``[unit] allowed`` (and, if ``complete``, leaves missing from it)."""
    problems = []
    seen = set()
    for _, path, _, comment in key_lines(text):
        leaf = schema.by_path.get(path)
        if leaf is None:
            continue
        seen.add(path)
        if comment is None or doc_head(leaf) not in comment:
            problems.append(f"{leaf.dotted}: comment {comment!r} lacks {doc_head(leaf)!r}")
    if complete:
        problems += [f"{lf.dotted}: not in the file" for lf in schema.leaves if lf.path not in seen]
    return problems


def document(schema: Schema, text: str, *, width: int = 118, column: int = 37) -> str:
    """``text`` with the comment of every declared key rewritten from its declaration (values untouched;
    comment lines that continued a rewritten comment are dropped, other comments kept)."""
    import textwrap

    lines = text.splitlines()
    by_line = {i: (path, value) for i, path, value, _ in key_lines(text)}
    out: list[str] = []
    key_indent: int | None = None  # the indentation of the key line just rewritten
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        if key_indent is not None and stripped.startswith("#") and len(line) - len(stripped) > key_indent:
            continue  # a continuation of the comment we rewrote
        key_indent = None
        hit = by_line.get(i)
        leaf = schema.by_path.get(hit[0]) if hit else None
        if leaf is None:
            out.append(line)
            continue
        indent = line[: len(line) - len(stripped)]
        code = f"{indent}{hit[0][-1]}: {hit[1]}".rstrip()
        col = max(column, len(code) + 2)
        comment = doc_head(leaf) + (f": {leaf.param.doc}" if leaf.param.doc else "")
        chunks = textwrap.wrap(comment, max(40, width - col - 2)) or [""]
        out.append(code.ljust(col) + "# " + chunks[0])
        out += [" " * col + "#   " + c for c in chunks[1:]]
        key_indent = len(indent)
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


def main(argv: list[str] | None = None) -> int:
    """``python -m <package>.declare MODULE:SCHEMA FILE... [--check]``: rewrite (or check) the key comments."""
    import argparse
    import importlib
    import sys

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("schema", help="module:attribute of a Schema, e.g. companion.config.companion:SCHEMA")
    p.add_argument("files", nargs="*", type=Path)
    p.add_argument("--list", action="store_true", help="print every declared key: default, allowed, unit, doc")
    p.add_argument("--check", action="store_true", help="only report keys whose comment lacks [unit] range")
    p.add_argument("--complete", action="store_true", help="with --check: every declared key must be in the file")
    args = p.parse_args(argv)
    mod, _, attr = args.schema.partition(":")
    schema = getattr(importlib.import_module(mod), attr or "SCHEMA")
    if args.list:
        for lf in schema.leaves:
            default = "required" if lf.param.required else repr(lf.param.default)
            unit = f" [{lf.param.unit}]" if lf.param.unit else ""
            print(f"{lf.dotted} = {default}{unit}  {lf.allowed(' | ')}  {lf.param.doc}")
    bad = 0
    for f in args.files:
        text = f.read_text()
        if args.check:
            for line in undocumented(schema, text, complete=args.complete):
                print(f"{f}: {line}")
                bad += 1
        else:
            f.write_text(document(schema, text))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
