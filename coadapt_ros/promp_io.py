"""Reading and writing a fitted ProMP: an ``.npz`` of plain arrays (no pickle), atomically."""

import io
import json
import os
from pathlib import Path
import zipfile
import zlib

import numpy as np

from coadapt_ros.util.fileio import atomic_write_bytes

FORMAT_VERSION = 1


def _as_path(value, what):
    """Return ``value`` as a Path, or raise ValueError naming ``what``."""
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise ValueError(f'{what} must be a path, got {value!r}')
    return Path(value)


def save(model, path):
    """Write the fitted ``model`` to an ``.npz`` file atomically (no pickle).

    Parameters
    ----------
    model : ProMP
    path : str or Path
        Destination file.
    """
    path = _as_path(path, 'ProMP file')
    if path.is_dir():
        raise ValueError(f'cannot save the ProMP: {path} is a folder, not a file name')
    if not path.parent.is_dir():
        raise ValueError(f'cannot save the ProMP: folder {path.parent} does not exist')
    arrays = dict(
        format_version=np.array(FORMAT_VERSION), n_basis=np.array(model.n_basis),
        n_steps=np.array(model.n_steps), n_joints=np.array(model.n_joints),
        centres=model.centres, width=np.array(model.width), ridge=np.array(model.ridge),
        shrinkage=np.array(np.nan if isinstance(model.shrinkage, str) else model.shrinkage),
        shrinkage_mode=np.array(model.shrinkage if isinstance(model.shrinkage, str)
                                else 'fixed'),
        covariance_ridge=np.array(np.nan if isinstance(model.covariance_ridge, str)
                                  else model.covariance_ridge),
        covariance_ridge_used=np.array(np.nan if model.covariance_ridge_used is None
                                       else model.covariance_ridge_used),
        selection=np.array(json.dumps(model.selection)),
        jitter=np.array(model.jitter), normalize=np.array(model.normalize),
        mean_weights=model.mean_weights, weight_covariance=model.weight_covariance,
        noise_variance=model.noise_variance,
        shrinkage_used=np.array(np.nan if model.shrinkage_used is None
                                else model.shrinkage_used),
        n_demonstrations=np.array(model.n_demonstrations))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load(cls, path):
    """Read a model written by :func:`save`.

    Parameters
    ----------
    cls : type
        The model class (:class:`~coadapt_ros.promp.ProMP`).
    path : str or Path

    Returns
    -------
    ProMP
    """
    path = _as_path(path, 'ProMP file')
    if not path.is_file():
        raise ValueError(f'ProMP file not found: {path}')
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f'{path} is not a ProMP .npz file (truncated or corrupt?): '
                         f'{err or type(err).__name__}') from None
    try:
        return _from_arrays(cls, arrays, path)
    except (TypeError, ValueError) as err:
        message = str(err)
        if not message.startswith(str(path)):
            message = f'{path}: {message}'
        raise ValueError(message) from None


def _from_arrays(cls, arrays, path):
    """Return the model of :meth:`load`'s ``arrays`` read from ``path`` (ValueError)."""
    required = ('format_version', 'n_basis', 'n_steps', 'n_joints', 'centres', 'width',
                'ridge', 'shrinkage', 'jitter', 'normalize', 'mean_weights',
                'weight_covariance', 'noise_variance')
    missing = [key for key in required if key not in arrays]
    if missing:
        raise ValueError(f'{path} lacks the fields {missing}')
    if int(arrays['format_version']) != FORMAT_VERSION:
        raise ValueError(f'{path}: unsupported format version '
                         f'{int(arrays["format_version"])}')
    shrinkage = float(arrays['shrinkage'])
    mode = str(arrays.get('shrinkage_mode', 'estimate'))    # files before 'cv': estimate
    ridge = float(arrays.get('covariance_ridge', 0.0))
    out = cls(n_basis=int(arrays['n_basis']), n_steps=int(arrays['n_steps']),
              width=float(arrays['width']), centres=arrays['centres'],
              ridge=float(arrays['ridge']),
              shrinkage=mode if np.isnan(shrinkage) else shrinkage,
              covariance_ridge='cv' if np.isnan(ridge) else ridge,
              jitter=float(arrays['jitter']), n_joints=int(arrays['n_joints']),
              normalize=bool(arrays['normalize']))
    size = out.n_basis * out.n_joints
    mean_w = np.asarray(arrays['mean_weights'], float)
    cov_w = np.asarray(arrays['weight_covariance'], float)
    noise = np.asarray(arrays['noise_variance'], float)
    if (mean_w.shape != (size,) or cov_w.shape != (size, size) or
            noise.shape != (out.n_joints,)):
        raise ValueError(f'{path}: array shapes do not match n_basis and n_joints')
    if not (np.all(np.isfinite(mean_w)) and np.all(np.isfinite(cov_w)) and
            np.all(np.isfinite(noise))):
        raise ValueError(f'{path} contains NaN or inf')
    if np.any(noise <= 0.0):
        raise ValueError(f'{path}: noise variances must be positive, got {noise}')
    scale = max(1.0, float(np.abs(cov_w).max()))
    if np.abs(cov_w - cov_w.T).max() > 1e-9 * scale:
        raise ValueError(f'{path}: the weight covariance is not symmetric')
    if np.linalg.eigvalsh(cov_w).min() < -1e-8 * scale:
        raise ValueError(f'{path}: the weight covariance is not positive semi-definite')
    out.mean_weights, out.weight_covariance, out.noise_variance = mean_w, cov_w, noise
    used = float(arrays.get('shrinkage_used', np.nan))
    out.shrinkage_used = None if np.isnan(used) else used
    used = float(arrays.get('covariance_ridge_used', np.nan))
    out.covariance_ridge_used = None if np.isnan(used) else used
    try:
        selection = json.loads(str(arrays.get('selection', 'null')))
    except ValueError:
        raise ValueError(f'{path}: the selection field is not JSON') from None
    if selection is not None and not isinstance(selection, dict):
        raise ValueError(f'{path}: the selection field is not a JSON object')
    out.selection = selection
    out.n_demonstrations = int(arrays.get('n_demonstrations', 0))
    return out
