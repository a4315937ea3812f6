"""A DPGC file's first two layers of checks: JSON syntax (line and column) and the JSON Schema in
``dpgc/schema.json`` (JSON path such as ``predicates_pools.grasped.grasp.args[1]``)."""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path
from typing import Any

import jsonschema

from gideon_cd.errors import ConfigError
from gideon_cd.pddl.source import read_file_bytes
from gideon_cd.resources import dpgc_dir


@functools.lru_cache(maxsize=1)
def schema() -> dict:
    """The DPGC JSON Schema shipped in ``dpgc/schema.json``."""
    return json.loads((dpgc_dir() / "schema.json").read_text(encoding="utf-8"))


class _Object(dict):
    """A JSON object that remembers keys given twice (plain json keeps the last silently)."""

    duplicates: tuple[str, ...] = ()


def _pairs(pairs: list[tuple[str, Any]]) -> _Object:
    result = _Object()
    seen: list[str] = []
    for key, value in pairs:
        if key in result:
            seen.append(key)
        result[key] = value
    result.duplicates = tuple(seen)
    return result


def read_json(path: Path) -> tuple[dict, str, str]:
    """A DPGC file's JSON object, its name for errors and its bytes' sha256; refused where it is no UTF-8
    JSON object or gives a key twice."""
    file = str(path)
    data = read_file_bytes(path, "DPGC", ConfigError, text_reader="load_dpgc, as a dict")  # a regular file, 16 MiB
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text (byte {exc.start})", file=file) from None
    try:
        parsed = json.loads(text, object_pairs_hook=_pairs)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"invalid JSON: {exc.msg}", file=file, line=exc.lineno, column=exc.colno) from None
    if not isinstance(parsed, dict):
        raise ConfigError("a DPGC file must hold one JSON object", file=file, json_path="$")
    _check_duplicates(parsed, "", file)
    return parsed, file, hashlib.sha256(data).hexdigest()


def _check_duplicates(node: Any, path: str, file: str) -> None:
    if isinstance(node, _Object):
        if node.duplicates:
            raise ConfigError(f"key '{node.duplicates[0]}' is given twice", file=file, json_path=path or "$")
        for key, value in node.items():
            _check_duplicates(value, _join(path, key), file)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            _check_duplicates(value, f"{path}[{i}]", file)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def json_path(parts) -> str:
    """``('a', 'b', 1)`` -> ``a.b[1]``; the root is ``$``."""
    path = ""
    for part in parts:
        path = _join(path, part)
    return path or "$"


def check_schema(data: dict, file: str) -> None:
    """Refuse ``data`` where it breaks the DPGC JSON Schema, naming the JSON path of the best-matching error."""
    validator = jsonschema.Draft202012Validator(schema())
    error = jsonschema.exceptions.best_match(validator.iter_errors(data))
    if error is None:
        return
    raise ConfigError(_schema_message(error), file=file, json_path=json_path(error.absolute_path))


def _schema_message(error: jsonschema.ValidationError) -> str:
    """jsonschema's message, shortened where it would dump a whole sub-document."""
    if error.validator in ("oneOf", "anyOf"):
        if error.schema.get("description", "").startswith("A number"):  # the "count" definition
            return f"count must be a non-negative integer or a range [min, max], not {json.dumps(error.instance)}"
        if isinstance(error.instance, dict) and "object_type" in error.instance:
            return "an object pool needs 'names', or 'name_prefix' and 'count'"
        return f"{json.dumps(error.instance)[:80]} does not match any allowed form"
    if error.validator == "pattern":
        return (
            f"{json.dumps(error.instance)} is not a valid name (letters, digits, '_' and '-', starting with a letter)"
        )
    if error.validator == "not" and list(error.path)[-2:] == ["name_pattern", 1]:
        return "the step of name_pattern must not be 0"
    if error.validator == "additionalProperties":
        return error.message.replace("Additional properties are not allowed", "unknown key")
    return error.message
