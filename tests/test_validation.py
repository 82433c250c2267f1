"""Schema validation's fast path for long arrays gives the validator's own problems, element for element."""

import copy
import json

import pytest

from evabench import validation
from evabench.validation import load_schema, schema_problems
from tests.helpers import REPO

RECORDS = REPO / "leaderboard" / "eva-libero-ablations-efficient" / "visuomotor-spatial" / "episodes.jsonl"


def stock_problems(document, schema):
    """What Draft 2020-12 with finite numbers says, walking every element (no fast path)."""
    walk = validation._Checked(schema)
    return sorted({p for error in walk.iter_errors(document) for p in validation._describe(error)})


@pytest.fixture(scope="module")
def record():
    line = next(line for line in RECORDS.read_text().splitlines() if '"phase":"optimized"' in line)
    return json.loads(line)


def set_path(document, path, value):
    *parents, last = path
    for part in parents:
        document = document[part]
    document[last] = value


EDITS = [
    (("actions", 3, 2), float("nan")),  # json.loads reads NaN
    (("actions", 3, 2), float("inf")),
    (("actions", 3, 2), True),  # a boolean is no number
    (("actions", 3, 2), "0.1"),
    (("actions", 5), [0.0] * 6),
    (("actions", 5), [0.0] * 8),
    (("actions", 5), None),
    (("states", 4), "ABCDEF0123456789"),  # the digest pattern is lower-case hex
    (("states", 4), "0123"),
    (("observations", 0), 17),
    (("eef", 2), [0.0, 0.0]),
    (("params_normalized", 1), 1.5),
    (("params_normalized", 1), -1.0000001),
    (("params_normalized",), None),  # allowed: null
    (("params_normalized",), "none"),
]


@pytest.mark.parametrize(("path", "value"), EDITS, ids=[f"{'.'.join(map(str, p))}={v!r}" for p, v in EDITS])
def test_an_edited_record_gets_the_problems_the_full_walk_finds(record, path, value):
    schema = load_schema("episode.schema.json")
    edited = copy.deepcopy(record)
    set_path(edited, path, value)
    assert schema_problems(edited, schema) == stock_problems(edited, schema)


def test_a_committed_record_is_valid_both_ways_and_an_edit_is_found_where_it_was_made(record):
    schema = load_schema("episode.schema.json")
    assert len(record["actions"]) > 50  # the long arrays the fast path is for
    assert schema_problems(record, schema) == stock_problems(record, schema) == []
    edited = copy.deepcopy(record)
    edited["actions"][7][1] = float("nan")
    edited["states"][-1] = "x"
    assert [path for path, _ in schema_problems(edited, schema)] == [
        "actions[7][1]",
        f"states[{len(record['states']) - 1}]",
    ]


def test_the_fast_path_decides_only_what_it_can_show():
    plain = validation._plainly_valid
    numbers = {"type": "array", "minItems": 2, "items": {"type": "number", "minimum": -1, "maximum": 1}}
    assert plain([0.5, -1, 1], numbers)
    assert not plain([0.5], numbers) and not plain([0.5, 2], numbers) and not plain([0.5, float("nan")], numbers)
    assert not plain([0.5, True], numbers)
    assert plain(3, {"type": "number"}) and not plain(True, {"type": "number"}) and not plain(1e400, {"type": "number"})
    assert not plain([1, 2], {"type": "array", "items": {"$ref": "#/$defs/x"}})  # other keywords: the validator's
    assert not plain(1.0, {"type": "integer"})  # an integer to JSON Schema, left to the validator
    assert plain("0123456789abcdef", {"type": "string", "pattern": "^[0-9a-f]{16}$"})
    assert not plain("0123456789ABCDEF", {"type": "string", "pattern": "^[0-9a-f]{16}$"})
    assert plain(None, {"type": ["array", "null"]}) and not plain("x", {"type": ["array", "null"]})
