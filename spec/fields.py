"""Readers and writers of message fields: every ``from_dict`` of the wire messages is built from these.

A reader takes the decoded value and ``where`` (the dotted field name, for
the message) and returns the value typed, or raises :class:`WireError` naming
the field and the problem. Writers (``*_out``) give msgpack-ready values.
This module knows no message type: :mod:`spec.wire` (the envelope and the
registry of types), :mod:`spec.messages` and :mod:`spec.health` build on it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from spec.errors import GeometryError, WireError
from spec.geometry import Polytope

#: each polytope costs an LP to build: bound the work one message can cause
MAX_POLYTOPE_FACES = 1024
MAX_POLYTOPE_DIM = 64
MAX_REGIONS = 1024


def get(d: Mapping[str, Any], key: str, where: str) -> Any:
    """``d[key]`` or a :class:`WireError` saying which field of which message is missing."""
    if not isinstance(d, Mapping):
        raise WireError(f"{where}: expected a map, got {type(d).__name__}")
    if key not in d:
        raise WireError(f"{where}: missing field {key!r}")
    return d[key]


def as_str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise WireError(f"{where}: expected a string, got {type(value).__name__}")
    return value


def as_int(value: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (bool excluded) within ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError(f"{where}: expected an integer, got {type(value).__name__}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise WireError(f"{where}: {value} outside [{lo}, {hi}]")
    return value


def as_float(value: Any, where: str) -> float:
    """A finite real number (ints accepted)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError(f"{where}: expected a number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise WireError(f"{where}: number {out} is not finite")
    return out


def as_extended(value: Any, where: str) -> float:
    """A number that may be infinite: finite numbers as is, infinities as ``"inf"`` / ``"-inf"``."""
    if value in ("inf", "-inf"):
        return float(value)
    return as_float(value, where)


def extended_out(value: float) -> float | str:
    return float(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")


def as_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise WireError(f"{where}: expected true/false, got {type(value).__name__}")
    return value


def as_list(value: Any, where: str) -> list:
    if not isinstance(value, list):
        raise WireError(f"{where}: expected a list, got {type(value).__name__}")
    return value


def as_optional_float(value: Any, where: str) -> float | None:
    return None if value is None else as_float(value, where)


def as_array(value: Any, where: str, ndim: int, shape: Sequence[int | None] | None = None) -> np.ndarray:
    """A finite float array of ``ndim`` dimensions; ``shape`` entries of ``None`` are free."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WireError(f"{where}: not a numeric array ({exc})") from None
    if ndim == 2 and arr.size == 0 and arr.ndim == 1:
        arr = arr.reshape(0, shape[1] if shape and shape[1] is not None else 0)
    if arr.ndim != ndim:
        raise WireError(f"{where}: expected {ndim}-D array, got {arr.ndim}-D")
    if shape is not None:
        for axis, want in enumerate(shape):
            if want is not None and arr.shape[axis] != want:
                raise WireError(f"{where}: expected shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise WireError(f"{where}: array holds numbers that are not finite (NaN or infinite)")
    return arr


def array_out(arr: np.ndarray) -> list:
    """A numpy array as nested lists of Python floats (msgpack-ready)."""
    return np.asarray(arr, dtype=float).tolist()


def polytope_out(poly: Polytope) -> dict[str, Any]:
    return {"A": array_out(poly.A), "b": array_out(poly.b)}


def as_polytope(value: Any, where: str) -> Polytope:
    """A :class:`spec.geometry.Polytope` from ``{"A", "b"}``; geometry errors become WireError."""
    A, b = _polytope_arrays(value, where)
    try:
        return Polytope(A, b)
    except (GeometryError, ValueError) as exc:
        raise WireError(f"{where}: bad polytope ({exc})") from None


def as_regions(value: Any, where: str) -> dict[str, Polytope]:
    """Named polytopes; every name and number is checked before the first polytope is built (an LP each)."""
    if not isinstance(value, Mapping):
        raise WireError(f"{where}: expected a map of regions, got {type(value).__name__}")
    if len(value) > MAX_REGIONS:
        raise WireError(f"{where}: {len(value)} regions exceed the limit of {MAX_REGIONS}")
    arrays = {as_str(name, f"{where} key"): _polytope_arrays(poly, f"{where}[{name}]") for name, poly in value.items()}
    regions = {}
    for name, (A, b) in arrays.items():
        try:
            regions[name] = Polytope(A, b)
        except (GeometryError, ValueError) as exc:
            raise WireError(f"{where}[{name}]: bad polytope ({exc})") from None
    return regions


def _polytope_arrays(value: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    A = as_array(get(value, "A", where), f"{where}.A", 2)
    if A.shape[0] > MAX_POLYTOPE_FACES or A.shape[1] > MAX_POLYTOPE_DIM:
        raise WireError(f"{where}: a polytope of shape {A.shape} is beyond the limits "
                        f"({MAX_POLYTOPE_FACES} faces, {MAX_POLYTOPE_DIM} dimensions)")
    return A, as_array(get(value, "b", where), f"{where}.b", 1, (A.shape[0],))
