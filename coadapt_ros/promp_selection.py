"""Regularisation of the ProMP's weight covariance, and its choice by held-out error.

Shrinkage of the off-diagonal part towards the diagonal (Schaefer and Strimmer 2005, "target
D") plus an optional ridge; :func:`select_regularisation` keeps the pair whose conditioned
means predict held-out demonstrations best (leave-one-out, or k-fold beyond
:data:`MAX_FOLDS`).
"""

import numpy as np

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
