"""Checks of given numbers shared by the scene and the reward weights (ValueError on bad input)."""

import math

import numpy as np


def finite_float(value, what):
    """Return ``value`` as a finite float, or raise ValueError.

    Parameters
    ----------
    value : object
        A number (bools are refused: ``True`` is not a weight or a length).
    what : str
        Name used in the error message.

    Returns
    -------
    float
    """
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f'{what} must be a number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{what} must be a number, got {value!r}') from exc
    if not math.isfinite(number):
        raise ValueError(f'{what} must be finite, got {number}')
    return number


def is_integer_at_least(value, least):
    """Return whether ``value`` is an integer (Python or numpy, not a bool) >= ``least``."""
    return (not isinstance(value, bool) and isinstance(value, (int, np.integer))
            and value >= least)


def finite_vector(value, length, what, flatten=False):
    """Return ``value`` as a new read-only float array of shape (length,), or raise ValueError.

    Parameters
    ----------
    value : array_like
        The numbers; a copy is made.
    length : int
        Required number of entries.
    what : str
        Name used in the error messages.
    flatten : bool, optional
        Accept any shape with ``length`` entries (flattened), not only (length,).

    Returns
    -------
    numpy.ndarray
        Shape (length,), finite, not writeable.
    """
    try:
        vec = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f'{what} must be {length} numbers, got {value!r}') from exc
    if flatten:
        vec = vec.reshape(-1)
        if vec.shape != (length,):
            raise ValueError(f'{what} must have {length} entries, got {vec.size}')
    elif vec.shape != (length,):
        raise ValueError(f'{what} must have shape ({length},), got shape {vec.shape}')
    if not np.all(np.isfinite(vec)):
        raise ValueError(f'{what} contains NaN or inf: {vec.tolist()}')
    vec.setflags(write=False)
    return vec


def finite_rows(value, width, what, min_rows=1):
    """Return ``value`` as a new float array of shape (N, width), N >= ``min_rows``.

    Parameters
    ----------
    value : array_like
        The rows; a copy is made.
    width : int
        Required number of columns.
    what : str
        Name used in the error messages.
    min_rows : int, optional
        Fewest rows accepted.

    Returns
    -------
    numpy.ndarray
        Shape (N, width), finite.

    Raises
    ------
    ValueError
        If ``value`` is not numbers, has another shape, or holds NaN or inf.
    """
    try:
        rows = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f'{what} must be a (N, {width}) array of numbers') from None
    if rows.ndim != 2 or rows.shape[1] != width or rows.shape[0] < min_rows:
        raise ValueError(f'{what} must have shape (N >= {min_rows}, {width}), got {rows.shape}')
    if not np.all(np.isfinite(rows)):
        raise ValueError(f'{what} contains NaN or inf')
    return rows
