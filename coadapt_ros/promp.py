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


import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError

from coadapt_ros import promp_io
from coadapt_ros.promp_selection import ENDPOINT_TOLERANCE, fold_indices, held_out_errors, \
    MAX_FOLDS, RIDGE_GRID, select_regularisation, shrink_covariance, SHRINKAGE_GRID, \
    shrinkage_estimate
from coadapt_ros.util.resampling import resample

#: Names this module gives its users, from where they live.
__all__ = ['default_centres', 'ENDPOINT_TOLERANCE', 'fold_indices', 'gaussian_basis',
           'held_out_errors', 'MAX_FOLDS', 'ProMP', 'RIDGE_GRID', 'select_regularisation',
           'shrink_covariance', 'SHRINKAGE_GRID', 'shrinkage_estimate']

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


def _is_integer(value):
    """Return whether ``value`` is an integer number (an integral float counts, a bool not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    return bool(np.isfinite(value)) and int(value) == value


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
        """Write the model to an ``.npz`` file atomically (no pickle; :mod:`promp_io`).

        Parameters
        ----------
        path : str or Path
            Destination file.
        """
        self._require_fitted('save')
        promp_io.save(self, path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save` (ValueError naming what is wrong).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        ProMP
        """
        return promp_io.load(cls, path)
