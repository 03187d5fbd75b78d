"""One resampler: piecewise-linear interpolation of every column of a trajectory.

Used by the ProMP (:func:`coadapt_ros.promp.resample`), the demonstrations
(:func:`coadapt_ros.demonstrations.resample_evenly`) and feedback_node.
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


def resample_phase(values, n_steps):
    """Return ``values`` (T, d), evenly spaced in time, resampled onto ``n_steps`` samples.

    Both are mapped onto the phase [0, 1]: the first and last samples are kept.
    """
    values = np.asarray(values, dtype=float)
    return interpolate(np.linspace(0.0, 1.0, n_steps), np.linspace(0.0, 1.0, values.shape[0]),
                       values)
