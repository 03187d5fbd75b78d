"""Resampling and blending of trajectories: the one home of both.

:func:`resample` maps a trajectory of any length and timing onto evenly spaced samples
(piecewise-linear in every column); :func:`minimum_jerk` is the 0 -> 1 blend used wherever a
motion eases in or out of rest.
"""

import numpy as np


def interpolate(at, where, values):
    """Return ``values`` (N, d) given at ``where`` (N,), linearly interpolated at ``at`` (M,).

    Parameters
    ----------
    at : array_like, shape (M,)
        Where to evaluate (outside ``where``: the end values).
    where : array_like, shape (N,)
        Increasing sample positions (times or phases).
    values : array_like, shape (N, d)
        One column per joint.

    Returns
    -------
    numpy.ndarray, shape (M, d)
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or values.shape[0] != np.shape(where)[0]:
        raise ValueError(f'values must have shape ({np.shape(where)[0]}, d), got '
                         f'{values.shape}')
    return np.column_stack([np.interp(at, where, values[:, j]) for j in range(values.shape[1])])


def resample(values, n_steps, times=None):
    """Resample a trajectory onto ``n_steps`` samples evenly spaced in time.

    Parameters
    ----------
    values : array_like, shape (N, d)
        Samples, N >= 2.
    n_steps : int
        Number of output samples, >= 2.
    times : array_like, shape (N,), optional
        Strictly increasing sample times; evenly spaced if omitted. The output spans
        ``times[0] .. times[-1]``, so the first and last samples are kept.

    Returns
    -------
    numpy.ndarray, shape (n_steps, d)
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or values.shape[0] < 2:
        raise ValueError(f'a trajectory to resample must have shape (N >= 2, d), got '
                         f'{values.shape}')
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 2:
        raise ValueError(f'n_steps must be an integer >= 2, got {n_steps!r}')
    if times is None:
        where = np.linspace(0.0, 1.0, values.shape[0])
    else:
        where = np.asarray(times, dtype=float)
        if where.shape != (values.shape[0],) or not np.all(np.isfinite(where)):
            raise ValueError(f'times must be {values.shape[0]} finite numbers, got shape '
                             f'{where.shape}')
        if np.any(np.diff(where) <= 0.0):
            raise ValueError('times must be strictly increasing')
    return interpolate(np.linspace(where[0], where[-1], int(n_steps)), where, values)


def minimum_jerk(u):
    """Return the minimum-jerk blend ``10 u^3 - 15 u^4 + 6 u^5`` of u (clipped to [0, 1]).

    Parameters
    ----------
    u : array_like
        Phase of the blend; 0 at its start, 1 at its end.

    Returns
    -------
    numpy.ndarray or float
        Same shape as ``u``, from 0 to 1 with zero velocity and acceleration at both ends.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)
