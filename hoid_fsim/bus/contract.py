"""The bus messages' written contract: one JSON Schema (draft 2020-12) per message kind and
version, shipped in ``hoid_fsim/bus/schemas/`` (``hoid.loop.v1.json``, ...), for readers in any
language. :mod:`.schema` is this project's own reader of the same messages; the tests hold the two
to each other and validate what the nodes send against the files."""

from __future__ import annotations

import json
from importlib import resources

from .schema import READS, SCHEMAS, version_of


def schema_file(name: str, version: int | None = None) -> str:
    """The file name of message kind ``name`` at ``version`` (default: the one written)."""
    return f"{name}.v{version_of(name) if version is None else version}.json"


def load(name: str, version: int | None = None) -> dict:
    """The JSON Schema of message kind ``name`` at ``version`` (default: the one written)."""
    path = resources.files("hoid_fsim.bus.schemas") / schema_file(name, version)
    return json.loads(path.read_text())


def kinds() -> list[str]:
    """Every message kind with a schema: each one this project reads."""
    return sorted(SCHEMAS)


__all__ = ["READS", "kinds", "load", "schema_file"]
