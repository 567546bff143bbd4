"""Validation at the public boundary: numbers, JSON shapes and coordinates.

One place for the checks every reader and every parameter dataclass needs, so that a bad value
fails the same way everywhere: with one of the planner's exceptions and a message saying what
is wrong (and where: ``where`` names the file and the element) and what to do.

* Numbers: :func:`finite_number`, :func:`finite_fields` (the loop of the dataclasses'
  ``__post_init__``), :func:`json_int`.
* JSON: :func:`loads_json` (strict: no ``NaN``/``Infinity``; nesting too deep for the parser
  is an :class:`~planner.errors.InputFileError`, not a ``RecursionError``; moderately deep
  nesting fails the shape checks of the readers), :func:`read_json` (a file, within a byte
  limit), :func:`expect_dict`, :func:`expect_list`.
* Coordinates: :func:`coords_array` (shape, numbers only), :func:`check_lonlat` (finite, in
  WGS84 range, quoting the offending vertex), :func:`check_metric` (finite and not absurdly
  large, :data:`MAX_METRIC_ABS_M`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._files import MAX_INPUT_BYTES, read_limited
from planner.errors import CRSError, InputFileError, ParameterError

#: Largest magnitude accepted for a projected (metric) coordinate, metres: any real projected
#: CRS stays well below (UTM northings < 1e7 m).
MAX_METRIC_ABS_M = 1e8


# --------------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------------


def finite_number(
    value: Any, name: str, *, error: type[Exception] = ParameterError, hint: str = ""
) -> float:
    """``value`` as a float; a bool, non-number, NaN or infinity raises ``error``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{name} must be a number, got {value!r}.{hint}")
    try:
        out = float(value)
    except OverflowError:  # a huge int
        out = math.inf
    if not math.isfinite(out):
        raise error(f"{name} must be a finite number, got {value!r}.{hint}")
    return out


def finite_fields(obj: Any, *, error: type[Exception] = ParameterError) -> None:
    """Check and coerce to float every numeric field of a frozen dataclass (bool fields: bool).

    Fields annotated ``bool`` must hold a bool and ``str`` a string; every other field must be a
    finite number and is stored back as ``float`` (``object.__setattr__``, so frozen dataclasses
    work).
    """
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.type in ("bool", bool):
            if not isinstance(value, bool):
                raise error(f"{f.name} must be true or false, got {value!r}.")
            continue
        if f.type in ("str", str):  # choices are checked by the dataclass itself
            if not isinstance(value, str):
                raise error(f"{f.name} must be a string, got {value!r}.")
            continue
        object.__setattr__(obj, f.name, finite_number(value, f.name, error=error))


def json_int(value: Any, where: str) -> int:
    """An integer from JSON (not a bool, list, float or string)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputFileError(f"{where} must be an integer, got {_short(value)}.")
    return value


def _short(value: Any, n: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")


def loads_json(text: str | bytes, where: str) -> Any:
    """Parse strict JSON (RFC 8259): no NaN/Infinity constants.

    Raises
    ------
    InputFileError
        Not UTF-8, not valid JSON, a NaN/Infinity constant, or nested too deeply to parse.
    """
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8-sig")
        data = json.loads(text, parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{where} is not UTF-8 text ({exc.reason}).") from None
    except json.JSONDecodeError as exc:
        raise InputFileError(
            f"{where} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})."
        ) from None
    except RecursionError:
        raise InputFileError(
            f"{where} is nested too deeply to be a site, plan or standpoint file."
        ) from None
    except ValueError as exc:  # the NaN/Infinity constants
        raise InputFileError(
            f"{where} is not standard JSON ({exc}); coordinates must be finite numbers."
        ) from None
    return data


def read_json(
    path: str | Path, *, what: str = "JSON file", max_bytes: int = MAX_INPUT_BYTES
) -> Any:
    """Read a JSON file (plain, ``.gz`` or ``.bz2``) within ``max_bytes`` inflated bytes."""
    data = read_limited(path, max_bytes=max_bytes, what=what)
    return loads_json(data, f"The {what} {str(path)!r}")


def expect_dict(value: Any, where: str) -> dict[str, Any]:
    """``value`` if it is a JSON object, else :class:`InputFileError`."""
    if not isinstance(value, dict):
        raise InputFileError(f"{where} must be a JSON object, got {type(value).__name__}.")
    return value


def expect_list(value: Any, where: str) -> list[Any]:
    """``value`` if it is a JSON array, else :class:`InputFileError`."""
    if not isinstance(value, list):
        raise InputFileError(f"{where} must be a JSON array, got {type(value).__name__}.")
    return value


# --------------------------------------------------------------------------------------------
# Coordinates
# --------------------------------------------------------------------------------------------


_NUMBER_TYPES = frozenset({int, float})


def coords_array(value: Any, where: str, *, dim: int = 2) -> NDArray[np.float64]:
    """A JSON list of ``[x, y(, ...)]`` number pairs as an ``(n, dim)`` float array.

    Strings, nulls, bools and ragged rows are errors (numpy would otherwise turn ``"7"`` into
    7.0, ``null`` into NaN, or build an object array). Extra components beyond ``dim`` are
    dropped. Regular input takes a vectorised path (a million vertices in well under a second).
    """
    if not isinstance(value, list):
        raise InputFileError(
            f"{where} has malformed coordinates: expected a list of [x, y] pairs, got "
            f"{_short(value)}."
        )
    try:
        fast = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        fast = None
    if (
        fast is not None
        and fast.ndim == 2
        and fast.shape[1] >= dim
        and all(type(c) in _NUMBER_TYPES for row in value for c in row)
    ):
        return np.ascontiguousarray(fast[:, :dim])
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) < dim:
            raise InputFileError(
                f"{where} has malformed coordinates: vertex {i} must be a list of {dim} "
                f"numbers, got {_short(row)}."
            )
        for c in row[:dim]:
            if isinstance(c, bool) or not isinstance(c, (int, float)):
                raise InputFileError(
                    f"{where} has malformed coordinates: vertex {i} has a non-numeric "
                    f"coordinate {_short(c)}."
                )
        rows.append(row[:dim])
    try:
        return np.array(rows, dtype=float).reshape(-1, dim)
    except OverflowError:
        raise InputFileError(f"{where}: a coordinate is too large.") from None


def _first_bad(mask: NDArray[np.bool_]) -> int:
    return int(np.flatnonzero(mask)[0])


def check_lonlat(coords: NDArray[np.float64], where: str) -> NDArray[np.float64]:
    """Check WGS84 ``(lon, lat)`` degrees: finite, lon in [-180, 180], lat in [-90, 90].

    The message quotes the first offending vertex (not the first vertex).

    Raises
    ------
    InputFileError
        A coordinate is NaN or infinite.
    CRSError
        A coordinate is outside the WGS84 range (probably projected coordinates).
    """
    c = np.asarray(coords, dtype=float).reshape(-1, 2)
    bad = ~np.isfinite(c).all(axis=1)
    if bad.any():
        i = _first_bad(bad)
        raise InputFileError(
            f"{where}: vertex {i} has a non-finite coordinate {c[i].tolist()}; coordinates "
            "must be finite numbers."
        )
    out = (np.abs(c[:, 0]) > 180) | (np.abs(c[:, 1]) > 90)
    if out.any():
        i = _first_bad(out)
        raise CRSError(
            f"{where}: vertex {i} {c[i].tolist()} is outside WGS84 lon/lat (lon in [-180, 180], "
            "lat in [-90, 90]). GeoJSON must be in WGS84 (RFC 7946); reproject it first."
        )
    return c


def check_metric(
    xy: NDArray[np.float64], where: str, *, error: type[Exception] = InputFileError
) -> NDArray[np.float64]:
    """Check projected coordinates, metres: finite and at most :data:`MAX_METRIC_ABS_M`."""
    a = np.asarray(xy, dtype=float)
    flat = a.reshape(len(a), -1) if a.ndim > 1 else a.reshape(-1, 1)
    bad = ~np.isfinite(flat).all(axis=1) | (np.abs(flat) > MAX_METRIC_ABS_M).any(axis=1)
    if bad.any():
        i = _first_bad(bad)
        raise error(
            f"{where}: point {i} {flat[i].tolist()} is not a finite coordinate within "
            f"{MAX_METRIC_ABS_M:g} m of the CRS origin."
        )
    return a
