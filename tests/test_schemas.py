"""The bus messages' JSON Schemas (``hoid_fsim/bus/schemas``): they agree with this project's own
reader, they refuse a field they do not know, and every message the nodes send validates
(:func:`assert_valid` is called on a whole stack's recording in ``test_bus.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

jsonschema = pytest.importorskip("jsonschema")

from hoid_fsim.bus import contract  # noqa: E402
from hoid_fsim.bus.schema import READS, SCHEMAS, encode, make, version_of  # noqa: E402

KIND = {"num": "number", "num?": "number", "int": "integer", "bool": "boolean", "str": "string",
        "obj": "object", "list": "array"}  # fmt: skip


def validator(name: str, version: int):
    s = contract.load(name, version)
    jsonschema.Draft202012Validator.check_schema(s)
    return jsonschema.Draft202012Validator(s)


def assert_valid(messages) -> dict[str, int]:
    """Every message validates against the schema of its kind and version; returns the count per
    kind (so that a caller can check which kinds it saw)."""
    seen: dict[str, int] = {}
    cache: dict = {}
    for m in messages:
        key = (m["schema"], m["version"])
        if key not in cache:
            cache[key] = validator(*key)
        errors = sorted(cache[key].iter_errors(json.loads(encode(m))), key=lambda e: list(e.path))
        assert not errors, f"{key}: {errors[0].message} at {list(errors[0].path)} in {m}"
        seen[m["schema"]] = seen.get(m["schema"], 0) + 1
    return seen


def recorded_messages(path: Path):
    for line in Path(path).read_text().splitlines():
        entry = json.loads(line)
        if isinstance(entry.get("msg"), dict):
            yield entry["msg"]


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_kind_and_version_read_has_a_schema_that_agrees_with_the_reader(name):
    for version in READS.get(name, (version_of(name),)):
        s = contract.load(name, version)
        jsonschema.Draft202012Validator.check_schema(s)
        assert s["properties"]["schema"] == {"const": name} and s["properties"]["version"] == {
            "const": version
        }
        assert s["additionalProperties"] is False  # a field nobody wrote down fails validation
    s = contract.load(name)
    for field, (kind, required) in SCHEMAS[name].items():
        assert field in s["properties"], f"{name}.{field} is not in the schema"
        t = s["properties"][field].get("type")
        if t is not None and kind in KIND:
            assert KIND[kind] in (t if isinstance(t, list) else [t]), (name, field, t)
        assert (field in s["required"]) == required, (name, field)


def test_a_field_the_schema_does_not_know_is_refused():
    ok = make("hoid.loop", 3, "r1", t=0.03, e=0.1, u=0.02, ft=0.3, y=0.2, Kc=90.0, wc=6.0, button=False)
    assert assert_valid([ok]) == {"hoid.loop": 1}
    with pytest.raises(AssertionError, match="Additional properties"):
        assert_valid([{**ok, "colour": "red"}])
    with pytest.raises(AssertionError, match="required"):
        assert_valid([{k: v for k, v in ok.items() if k != "e"}])
    loops = make("hoid.loops", 0, "r1", seqs=[0, 1], t=[0.0, 0.01], e=[0.1, None], u=[0.0, 0.1])
    assert assert_valid([loops]) == {"hoid.loops": 1}
