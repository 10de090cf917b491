"""JSON for people and scripts: floats rounded at the boundary, never NaN.

Binary floating point prints ``8.222000000000001`` for a value computed as 8.222. Every
float leaving the program is rounded to 15 significant digits, the most a double holds
exactly in decimal (DBL_DIG): the tails go, nothing a double really knew does (a 1e-15
relative change; a script comparing with its own arithmetic compares within that). NaN
and infinities, which ``json.dumps`` writes as invalid JSON, become ``null``. A text with
lone surrogates (a file name that is not UTF-8, as the OS layer hands it over) is written
with its bytes as ``\\xNN``, as ingest stores such names: strict JSON readers refuse a
lone ``\\udcNN`` escape.
"""

import json
import math
from typing import Any

SIGNIFICANT_DIGITS = 15


def clean(value: Any) -> Any:
    """``value`` with every float rounded (dicts, lists and tuples walked; tuples become
    lists, as JSON has them)."""
    if isinstance(value, str):
        return _text(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return None
        return float(f"{value:.{SIGNIFICANT_DIGITS}g}")
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    return value


def _text(value: str) -> str:
    try:
        value.encode("utf-8")
        return value
    except UnicodeEncodeError:
        pass
    try:  # the OS layer's escapes of undecodable bytes: back to the bytes, shown as \xNN
        return value.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:
        return value.encode("utf-8", "backslashreplace").decode("utf-8")


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`clean` (``value``); strict: no NaN in the output."""
    return json.dumps(clean(value), allow_nan=False, **kwargs)
