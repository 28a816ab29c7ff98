"""Reading attribute values safely: where a value came from, and checked conversions to numbers and arrays.

USD hands back whatever was authored (a ``string radius`` reads as a str), and pxr reports its own errors as
multi-line ``Tf.ErrorException``\\ s. Everything here turns such input into one ``SceneError`` line naming the
file (the layer of the strongest opinion), the prim and the attribute. ``where`` dicts are the keyword
arguments of ``SceneError`` (``file``, ``prim``, ``attribute``).
"""

from __future__ import annotations

import math
import re
from contextlib import contextmanager

import numpy as np
from pxr import Sdf, Tf, Usd

from ..scene.errors import SceneError

_DEFAULT_TIME = Usd.TimeCode.Default()
_SHOWN = 60  # characters of a bad value quoted in a message
_NUMBER_TYPES = (bool, int, float, np.integer, np.floating)
_NOT_ARRAYS = (str, bytes, Sdf.AssetPath, *_NUMBER_TYPES)  # values that have no components
# One diagnostic in a Tf.ErrorException's text: "Error in 'function' at line N in file F : 'commentary'".
_TF_DIAGNOSTIC = re.compile(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?=\n\s*Error in |$)", re.DOTALL)
_PARSER_LOCATION = re.compile(r"^\S+:\d+:\d+: ")  # "/path/file.usda:3:19: " before a parser message
_PXR_NAMESPACE = re.compile(r"pxrInternal_v\w*?__pxrReserved__(?:::|_)")  # USD's C++ namespace in names


def attribute_file(attr: Usd.Attribute, time=_DEFAULT_TIME) -> str:
    """The file of the strongest opinion on ``attr`` (for error messages), else the prim's, else the stage's."""
    try:
        stack = attr.GetPropertyStack(time)
        if stack:
            layer = stack[0].layer
            return layer.realPath or layer.identifier
        return prim_file(attr.GetPrim())
    except Exception:
        return ""


def prim_file(prim: Usd.Prim) -> str:
    """The file of the strongest opinion on ``prim``, else the stage's root layer."""
    stack = prim.GetPrimStack()
    if stack:
        return stack[0].layer.realPath or stack[0].layer.identifier
    layer = prim.GetStage().GetRootLayer()
    return layer.realPath or layer.identifier


def where(prim: Usd.Prim, attribute: str = "", time=_DEFAULT_TIME) -> dict:
    """``SceneError`` keywords for ``attribute`` of ``prim`` (or the prim alone)."""
    attr = prim.GetAttribute(attribute) if attribute else None
    file = attribute_file(attr, time) if attr else prim_file(prim)
    return {"file": file, "prim": str(prim.GetPath()), "attribute": attribute}


def shown(value) -> str:
    """A value as a message quotes it: its repr on one line, cut short."""
    text = " ".join(repr(value).split())
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def number(value, at: dict) -> float:
    """A single real number (bool, int or float; not necessarily finite), else ``SceneError`` at ``at``."""
    if isinstance(value, _NUMBER_TYPES):
        return float(value)
    raise SceneError(f"expected a number, got {shown(value)}", **at)


def finite(value, at: dict) -> float:
    """A finite real number, else ``SceneError``."""
    v = number(value, at)
    if not math.isfinite(v):
        raise SceneError(f"value {v} is not finite", **at)
    return v


def integer(value, at: dict) -> int:
    """A whole number (an int, or a float without a fraction), else ``SceneError``."""
    v = finite(value, at)
    if v != int(v):
        raise SceneError(f"expected a whole number, got {v}", **at)
    return int(v)


def vector(value, at: dict) -> tuple[float, ...]:
    """The components of a Gf vector, colour or number sequence as floats (a single number as a 1-tuple)."""
    if isinstance(value, _NUMBER_TYPES):
        return (float(value),)
    if (
        isinstance(value, _NOT_ARRAYS)
        or not hasattr(value, "__len__")
        or not all(isinstance(x, _NUMBER_TYPES) for x in value)
    ):
        raise SceneError(f"expected a number or a vector, got {shown(value)}", **at)
    return tuple(float(x) for x in value)


def array(value, at: dict, *, width: int | tuple[int, ...] | None = None, integers: bool = False) -> np.ndarray:
    """An array-valued attribute (a Vt array) as a NumPy array; None reads as empty.

    ``width``: rows of this many components (or one of these), giving an (N, width) float64 array; None: a flat
    (N,) array. ``integers``: the elements must be integers (int64 result). Anything else is a ``SceneError``.
    """
    widths = (width,) if isinstance(width, int) else width
    if value is None:
        return np.zeros((0,) if widths is None else (0, widths[0]), dtype=np.int64 if integers else np.float64)
    if isinstance(value, _NOT_ARRAYS) or not hasattr(value, "__len__"):
        raise SceneError(f"expected an array, got {shown(value)}", **at)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"expected an array of numbers, got {shown(value)}", **at) from exc
    if arr.size == 0:
        return np.zeros((0,) if widths is None else (0, widths[0]), dtype=np.int64 if integers else np.float64)
    if integers:
        if arr.dtype.kind not in "biu" or arr.ndim != 1:
            raise SceneError(f"expected an array of integers, got {shown(value)}", **at)
        return arr.astype(np.int64)
    if arr.dtype.kind not in "biuf":
        raise SceneError(f"expected an array of numbers, got {shown(value)}", **at)
    if widths is None and arr.ndim != 1:
        raise SceneError(f"expected an array of numbers, got rows of {arr.shape[1:]}", **at)
    if widths is not None and (arr.ndim != 2 or arr.shape[1] not in widths):
        want = " or ".join(str(w) for w in widths)
        raise SceneError(f"expected an array of {want}-vectors, got {shown(value)}", **at)
    return arr.astype(np.float64)


def token(value, allowed: tuple[str, ...], at: dict) -> str:
    """A token (or string) that is one of ``allowed``, else ``SceneError``."""
    if not isinstance(value, str) or value not in allowed:
        raise SceneError(f"must be one of {', '.join(allowed)}, got {shown(value)}", **at)
    return value


def tf_message(exc: BaseException) -> str:
    """The text of a pxr ``Tf.ErrorException`` as one line: its diagnostics' commentaries, without USD's C++
    locations; a parser's "file:line:column:" prefix becomes "line L, column C:"."""
    text = str(exc)
    parts = [m.group(1) for m in _TF_DIAGNOSTIC.finditer(text)] or [text]
    located = [p for p in parts if _PARSER_LOCATION.match(p)]
    if located:  # the parser says it twice, once with its location: keep that one
        parts = [_PARSER_LOCATION.sub(_line_column, located[0], count=1)]
    unique = list(dict.fromkeys(" ".join(_PXR_NAMESPACE.sub("", p).split()) for p in parts if p.strip()))
    return "; ".join(unique) or type(exc).__name__


def _line_column(match: re.Match) -> str:
    line, column = match.group(0).rstrip(": ").rsplit(":", 2)[1:]
    return f"line {line}, column {column}: "


@contextmanager
def usd_errors(prim: Usd.Prim, attribute: str = "", time=_DEFAULT_TIME):
    """Turn a ``Tf.ErrorException`` raised by pxr while ``prim`` is read into a one-line ``SceneError``."""
    try:
        yield
    except Tf.ErrorException as exc:
        raise SceneError(tf_message(exc), **where(prim, attribute, time)) from exc
