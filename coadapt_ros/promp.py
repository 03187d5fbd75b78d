"""Probabilistic Movement Primitives (Paraschos et al. 2013) over joint trajectories.

A trajectory of ``n_joints`` joints over ``n_steps`` time steps is modelled as
``y_j(t) = psi(z_t) . w_j + eps`` with normalised Gaussian basis functions ``psi`` over the phase
``z_t = t / (n_steps - 1)`` in [0, 1]. Each demonstration's weights are fitted by ridge
regression; a Gaussian ``N(mu_w, Sigma_w)`` over the stacked weights
``w = [w_1; ...; w_d]`` (joint-major, ``n_basis * n_joints`` long) is estimated with the full
covariance, cross-joint terms included.

Regularisation of ``Sigma_w``: shrinkage, not an inverse-Wishart prior. With N demonstrations
the maximum-likelihood covariance of the 70 weights has rank at most N - 1. We shrink its
off-diagonal part towards the diagonal target (Schaefer and Strimmer 2005, "target D") and may
add a small ridge ``rho * mean(diag) * I``, plus a tiny jitter. Why shrinkage:

- it keeps every weight's own variance at its maximum-likelihood value, so the +-2 sigma band
  (which the adaptation stage reads as "freedom to deviate") keeps the spread of the demos;
  an inverse-Wishart prior needs at least 70 prior degrees of freedom for a 70-dimensional
  covariance, which with 20-50 demonstrations would let the prior's scale dominate the band;
- the result is positive definite whenever the intensity, the ridge or the jitter is positive.

How much to shrink is chosen by default from the demonstrations at hand, by the error the
model makes on the task it is used for (``shrinkage='cv'``, ``covariance_ridge='cv'``):
leave-one-out (or k-fold) inside the training set, each held-out demonstration is predicted
by the model of the others conditioned on its own start and goal, and the intensity and ridge
with the lowest median joint RMSE are kept (:func:`select_regularisation`). The Schaefer-Strimmer
estimate minimises the error of the covariance entries, not of the conditioned mean: on real
kinesthetic recordings it comes out around 0.15 and weakens the cross-joint and cross-time
coupling that conditioning relies on. It stays available as ``shrinkage='estimate'``.

Conditioning on a start and a goal uses Cholesky solves of the small (2 d x 2 d) innovation
covariance, never an explicit inverse; covariances are symmetrised and variances clipped at 0.
"""

import io
import os
import json
from pathlib import Path
import zipfile
import zlib

import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError

from coadapt_ros.fileio import atomic_write_bytes
from coadapt_ros.resampling import resample

FORMAT_VERSION = 1
#: Shrinkage intensities tried by the held-out selection (the Schaefer-Strimmer estimate is
#: tried as well).
SHRINKAGE_GRID = (0.0, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0)
#: Ridges tried, relative to the mean weight variance (added to the diagonal of ``Sigma_w``).
RIDGE_GRID = (0.0, 1e-4, 1e-3, 1e-2)
#: Largest distance (rad) a selected model's conditioned mean may keep from a held-out start or
#: goal (with the selection's conditioning noise).
ENDPOINT_TOLERANCE = 1e-3
#: Largest number of folds: leave-one-out up to this many demonstrations, k-fold beyond.
MAX_FOLDS = 60
_MODES = ('cv', 'estimate')


def default_centres(n_basis):
    """Return ``n_basis`` centres spaced evenly with one centre past each end of [0, 1].

    For ``n_basis = 10`` this is ``[-1/7, linspace(0, 1, 8), 8/7]``.

    Parameters
    ----------
    n_basis : int
        Number of basis functions (at least 3).

    Returns
    -------
    ndarray, shape (n_basis,)
    """
    if int(n_basis) != n_basis or n_basis < 3:
        raise ValueError(f'n_basis must be an integer >= 3 for the default centres, '
                         f'got {n_basis!r}')
    spacing = 1.0 / (n_basis - 3)
    return np.linspace(-spacing, 1.0 + spacing, int(n_basis))


def gaussian_basis(phase, centres, width, normalize=True):
    """Evaluate Gaussian basis functions at the given phases.

    Parameters
    ----------
    phase : array_like, shape (T,)
        Phase values (normally in [0, 1]).
    centres : array_like, shape (n,)
        Centres of the Gaussians.
    width : float
        Standard deviation of every Gaussian (in phase units).
    normalize : bool
        Divide each row by its sum, so the functions form a partition of unity.

    Returns
    -------
    ndarray, shape (T, n)
    """
    phase = np.asarray(phase, dtype=float).reshape(-1, 1)
    centres = np.asarray(centres, dtype=float).reshape(1, -1)
    psi = np.exp(-0.5 * ((phase - centres) / width) ** 2)
    if normalize:
        psi = psi / psi.sum(axis=1, keepdims=True)
    return psi


def shrinkage_estimate(weights):
    """Schaefer-Strimmer (2005) intensity for shrinking towards the diagonal ("target D").

    Parameters
    ----------
    weights : ndarray, shape (N, D)
        One weight vector per row, N >= 2.

    Returns
    -------
    float
        Intensity in [0, 1]; 1 when the sample correlations are all zero.
    """
    n = weights.shape[0]
    centred = weights - weights.mean(axis=0)
    sample = centred.T @ centred / n
    # sum_k (x_ki x_kj - s_ij)^2 without forming the (N, D, D) products
    squares = centred ** 2
    scatter_of_entries = squares.T @ squares - n * sample ** 2
    var_of_entries = np.clip(scatter_of_entries, 0.0, None) / (n * (n - 1))
    off = ~np.eye(sample.shape[0], dtype=bool)
    denominator = np.sum(sample[off] ** 2)
    intensity = 1.0 if denominator <= 0.0 else np.sum(var_of_entries[off]) / denominator
    return float(np.clip(intensity, 0.0, 1.0))


def shrink_covariance(weights, shrinkage=None, jitter=1e-10, ridge=0.0):
    """Maximum-likelihood covariance with its off-diagonal part shrunk towards the diagonal.

    Parameters
    ----------
    weights : ndarray, shape (N, D)
        One weight vector per row, N >= 2.
    shrinkage : float in [0, 1], optional
        Shrinkage intensity; ``None`` estimates it (:func:`shrinkage_estimate`).
    jitter : float
        Added to the diagonal so the result is positive definite even with zero spread.
    ridge : float
        Further added to the diagonal, relative to the mean of the sample variances.

    Returns
    -------
    cov : ndarray, shape (D, D)
        Symmetric positive definite covariance.
    intensity : float
        The shrinkage intensity used.
    """
    n = weights.shape[0]
    centred = weights - weights.mean(axis=0)
    sample = centred.T @ centred / n
    intensity = shrinkage_estimate(weights) if shrinkage is None else float(shrinkage)
    cov = (1.0 - intensity) * sample
    diagonal = np.diag(sample)
    cov[np.diag_indices_from(cov)] = diagonal + jitter + ridge * float(np.mean(diagonal))
    return 0.5 * (cov + cov.T), intensity


def fold_indices(n_demos, folds=None):
    """Assign demonstrations to cross-validation folds (deterministic, interleaved).

    Parameters
    ----------
    n_demos : int
        Number of demonstrations, >= 3.
    folds : int, optional
        Number of folds; default leave-one-out up to :data:`MAX_FOLDS` demonstrations, else
        :data:`MAX_FOLDS` folds.

    Returns
    -------
    ndarray of int, shape (n_demos,)
        Fold of each demonstration, in ``0 ... k - 1``; every fold leaves >= 2 for training.
    """
    if folds is None:
        folds = min(n_demos, MAX_FOLDS)
    if int(folds) != folds or not 2 <= folds <= n_demos:
        raise ValueError(f'folds must be an integer in [2, {n_demos}], got {folds!r}')
    assignment = np.arange(n_demos) % int(folds)
    if np.max(np.bincount(assignment, minlength=int(folds))) > n_demos - 2:
        raise ValueError(f'{folds} folds of {n_demos} demonstrations leave fewer than 2 to '
                         'train on')
    return assignment


def held_out_errors(weights, rss, observed, basis, shrinkages, ridges, noise=1e-6,
                    jitter=1e-10, folds=None):
    """Held-out conditioning error of every (shrinkage, ridge) pair, on the same folds.

    For each fold the weight distribution of the other demonstrations is regularised with each
    pair, conditioned on every held-out demonstration's own first and last joint state, and
    its mean compared with that demonstration: the RMSE over all steps and joints, computed
    exactly from the weights (``|Phi dw|^2`` plus the demonstration's own fit residual).

    Parameters
    ----------
    weights : ndarray, shape (N, n_joints * n_basis)
        Joint-major weights of each demonstration.
    rss : ndarray, shape (N,)
        Sum of squared fit residuals of each demonstration (rad^2).
    observed : ndarray, shape (N, 2, n_joints)
        First and last joint state of each (resampled) demonstration.
    basis : ndarray, shape (T, n_basis)
    shrinkages, ridges : sequence of float
        Candidate intensities in [0, 1] and relative ridges >= 0.
    noise : float
        Conditioning noise variance (rad^2).
    jitter : float
        Diagonal jitter of ``Sigma_w``.
    folds : int, optional
        See :func:`fold_indices`.

    Returns
    -------
    errors : ndarray, shape (len(shrinkages), len(ridges), N)
        Joint RMSE (rad) of each held-out demonstration.
    misses : ndarray, shape (len(shrinkages), len(ridges), N)
        Largest distance (rad, over the joints) of the conditioned mean from the held-out
        start and goal it was conditioned on.
    """
    n_demos, size = weights.shape
    n_steps, n_basis = basis.shape
    n_joints = size // n_basis
    fold = fold_indices(n_demos, folds)
    k = int(fold.max()) + 1
    member = np.zeros((k, n_demos))
    member[fold, np.arange(n_demos)] = 1.0
    train = 1.0 - member                                         # (k, N)
    counts = train.sum(axis=1)                                   # (k,)
    means = train @ weights / counts[:, None]                    # (k, D)
    # ML covariance of each fold's training set, from one (k, D, D) batch
    outer = (weights[:, :, None] * weights[:, None, :]).reshape(n_demos, size * size)
    second = (train @ outer).reshape(k, size, size) / counts[:, None, None]
    covs = second - means[:, :, None] * means[:, None, :]
    diagonals = np.einsum('kii->ki', covs)                       # (k, D)
    # observation rows: every joint at the first and the last step
    obs = np.zeros((2, n_joints, n_joints, n_basis))
    joints = np.arange(n_joints)
    obs[0, joints, joints, :] = basis[0]
    obs[1, joints, joints, :] = basis[-1]
    obs = obs.reshape(2 * n_joints, size)                        # (m, D)
    cov_obs = covs @ obs.T                                       # (k, D, m)
    obs_cov_obs = obs @ cov_obs                                  # (k, m, m)
    gram = basis.T @ basis
    m = obs.shape[0]
    residual = observed.reshape(n_demos, m) - means[fold] @ obs.T     # (N, m)
    offset = weights - means[fold]                               # w_i - mu: (N, D)
    out = np.empty((len(shrinkages), len(ridges), n_demos))
    misses = np.empty_like(out)
    for a, shrinkage in enumerate(shrinkages):
        for b, ridge in enumerate(ridges):
            added = (shrinkage * diagonals + jitter +
                     ridge * diagonals.mean(axis=1, keepdims=True))        # (k, D)
            cross = (1.0 - shrinkage) * cov_obs + added[:, :, None] * obs.T[None]
            innovation = ((1.0 - shrinkage) * obs_cov_obs +
                          (obs[None] * added[:, None, :]) @ obs.T + noise * np.eye(m))
            gain_input = np.linalg.solve(innovation[fold], residual[:, :, None])[:, :, 0]
            delta = np.einsum('ndm,nm->nd', cross[fold], gain_input) - offset    # (N, D)
            per_joint = delta.reshape(n_demos, n_joints, n_basis)
            sq = np.einsum('njb,bc,njc->n', per_joint, gram, per_joint) + rss
            out[a, b] = np.sqrt(np.clip(sq, 0.0, None) / (n_steps * n_joints))
            # the mean misses the observation by noise * innovation^-1 * residual
            misses[a, b] = noise * np.abs(gain_input).max(axis=1)
    return out, misses


def select_regularisation(weights, rss, observed, basis, noise=1e-6, jitter=1e-10,
                          folds=None, shrinkages=None, ridges=None):
    """Choose the covariance shrinkage and ridge by held-out conditioning error.

    The candidates are :data:`SHRINKAGE_GRID` with the Schaefer-Strimmer estimate of all the
    weights added, times :data:`RIDGE_GRID` (or the given sequences). Of the pairs whose
    conditioned means pass within :data:`ENDPOINT_TOLERANCE` of every held-out start and
    goal (a covariance too close to the demonstrations' span cannot reach a start outside
    it), the one with the lowest median held-out joint RMSE (:func:`held_out_errors`) wins,
    ties going to the stronger regularisation; when none does, the one that misses least.

    Parameters
    ----------
    weights, rss, observed, basis, noise, jitter, folds
        As for :func:`held_out_errors`.
    shrinkages, ridges : sequence of float, optional
        Candidates to try instead of the grids (a single value fixes that setting).

    Returns
    -------
    dict
        ``shrinkage``, ``covariance_ridge`` (the chosen values), ``cv_error_median`` and
        ``cv_error_mean`` (rad, of the chosen pair), ``cv_endpoint_miss`` (rad, its worst
        distance from a held-out start or goal), ``estimated_shrinkage`` and
        ``cv_error_estimated`` (median with the estimate and the chosen ridge), ``folds``
        and ``candidates`` (how many pairs were tried).
    """
    estimate = shrinkage_estimate(weights)
    if shrinkages is None:
        shrinkages = sorted(set(SHRINKAGE_GRID) | {estimate})
    shrinkages = [float(v) for v in shrinkages]
    ridges = [float(v) for v in (RIDGE_GRID if ridges is None else ridges)]
    estimate_row = shrinkages + [estimate] if estimate not in shrinkages else shrinkages
    errors, misses = held_out_errors(weights, rss, observed, basis, estimate_row, ridges,
                                     noise, jitter, folds)
    medians = np.median(errors, axis=2)
    worst_miss = misses.max(axis=2)
    best, best_key = None, None
    for a, shrinkage in enumerate(shrinkages):
        for b, ridge in enumerate(ridges):
            reaches = worst_miss[a, b] <= ENDPOINT_TOLERANCE
            key = (not reaches, 0.0 if reaches else float(worst_miss[a, b]),
                   round(float(medians[a, b]), 12), -shrinkage, -ridge)
            if best_key is None or key < best_key:
                best, best_key = (a, b), key
    a, b = best
    return dict(shrinkage=shrinkages[a], covariance_ridge=ridges[b],
                cv_error_median=float(medians[a, b]),
                cv_error_mean=float(errors[a, b].mean()),
                cv_endpoint_miss=float(worst_miss[a, b]),
                estimated_shrinkage=estimate,
                cv_error_estimated=float(medians[estimate_row.index(estimate), b]),
                folds=int(fold_indices(weights.shape[0], folds).max()) + 1,
                candidates=len(shrinkages) * len(ridges))


def _is_integer(value):
    """Return whether ``value`` is an integer number (an integral float counts, a bool not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    return bool(np.isfinite(value)) and int(value) == value


def _as_path(value, what):
    """Return ``value`` as a Path, or raise ValueError naming ``what``."""
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise ValueError(f'{what} must be a path, got {value!r}')
    return Path(value)


def _psd_factor(cov):
    """Return ``L`` with ``L @ L.T == cov`` for a symmetric positive semi-definite ``cov``."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def _as_rng(rng):
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


class ProMP:
    """Probabilistic movement primitive over ``n_joints`` joint trajectories.

    Parameters
    ----------
    n_basis : int
        Number of Gaussian basis functions per joint.
    n_steps : int
        Number of time steps of the modelled trajectory (phase 0 ... 1).
    width : float, optional
        Standard deviation of the Gaussians; default: the spacing of the centres.
    centres : array_like, shape (n_basis,), optional
        Basis centres over the phase; default :func:`default_centres` (one past each end).
    ridge : float
        Ridge (Tikhonov) factor of the per-demonstration weight regression.
    shrinkage : {'cv', 'estimate'} or float in [0, 1] or None
        Covariance shrinkage intensity. ``'cv'`` (default) chooses it by held-out
        conditioning error on the demonstrations given to :meth:`fit` (see
        :func:`select_regularisation`); ``'estimate'`` or ``None`` uses the Schaefer-Strimmer
        estimate; a number fixes it.
    covariance_ridge : 'cv' or float >= 0
        Variance added to the diagonal of ``Sigma_w``, relative to the mean weight variance;
        ``'cv'`` (default) chooses it together with the shrinkage (0 unless the shrinkage is
        ``'cv'`` too).
    cv_folds : int, optional
        Folds of the selection; default leave-one-out (up to :data:`MAX_FOLDS` folds).
    cv_noise : float
        Conditioning noise variance (rad^2) used by the selection, as in :meth:`condition`.
    jitter : float
        Variance (rad^2) added to the diagonal of ``Sigma_w`` so it stays positive definite.
    n_joints : int
        Number of joints (7 for Baxter's arm).
    normalize : bool
        Normalise the basis functions to a partition of unity.

    Attributes
    ----------
    shrinkage_used, covariance_ridge_used : float
        The regularisation of the fitted ``Sigma_w``.
    selection : dict or None
        What the held-out selection chose and its cross-validated error (see
        :func:`select_regularisation`), ``None`` when nothing was selected; a caller that
        selected more (e.g. the rest trimming) may add its own entries.
    """

    def __init__(self, n_basis=10, n_steps=200, width=None, centres=None, ridge=1e-6,
                 shrinkage='cv', jitter=1e-10, n_joints=7, normalize=True,
                 covariance_ridge='cv', cv_folds=None, cv_noise=1e-6):
        if not _is_integer(n_steps) or n_steps < 2:
            raise ValueError(f'n_steps must be an integer >= 2, got {n_steps!r}')
        if not _is_integer(n_joints) or n_joints < 1:
            raise ValueError(f'n_joints must be a positive integer, got {n_joints!r}')
        if not _is_integer(n_basis) or n_basis < 1:
            raise ValueError(f'n_basis must be a positive integer, got {n_basis!r}')
        if centres is None:
            centres = default_centres(n_basis)
        centres = np.array(centres, dtype=float).ravel()
        if centres.shape != (n_basis,) or not np.all(np.isfinite(centres)):
            raise ValueError(f'centres must be {n_basis} finite numbers, got {centres!r}')
        if width is None:
            width = float(np.mean(np.diff(np.sort(centres)))) if n_basis > 1 else 1.0
        if not np.isfinite(width) or width <= 0.0:
            raise ValueError(f'width must be a positive number, got {width!r}')
        for name, value in (('ridge', ridge), ('jitter', jitter)):
            if not np.isfinite(value) or value < 0.0:
                raise ValueError(f'{name} must be a non-negative number, got {value!r}')
        if shrinkage is None:
            shrinkage = 'estimate'
        if isinstance(shrinkage, str):
            if shrinkage not in _MODES:
                raise ValueError(f"shrinkage must be 'cv', 'estimate', None or a number in "
                                 f"[0, 1], got {shrinkage!r}")
        elif not 0.0 <= shrinkage <= 1.0:
            raise ValueError(f'shrinkage must be in [0, 1], \'cv\' or \'estimate\', '
                             f'got {shrinkage!r}')
        if isinstance(covariance_ridge, str):
            if covariance_ridge != 'cv':
                raise ValueError(f"covariance_ridge must be 'cv' or a number >= 0, "
                                 f"got {covariance_ridge!r}")
        elif not np.isfinite(covariance_ridge) or covariance_ridge < 0.0:
            raise ValueError(f'covariance_ridge must be a non-negative number or \'cv\', '
                             f'got {covariance_ridge!r}')
        if cv_folds is not None and (int(cv_folds) != cv_folds or cv_folds < 2):
            raise ValueError(f'cv_folds must be an integer >= 2 or None, got {cv_folds!r}')
        if not np.isfinite(cv_noise) or cv_noise <= 0.0:
            raise ValueError(f'cv_noise must be a positive variance, got {cv_noise!r}')
        self.n_basis = int(n_basis)
        self.n_steps = int(n_steps)
        self.n_joints = int(n_joints)
        self.centres = centres
        self.width = float(width)
        self.ridge = float(ridge)
        self.shrinkage = shrinkage if isinstance(shrinkage, str) else float(shrinkage)
        self.covariance_ridge = (covariance_ridge if isinstance(covariance_ridge, str)
                                 else float(covariance_ridge))
        self.cv_folds = None if cv_folds is None else int(cv_folds)
        self.cv_noise = float(cv_noise)
        self.jitter = float(jitter)
        self.normalize = bool(normalize)
        self.phase = np.linspace(0.0, 1.0, self.n_steps)
        self.basis = gaussian_basis(self.phase, self.centres, self.width, self.normalize)
        self.basis.setflags(write=False)  # shared by conditioned copies
        self.phase.setflags(write=False)
        self.mean_weights = None        # (n_basis * n_joints,)
        self.weight_covariance = None   # (n_basis * n_joints, n_basis * n_joints)
        self.noise_variance = None      # (n_joints,) residual variance of the weight fits
        self.shrinkage_used = None
        self.covariance_ridge_used = None
        self.selection = None
        self.n_demonstrations = 0

    # ------------------------------------------------------------------ properties
    @property
    def is_fitted(self):
        """Whether the weight distribution is known (fitted, conditioned or loaded)."""
        return self.mean_weights is not None

    def _require_fitted(self, what):
        if not self.is_fitted:
            raise ValueError(f'ProMP.{what}() called before fit() (or load())')

    # ------------------------------------------------------------------ learning
    def _check_demos(self, demos):
        if isinstance(demos, np.ndarray) and demos.ndim == 3:
            demos = list(demos)
        try:
            demos = list(demos)
        except TypeError:
            raise ValueError('demos must be a list of (T_i, n_joints) arrays') from None
        if len(demos) < 2:
            raise ValueError(f'need at least 2 demonstrations, got {len(demos)}')
        return [self._check_trajectory(demo, f'demonstration {i}')
                for i, demo in enumerate(demos)]

    def _check_trajectory(self, trajectory, name):
        try:
            traj = np.array(trajectory, dtype=float)  # a copy: the caller's array is untouched
        except (TypeError, ValueError):
            raise ValueError(f'{name} is not a numeric array') from None
        if traj.ndim != 2 or traj.shape[1] != self.n_joints:
            raise ValueError(f'{name} must have shape (T, {self.n_joints}) '
                             f'(wrong joint count?), got {traj.shape}')
        if traj.shape[0] < 2:
            raise ValueError(f'{name} has {traj.shape[0]} sample(s); at least 2 are needed')
        if not np.all(np.isfinite(traj)):
            raise ValueError(f'{name} contains NaN or inf')
        return traj

    def fit_weights(self, trajectory):
        """Ridge-regress the basis weights of one trajectory.

        Parameters
        ----------
        trajectory : ndarray, shape (n_steps, n_joints)
            Already resampled to ``n_steps``.

        Returns
        -------
        weights : ndarray, shape (n_basis * n_joints,)
            Joint-major stacked weights.
        residual_var : ndarray, shape (n_joints,)
            Mean squared residual per joint.
        """
        gram = self.basis.T @ self.basis + self.ridge * np.eye(self.n_basis)
        per_joint = cho_solve(cho_factor(gram), self.basis.T @ trajectory)  # (n, d)
        residual = trajectory - self.basis @ per_joint
        return per_joint.T.ravel(), np.mean(residual ** 2, axis=0)

    def fit(self, demos):
        """Learn the weight distribution from demonstrations.

        Parameters
        ----------
        demos : sequence of array_like, each shape (T_i, n_joints)
            At least two demonstrations of any lengths T_i >= 2, samples equally spaced in
            time; each is resampled to ``n_steps`` over normalised time. Not modified.

        Returns
        -------
        ProMP
            ``self``, fitted; with ``'cv'`` settings and at least 3 demonstrations,
            :attr:`selection` says what was chosen and its cross-validated error.
        """
        demos = self._check_demos(demos)
        resampled = [resample(demo, self.n_steps) for demo in demos]
        fits = [self.fit_weights(demo) for demo in resampled]
        weights = np.array([w for w, _ in fits])
        residuals = np.array([r for _, r in fits])                   # (N, d) mean squares
        shrinkage, ridge = self.shrinkage, self.covariance_ridge
        self.selection = None
        if 'cv' in (shrinkage, ridge) and len(demos) >= 3:
            self.selection = select_regularisation(
                weights, self.n_steps * residuals.sum(axis=1),
                np.array([demo[[0, -1]] for demo in resampled]), self.basis,
                noise=self.cv_noise, jitter=self.jitter, folds=self._folds(len(demos)),
                shrinkages=None if shrinkage == 'cv' else [self._fixed_shrinkage(weights)],
                ridges=None if ridge == 'cv' else [ridge])
            shrinkage = self.selection['shrinkage']
            ridge = self.selection['covariance_ridge']
        else:  # fixed settings, or too few demonstrations to hold any out
            shrinkage = self._fixed_shrinkage(weights)
            ridge = 0.0 if ridge == 'cv' else ridge
        self.mean_weights = weights.mean(axis=0)
        self.weight_covariance, self.shrinkage_used = shrink_covariance(
            weights, shrinkage, self.jitter, ridge)
        self.covariance_ridge_used = float(ridge)
        self.noise_variance = np.maximum(residuals.mean(axis=0), 1e-12)
        self.n_demonstrations = len(demos)
        return self

    def _fixed_shrinkage(self, weights):
        """Return the intensity when it is not selected: the estimate or the given number."""
        if isinstance(self.shrinkage, str):
            return shrinkage_estimate(weights)
        return self.shrinkage

    def _folds(self, n_demos):
        return None if self.cv_folds is None else min(self.cv_folds, n_demos)

    # ------------------------------------------------------------------ conditioning
    def _joint_vector(self, value, name):
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be {self.n_joints} numbers') from None
        if arr.shape != (self.n_joints,):
            raise ValueError(f'{name} must have shape ({self.n_joints},), got {arr.shape}')
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} contains NaN or inf')
        return arr

    def _noise_vector(self, noise):
        arr = np.array(noise, dtype=float)
        if arr.ndim == 0:
            arr = np.full(self.n_joints, float(arr))
        if arr.shape != (self.n_joints,):
            raise ValueError(f'noise must be a scalar or have shape ({self.n_joints},), '
                             f'got {arr.shape}')
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
            raise ValueError(f'noise variances must be positive and finite, got {arr}')
        return arr

    def _observation_matrix(self, steps):
        """Rows of ``Psi*^T`` for observing every joint at ``steps``: (len * d, n * d)."""
        n, d = self.n_basis, self.n_joints
        obs = np.zeros((len(steps), d, d, n))
        for k, step in enumerate(steps):
            obs[k, np.arange(d), np.arange(d), :] = self.basis[step]
        return obs.reshape(len(steps) * d, d * n)

    def _empty_like(self):
        """Return an unfitted copy with the same settings (the basis is shared, read-only)."""
        out = object.__new__(ProMP)
        out.__dict__.update(self.__dict__)
        out.centres = self.centres.copy()
        return out

    def condition_on(self, steps, values, noise):
        """Condition the weights on observed joint values at given time steps.

        Parameters
        ----------
        steps : sequence of int
            Time step indices in [0, n_steps - 1].
        values : ndarray, shape (len(steps), n_joints)
            Observed joint values.
        noise : float or array_like, shape (n_joints,)
            Observation noise variance (rad^2), for all joints or per joint.

        Returns
        -------
        ProMP
            A new, conditioned primitive; ``self`` is unchanged.
        """
        self._require_fitted('condition_on')
        try:
            given = np.atleast_1d(np.asarray(steps, dtype=float))
        except (TypeError, ValueError):
            raise ValueError(f'steps must be integer time step indices, got {steps!r}') from None
        if given.ndim != 1 or not np.all(np.isfinite(given)) or np.any(given != np.round(given)):
            raise ValueError(f'steps must be integer time step indices, got {steps!r}')
        steps = [int(k) for k in given]
        if not steps or min(steps) < 0 or max(steps) >= self.n_steps:
            raise ValueError(f'steps must be indices in [0, {self.n_steps - 1}], got {steps}')
        values = np.asarray(values, dtype=float)
        if values.shape != (len(steps), self.n_joints) or not np.all(np.isfinite(values)):
            raise ValueError(f'values must be finite with shape ({len(steps)}, '
                             f'{self.n_joints}), got shape {values.shape}')
        noise = self._noise_vector(noise)
        obs = self._observation_matrix(steps)                   # (m, D)
        cov_w = self.weight_covariance
        cross = cov_w @ obs.T                                   # (D, m)
        innovation = obs @ cross + np.diag(np.tile(noise, len(steps)))
        innovation = 0.5 * (innovation + innovation.T)
        try:
            factor = cho_factor(innovation)
        except LinAlgError:
            raise ValueError('conditioning failed: innovation covariance is not positive '
                             'definite (increase noise)') from None
        residual = values.ravel() - obs @ self.mean_weights
        out = self._empty_like()
        out.mean_weights = self.mean_weights + cross @ cho_solve(factor, residual)
        posterior = cov_w - cross @ cho_solve(factor, cross.T)
        out.weight_covariance = 0.5 * (posterior + posterior.T)
        out.noise_variance = self.noise_variance.copy()
        out.shrinkage_used = self.shrinkage_used
        out.covariance_ridge_used = self.covariance_ridge_used
        out.selection = None if self.selection is None else dict(self.selection)
        out.n_demonstrations = self.n_demonstrations
        return out

    def condition(self, start, goal, noise=1e-6):
        """Condition jointly on the first and last joint states.

        Parameters
        ----------
        start, goal : array_like, shape (n_joints,)
            Desired joint states at phase 0 and phase 1 (rad).
        noise : float or array_like, shape (n_joints,)
            Observation noise variance ``Sigma_y*`` (rad^2), the accuracy of start and goal.

        Returns
        -------
        ProMP
            A new primitive whose mean passes through ``start`` and ``goal``.
        """
        self._require_fitted('condition')
        values = np.vstack([self._joint_vector(start, 'start'),
                            self._joint_vector(goal, 'goal')])
        return self.condition_on([0, self.n_steps - 1], values, self._noise_vector(noise))

    # ------------------------------------------------------------------ evaluation
    def _basis_at(self, phase):
        if phase is None:
            return self.basis
        phase = np.asarray(phase, dtype=float)
        if phase.ndim != 1 or not np.all(np.isfinite(phase)):
            raise ValueError(f'phase must be a 1-D array of finite numbers, got {phase!r}')
        return gaussian_basis(phase, self.centres, self.width, self.normalize)

    def mean(self, phase=None):
        """Return the mean trajectory.

        Parameters
        ----------
        phase : array_like, shape (T,), optional
            Phases in [0, 1] to evaluate at; default the model's ``n_steps`` steps.

        Returns
        -------
        ndarray, shape (n_steps, n_joints) or (T, n_joints)
        """
        self._require_fitted('mean')
        basis = self._basis_at(phase)
        return basis @ self.mean_weights.reshape(self.n_joints, self.n_basis).T

    def variance(self, phase=None, include_noise=False):
        """Return the per-time, per-joint variance of the trajectory (clipped at 0).

        Parameters
        ----------
        phase : array_like, shape (T,), optional
            Phases in [0, 1] to evaluate at; default the model's ``n_steps`` steps.
        include_noise : bool
            Add the i.i.d. residual noise of the fits (the variance of a recorded sample rather
            than of the underlying smooth trajectory).

        Returns
        -------
        ndarray, shape (n_steps, n_joints) or (T, n_joints)
            The diagonal ``sigma_j^2(t)`` of ``Sigma_D(t)``.
        """
        self._require_fitted('variance')
        basis = self._basis_at(phase)
        n, d = self.n_basis, self.n_joints
        joints = np.arange(d)
        blocks = self.weight_covariance.reshape(d, n, d, n)[joints, :, joints, :]  # (d, n, n)
        var = np.sum((basis @ blocks) * basis, axis=-1).T
        if include_noise:
            var = var + self.noise_variance
        return np.clip(var, 0.0, None)

    def sample(self, k, rng=None):
        """Draw trajectories from the model (without the i.i.d. residual noise).

        Parameters
        ----------
        k : int
            Number of samples.
        rng : numpy.random.Generator or int or None
            Random generator or seed.

        Returns
        -------
        ndarray, shape (k, n_steps, n_joints)
        """
        self._require_fitted('sample')
        if not _is_integer(k) or k < 0:
            raise ValueError(f'k must be a non-negative integer, got {k!r}')
        rng = _as_rng(rng)
        factor = _psd_factor(self.weight_covariance)
        weights = self.mean_weights + rng.standard_normal((int(k), factor.shape[1])) @ factor.T
        per_joint = weights.reshape(int(k), self.n_joints, self.n_basis)
        return np.einsum('tn,kjn->ktj', self.basis, per_joint)

    def log_likelihood(self, trajectory):
        """Log density of a trajectory under the model.

        The trajectory is resampled to ``n_steps`` like a demonstration; the density is the
        exact marginal ``N(vec(Y) | Phi mu_w, Phi Sigma_w Phi^T + Sigma_y)`` over all
        ``n_steps * n_joints`` values (temporal correlations included), evaluated with the
        Woodbury identity.

        Parameters
        ----------
        trajectory : array_like, shape (T, n_joints)
            T >= 2 samples equally spaced in time.

        Returns
        -------
        float
        """
        self._require_fitted('log_likelihood')
        traj = self._check_trajectory(trajectory, 'trajectory')
        y = resample(traj, self.n_steps)
        d, t = self.n_joints, self.n_steps
        residual = (y - self.mean()).T                         # (d, T) joint-major
        inv_noise = 1.0 / self.noise_variance                  # (d,)
        factor = _psd_factor(self.weight_covariance)           # (D, D)
        # A^T R^-1 A is block diagonal with blocks Phi^T Phi / sigma_j^2
        gram = self.basis.T @ self.basis
        precision_blocks = np.kron(np.diag(inv_noise), gram)   # (D, D)
        inner = np.eye(factor.shape[1]) + factor.T @ precision_blocks @ factor
        projected = factor.T @ ((residual @ self.basis) * inv_noise[:, None]).ravel()
        chol = cho_factor(0.5 * (inner + inner.T))
        quad = (np.sum(residual ** 2 * inv_noise[:, None]) -
                projected @ cho_solve(chol, projected))
        logdet = t * np.sum(np.log(self.noise_variance)) + 2.0 * np.sum(
            np.log(np.diag(chol[0])))
        return float(-0.5 * (quad + logdet + t * d * np.log(2.0 * np.pi)))

    # ------------------------------------------------------------------ persistence
    def save(self, path):
        """Write the model to an ``.npz`` file atomically (no pickle).

        Parameters
        ----------
        path : str or Path
            Destination file.
        """
        self._require_fitted('save')
        path = _as_path(path, 'ProMP file')
        if path.is_dir():
            raise ValueError(f'cannot save the ProMP: {path} is a folder, not a file name')
        if not path.parent.is_dir():
            raise ValueError(f'cannot save the ProMP: folder {path.parent} does not exist')
        arrays = dict(
            format_version=np.array(FORMAT_VERSION), n_basis=np.array(self.n_basis),
            n_steps=np.array(self.n_steps), n_joints=np.array(self.n_joints),
            centres=self.centres, width=np.array(self.width), ridge=np.array(self.ridge),
            shrinkage=np.array(np.nan if isinstance(self.shrinkage, str) else self.shrinkage),
            shrinkage_mode=np.array(self.shrinkage if isinstance(self.shrinkage, str)
                                    else 'fixed'),
            covariance_ridge=np.array(np.nan if isinstance(self.covariance_ridge, str)
                                      else self.covariance_ridge),
            covariance_ridge_used=np.array(np.nan if self.covariance_ridge_used is None
                                           else self.covariance_ridge_used),
            selection=np.array(json.dumps(self.selection)),
            jitter=np.array(self.jitter), normalize=np.array(self.normalize),
            mean_weights=self.mean_weights, weight_covariance=self.weight_covariance,
            noise_variance=self.noise_variance,
            shrinkage_used=np.array(np.nan if self.shrinkage_used is None
                                    else self.shrinkage_used),
            n_demonstrations=np.array(self.n_demonstrations))
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`.

        Parameters
        ----------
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
            return cls._from_arrays(arrays, path)
        except (TypeError, ValueError) as err:
            message = str(err)
            if not message.startswith(str(path)):
                message = f'{path}: {message}'
            raise ValueError(message) from None

    @classmethod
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
