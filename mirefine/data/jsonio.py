"""Fields of parsed JSON records, with errors that name where they are."""
from __future__ import annotations

from mirefine.core.errors import InputError
from mirefine.core.io import read_json


def read_json_object(path, what: str) -> dict:
    """A JSON file whose top level must be an object (BOP's files keyed by image or object id)."""
    raw = read_json(path, what)
    if not isinstance(raw, dict):
        raise InputError(f"{path}: expected a JSON object keyed by id, got a {type(raw).__name__}")
    return raw


def field(record: dict, key: str, where: str):
    """``record[key]``, or an error naming ``where`` and the missing key."""
    if not isinstance(record, dict):
        raise InputError(f"{where}: expected an object with field {key!r}, got {type(record).__name__}")
    if key not in record:
        raise InputError(f"{where}: missing field {key!r}")
    return record[key]


def _count(count: int) -> str:
    return "1 number" if count == 1 else f"{count} numbers"


def numbers(value, count: int, where: str):
    import numpy as np

    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected {_count(count)}, got {value!r}") from None
    if arr.size != count:
        raise InputError(f"{where}: expected {_count(count)}, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: holds non-finite numbers")
    return arr
