"""Schema validation of YAML documents with messages that name the field.

Used for benchmark specs and submissions alike: YAML is loaded safely, checked
against a JSON schema shipped in the package, and each problem is reported as
`field.path: what was expected (got what)`.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import re
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from evabench.errors import SpecError, clip


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    text = resources.files("evabench.schemas").joinpath(name).read_text(encoding="utf-8")
    return json.loads(text)


#: Largest YAML document read (a spec or a submission is a few KiB).
MAX_BYTES = 256 * 1024
#: Deepest nesting of mappings and lists (a spec needs 5).
MAX_DEPTH = 32
#: Longest integer literal (a seed has 10 digits).
MAX_INT_DIGITS = 40
#: Longest list (LIBERO's largest suite has 90 tasks, a task 50 init states). Checking that a list's items are
#: distinct is quadratic for mappings: 5,000 of them took the schema a minute.
MAX_ITEMS = 1000

_STR = "tag:yaml.org,2002:str"
_INT = "tag:yaml.org,2002:int"


class _Refused(Exception):
    """A document the strict loader refuses, at a field path."""

    def __init__(self, parts: list[Any], message: str):
        super().__init__(message)
        self.parts, self.message = parts, message


def _at(mark: Any) -> str:
    return f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""


class _StrictLoader(yaml.SafeLoader):
    """The safe loader, refusing what no spec needs and what could make loading or reporting blow up:
    anchors and aliases (an alias bomb expands to gigabytes), nesting deeper than MAX_DEPTH (Python's
    recursion limit), lists longer than MAX_ITEMS, duplicate keys (the last would silently win), keys that are
    not strings, and integers longer than MAX_INT_DIGITS digits. Each refusal names the field path and the line."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self.parts: list[Any] = []
        self.depth = 0

    def refuse(self, message: str, extra: list[Any] = ()) -> None:
        raise _Refused([*self.parts, *extra], message)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        part = index.value if isinstance(index, yaml.Node) else index
        if part is not None:
            self.parts.append(part)
        if isinstance(event, yaml.AliasEvent) or event.anchor is not None:
            self.refuse(f"YAML anchors and aliases (&, *) are not allowed{_at(event.start_mark)}")
        container = isinstance(event, yaml.SequenceStartEvent | yaml.MappingStartEvent)
        if container and self.depth >= MAX_DEPTH:
            self.refuse(f"nested deeper than {MAX_DEPTH} levels{_at(event.start_mark)}")
        self.depth += container
        node = super().compose_node(parent, index)
        self.depth -= container
        if node.tag == _INT and len(node.value) > MAX_INT_DIGITS:
            self.refuse(f"an integer of {len(node.value)} digits is too long{_at(node.start_mark)}")
        if part is not None:
            self.parts.pop()
        return node

    def compose_sequence_node(self, anchor: Any) -> Any:
        node = super().compose_sequence_node(anchor)
        if len(node.value) > MAX_ITEMS:
            self.refuse(f"a list of {len(node.value)} items is too long (at most {MAX_ITEMS}){_at(node.start_mark)}")
        return node

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = super().compose_mapping_node(anchor)
        first_line: dict[str, int] = {}
        for key, _ in node.value:
            if not isinstance(key, yaml.ScalarNode):
                kind = "list" if isinstance(key, yaml.SequenceNode) else "mapping"
                self.refuse(f"a key must be a string, not a {kind}{_at(key.start_mark)}")
            if key.tag != _STR:
                self.refuse(f"a key must be a string; quote it{_at(key.start_mark)}", [key.value])
            if key.value in first_line:
                where = f" (line {key.start_mark.line + 1}; first at line {first_line[key.value]})"
                self.refuse(f"duplicate key{where}", [key.value])
            first_line[key.value] = key.start_mark.line + 1
        return node

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError) as exc:  # e.g. a timestamp with month 13
            raise yaml.constructor.ConstructorError(None, None, f"{clip(node.value)}: {exc}", node.start_mark) from None


def load_yaml(path: Path) -> Any:
    """Read a YAML file with a strict safe loader; unreadable, oversized or malformed files are SpecErrors."""
    source = str(path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise SpecError(source, [("", "file not found")]) from None
    except OSError as exc:
        raise SpecError(source, [("", f"cannot read: {clip(exc.strerror or exc)}")]) from None
    if len(data) > MAX_BYTES:
        raise SpecError(source, [("", f"larger than {MAX_BYTES // 1024} KiB; a spec or submission is a few KiB")])
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(source, [("", f"not UTF-8 text (byte {exc.start})")]) from None
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader)
    except _Refused as exc:
        raise SpecError(source, [(field_path(exc.parts), exc.message)]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).split("\n")[0]
        raise SpecError(source, [("", f"not valid YAML{_at(mark)}: {clip(problem, 120)}")]) from None
    except RecursionError:  # a safety net: the loader bounds the depth
        raise SpecError(source, [("", "not valid YAML: nested too deeply")]) from None


def load_document(path: Path, schema: str) -> dict[str, Any]:
    """A YAML mapping that passes the named shipped schema; otherwise a SpecError with every problem."""
    raw = load_yaml(path)
    if not isinstance(raw, dict):
        raise SpecError(str(path), [("", "must be a YAML mapping at the top level")])
    problems = schema_problems(raw, load_schema(schema))
    if problems:
        raise SpecError(str(path), problems)
    return raw


def field_path(parts: Any) -> str:
    """'a.b[0].c' from ('a', 'b', 0, 'c'); a long key is clipped, and a deep path keeps its ends."""
    parts = list(parts)
    out = ""
    for i, part in enumerate(parts):
        if len(parts) > 12 and 6 <= i < len(parts) - 3:
            out += f"...({len(parts) - 9} more)" if i == 6 else ""
            continue
        out += f"[{part}]" if isinstance(part, int) else (f".{clip(part, 40)}" if out else clip(part, 40))
    return out


def path_inside(folder: Path, ref: str) -> Path | None:
    """`ref` (relative to `folder`, or absolute) with its symlinks resolved, or None where it leaves `folder`."""
    try:
        root = folder.resolve()
        target = (root / ref).resolve()
    except (OSError, ValueError, RuntimeError):  # a NUL byte, a symlink loop
        return None
    return target if target.is_relative_to(root) else None


def non_finite_numbers(value: Any, parts: tuple[Any, ...] = ()) -> list[tuple[str, str]]:
    """(field path, message) for every .inf or .nan in a loaded document."""
    if isinstance(value, float) and not math.isfinite(value):
        return [(field_path(parts), f"must be a finite number (got {value})")]
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    return [problem for key, item in items for problem in non_finite_numbers(item, (*parts, key))]


def did_you_mean(word: str, choices: Any) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""


def _finite_number(checker: Any, instance: Any) -> bool:
    if isinstance(instance, bool) or not isinstance(instance, int | float):
        return False
    return isinstance(instance, int) or math.isfinite(instance)


#: Keywords whose meaning _plainly_valid decides for itself: a schema with any other goes to the validator.
_PLAIN = frozenset(
    {"type", "items", "minItems", "maxItems", "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum",
     "pattern", "description"}
)  # fmt: skip
_TYPES: dict[str, Callable[[Any], bool]] = {
    "number": lambda v: _finite_number(None, v),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),  # 1.0 is one too: left to the validator
    "string": lambda v: isinstance(v, str),
    "array": lambda v: isinstance(v, list),
    "object": lambda v: isinstance(v, dict),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def _plainly_valid(instance: Any, schema: Any) -> bool:
    """Whether `instance` surely satisfies `schema`, a schema of the _PLAIN keywords only: each applies to the
    types it names, as in JSON Schema. False says only "not shown here"; the validator then decides, and
    describes what is wrong. The fast path for a record's long arrays of numbers and digests, which the
    generic validator walks element by element."""
    check = _plain_check(schema)
    return check is not None and check(instance)


_checks: dict[int, tuple[Any, Callable[[Any], bool] | None]] = {}
"""_plain_check's, by the schema's id (the schema kept beside it, so that the id stays its own)."""


def _plain_check(schema: Any) -> Callable[[Any], bool] | None:
    """_plainly_valid's test for `schema`, made once per schema; None where it has other keywords."""
    entry = _checks.get(id(schema))
    if entry is None or entry[0] is not schema:
        entry = _checks[id(schema)] = (schema, _make_check(schema))
    return entry[1]


def _make_check(schema: Any) -> Callable[[Any], bool] | None:
    if not isinstance(schema, dict) or not schema.keys() <= _PLAIN:
        return None
    if schema.keys() - {"description"} == {"type"} and schema["type"] == "number":
        return _plain_number  # an action's or a position's coordinates: most of what a record holds
    named = _listed(schema["type"]) if "type" in schema else []
    if not all(t in _TYPES for t in named):
        return None
    types = [_TYPES[t] for t in named]
    low, high = schema.get("minimum"), schema.get("maximum")
    above, below = schema.get("exclusiveMinimum"), schema.get("exclusiveMaximum")
    pattern = re.compile(schema["pattern"]) if "pattern" in schema else None
    least, most = schema.get("minItems", 0), schema.get("maxItems")
    items = _plain_check(schema["items"]) if "items" in schema else None
    if "items" in schema and items is None:
        items = _never

    def check(v: Any) -> bool:
        if types and not any(t(v) for t in types):
            return False
        if isinstance(v, bool):  # no number to JSON Schema: no numeric keyword applies
            return True
        if isinstance(v, int | float):
            if isinstance(v, float) and not math.isfinite(v):
                return False  # the validator says what is wrong with it
            return ((low is None or v >= low) and (high is None or v <= high)
                    and (above is None or v > above) and (below is None or v < below))  # fmt: skip
        if isinstance(v, str):
            return pattern is None or pattern.search(v) is not None
        if isinstance(v, list):
            return least <= len(v) and (most is None or len(v) <= most) and (items is None or all(map(items, v)))
        return True

    return check


def _plain_number(v: Any) -> bool:
    """A JSON number, finite (exactly a float or an int: anything else is left to the validator)."""
    kind = type(v)
    return kind is int or (kind is float and math.isfinite(v))


def _never(_: Any) -> bool:
    return False


_stock_items = jsonschema.Draft202012Validator.VALIDATORS["items"]


def _items(validator: Any, items: Any, instance: Any, schema: dict[str, Any]):
    """Draft 2020-12's `items`, skipping the walk where every element is plainly valid (_plainly_valid)."""
    check = _plain_check(items) if "prefixItems" not in schema and isinstance(instance, list) else None
    if check is not None and all(map(check, instance)):
        return
    yield from _stock_items(validator, items, instance, schema)


#: Draft 2020-12 where a number is finite: YAML's .inf and .nan (and JSON's Infinity, NaN) are not numbers.
_Checked = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine("number", _finite_number),
)
#: The same, with the fast path for arrays: the same problems, found without visiting every valid element.
_Validator = jsonschema.validators.extend(_Checked, validators={"items": _items})


def _non_finite(value: Any) -> bool:
    return isinstance(value, float) and not math.isfinite(value)


def schema_problems(document: Any, schema: dict[str, Any]) -> list[tuple[str, str]]:
    """Every schema violation, as (field path, message), sorted by path."""
    validator = _Validator(schema)
    problems: set[tuple[str, str]] = set()
    for error in validator.iter_errors(document):
        problems.update(_describe(error))
    return sorted(problems)


def _got(value: Any) -> str:
    if isinstance(value, str):
        return f"'{clip(value)}'"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "nothing"
    return clip(value)


_TYPE_NAMES = {
    "object": "a mapping",
    "array": "a list",
    "string": "a string",
    "integer": "an integer",
    "number": "a number",
    "boolean": "true or false",
}


def _listed(value: Any) -> list[Any]:
    return value if isinstance(value, list) else [value]


def _describe(error: jsonschema.ValidationError) -> list[tuple[str, str]]:
    path = field_path(error.absolute_path)
    schema = error.schema if isinstance(error.schema, dict) else {}
    kind, value, got = error.validator, error.validator_value, _got(error.instance)
    if _non_finite(error.instance):
        if kind in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum") and "type" in schema:
            return []  # the type error says it: one line for the field
        if kind == "type" and "number" in _listed(value):
            return [(path, f"must be a finite number (got {got})")]
    if "x-error" in schema and kind not in ("required", "additionalProperties", "maxLength", "maxItems"):
        return [(path, f"{schema['x-error']} (got {got})")]
    if kind == "additionalProperties":
        allowed = list(schema.get("properties", {}))
        extra = [k for k in error.instance if k not in schema.get("properties", {})]
        hint_list = f" (allowed: {', '.join(allowed)})" if allowed else ""
        return [
            (field_path([*error.absolute_path, key]), f"unknown key{did_you_mean(key, allowed) or hint_list}")
            for key in extra
        ]
    if kind == "required":
        missing = [k for k in value if k not in error.instance]
        return [(field_path([*error.absolute_path, k]), "is required") for k in missing]
    messages = {
        "type": lambda: f"must be {' or '.join(_TYPE_NAMES.get(t, t) for t in _listed(value))} (got {got})",
        "minimum": lambda: f"must be >= {value} (got {got})",
        "maximum": lambda: f"must be <= {value} (got {got})",
        "exclusiveMinimum": lambda: f"must be > {value} (got {got})",
        "exclusiveMaximum": lambda: f"must be < {value} (got {got})",
        "enum": lambda: (
            f"must be one of {', '.join(map(str, value))} (got {got})" + did_you_mean(error.instance, value)
        ),
        "const": lambda: f"must be '{value}' (got {got})",
        "pattern": lambda: f"does not match {value} (got {got})",
        "minItems": lambda: f"must have at least {value} item(s)",
        "minProperties": lambda: f"must have at least {value} entry(ies)",
        "uniqueItems": lambda: "must not repeat an item",
        "minLength": lambda: "must not be empty",
        "maxLength": lambda: f"must be at most {value} characters (got {len(error.instance)})",
        "maxItems": lambda: f"must have at most {value} item(s) (got {len(error.instance)})",
        "maxProperties": lambda: f"must have at most {value} entry(ies) (got {len(error.instance)})",
    }
    if kind in messages:
        return [(path, messages[kind]())]
    return [(path, f"does not satisfy the schema's '{kind}' rule (got {got})")]
