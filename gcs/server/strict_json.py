"""Strict JSON for everything the station writes: no ``NaN`` or ``Infinity`` (which
browsers' ``JSON.parse`` and most parsers refuse), dataclasses and numpy as plain data.
Used by the REST API and the session's recordings."""

from __future__ import annotations

import dataclasses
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
