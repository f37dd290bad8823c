"""Strict JSON both ways. Written (``strict_json``): no ``NaN`` or ``Infinity`` (which
browsers' ``JSON.parse`` and most parsers refuse), dataclasses and numpy as plain data;
used by the REST API and the session's recordings. Read (``loads_strict``): the operator's
request bodies, refused unless every parser would read them the same way."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np


def finite_or_none(x: Any) -> float | None:
    """``x`` as a float, or None when it is missing, NaN or infinite (strict JSON)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def strict_json(obj: Any) -> Any:
    """``obj`` made of dicts, lists, str, int, finite float, bool and None only.

    Dataclasses and named tuples become dicts (their field names are the keys), numpy
    scalars and arrays plain numbers and lists, paths strings, and every non-finite
    float None. Why: ``json.dumps`` would write ``NaN`` / ``Infinity``, which browsers'
    ``JSON.parse`` and most other parsers refuse.
    """
    if isinstance(obj, Enum):
        return strict_json(obj.value)
    if obj is None or isinstance(obj, bool | str | int):
        return obj
    if isinstance(obj, float | np.floating):
        return finite_or_none(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: strict_json(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple) and hasattr(obj, "_asdict"):
        return strict_json(obj._asdict())
    if isinstance(obj, Mapping):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [strict_json(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


# -- reading -------------------------------------------------------------------------------
MAX_DEPTH = 32
"""Deepest nesting ``loads_strict`` takes; the station's bodies are one or two deep."""


class StrictJSONError(ValueError):
    """A body that is not strict JSON. ``kind`` names the rule (``json_invalid``,
    ``json_duplicate_key``, ``json_not_finite``, ``json_too_deep``); ``pos`` is the
    character offset of a syntax error, else None. The message never quotes the input."""

    def __init__(self, kind: str, message: str, pos: int | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.pos = pos


def _refuse_constant(name: str) -> float:
    raise StrictJSONError("json_not_finite", f"{name} is not JSON")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):  # 1e400 reads as inf
        raise StrictJSONError("json_not_finite", "a number too large for a double")
    return x


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        # {"confirm": false, "confirm": true}: Python keeps the last, other parsers the
        # first or refuse it; a body that reads two ways must not command the vehicle
        raise StrictJSONError("json_duplicate_key", "a JSON object has a duplicate key")
    return out


def _depth(obj: Any) -> int:
    deepest, stack = 0, [(obj, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            deepest = max(deepest, depth)
            children = node.values() if isinstance(node, dict) else node
            stack.extend((child, depth + 1) for child in children)
    return deepest


def loads_strict(data: bytes | str, max_depth: int = MAX_DEPTH) -> Any:
    """``data`` (UTF-8) as Python objects, or ``StrictJSONError``: a syntax error, a
    duplicate key in any object at any depth, ``NaN`` / ``Infinity`` or a number that
    overflows a double, more than ``max_depth`` levels of nesting, invalid UTF-8."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes | bytearray) else data
    except UnicodeDecodeError as exc:
        raise StrictJSONError("json_invalid", "the body is not UTF-8", exc.start) from None
    try:
        obj = json.loads(text, object_pairs_hook=_unique_keys, parse_constant=_refuse_constant,
                         parse_float=_finite_float)
    except StrictJSONError:
        raise
    except json.JSONDecodeError as exc:
        raise StrictJSONError("json_invalid", f"JSON decode error: {exc.msg}", exc.pos) from None
    except RecursionError:
        raise StrictJSONError("json_too_deep", "the JSON is nested too deeply") from None
    except ValueError:  # an integer of more than 4300 digits
        raise StrictJSONError("json_invalid", "a number too long to read") from None
    if _depth(obj) > max_depth:
        raise StrictJSONError("json_too_deep",
                              f"the JSON is nested more than {max_depth} levels deep")
    return obj
