"""Turn nested numpy values into plain Python (dict, list, int, float, ...) for JSON and YAML."""

import math

import numpy as np


def to_plain(value, strict=False):
    """Return ``value`` with numpy arrays and scalars turned into plain Python types.

    Dicts get string keys, tuples become lists, arrays become (nested) lists; ``value`` itself
    is not modified.

    Parameters
    ----------
    value : object
        Nested dicts, lists, tuples, arrays and scalars.
    strict : bool, optional
        Also make the result valid strict JSON (``allow_nan=False``): non-finite floats
        become None and values of any other non-JSON type their ``str()``. Without it
        (default), numpy scalars become their Python equivalents (``.item()``) and everything
        else is returned as it is.

    Returns
    -------
    object
        The plain copy.
    """
    if isinstance(value, dict):
        return {str(k): to_plain(v, strict) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v, strict) for v in value]
    if isinstance(value, np.ndarray):
        listed = value.tolist()
        return to_plain(listed, strict) if strict else listed
    if strict:
        return _strict_scalar(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _strict_scalar(value):
    """Return a scalar as a strict-JSON value (bool, int, finite float or None, str)."""
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)
