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


def test_a_block_of_loop_samples_reads_as_the_samples_one_by_one():
    """``hoid.loops`` v2 carries every field of each sample (what the recorder's file and the
    station read, :func:`loop_samples`); a list of another length, a button that is not
    true/false or a truth field nobody knows is refused whole, with reason ``field``."""
    from hoid_fsim.bus.schema import MessageError, check
    from hoid_fsim.bus.wire import loop_samples

    fields = dict(seqs=[4, 5], t=[0.04, 0.05], e=[0.1, None], u=[0.0, 0.1], ft=[0.3, 0.31], y=[0.2, 0.21],
                  Kc=[90.0, 90.0], wc=[6.0, 6.0], button=[False, True],
                  truth={"Ke": [0.09, 0.09], "Kedot": [0.03, 0.031]})  # fmt: skip
    msg = make("hoid.loops", 0, "r1", **fields)
    assert msg["version"] == 2 and assert_valid([msg]) == {"hoid.loops": 1}
    a, b = loop_samples(check(msg))
    assert a == {"run": "r1", "stamp": msg["stamp"], "seq": 4, "t": 0.04, "e": 0.1, "u": 0.0, "ft": 0.3,
                 "y": 0.2, "Kc": 90.0, "wc": 6.0, "button": False,
                 "truth": {"Ke": 0.09, "Kedot": 0.03}}  # fmt: skip
    assert b["e"] is None and b["button"] is True and b["truth"]["Kedot"] == 0.031
    plain = loop_samples(check(make("hoid.loops", 0, "r1", seqs=[0], t=[0.0], e=[0.1], u=[0.0])))
    assert plain[0].keys() == {"run", "stamp", "seq", "t", "e", "u"}
    for bad in ({"y": [0.2]}, {"button": [0, 1]}, {"truth": {"Ke": [0.1, 0.1], "colour": [1, 2]}},
                {"ft": [0.3, "x"]}):  # fmt: skip
        with pytest.raises(MessageError, match="hoid.loops") as exc:
            loop_samples(check(make("hoid.loops", 0, "r1", **{**fields, **bad})))
        assert exc.value.reason == "field"
    old = {**make("hoid.loops", 0, "r1", seqs=[0], t=[0.0], e=[0.1], u=[0.0]), "version": 1}
    assert check(old)["version"] == 1  # v1 (t, e and u only) is still read
