"""Probabilistic Movement Primitives (Paraschos et al. 2013) over joint trajectories.

A trajectory of ``n_joints`` joints over ``n_steps`` time steps is modelled as
``y_j(t) = psi(z_t) . w_j + eps`` with normalised Gaussian basis functions ``psi`` over the phase
``z_t = t / (n_steps - 1)`` in [0, 1]. Each demonstration's weights are fitted by ridge
regression; a Gaussian ``N(mu_w, Sigma_w)`` over the stacked weights
``w = [w_1; ...; w_d]`` (joint-major, ``n_basis * n_joints`` long) is estimated with the full
covariance, cross-joint terms included.

Regularisation of ``Sigma_w``: shrinkage, not an inverse-Wishart prior. With N demonstrations
the maximum-likelihood covariance of the 70 weights has rank at most N - 1. We shrink its
off-diagonal part towards the diagonal target (Schaefer and Strimmer 2005, "target D") with a
data-driven intensity, plus a tiny jitter. Why shrinkage:

- it keeps every weight's own variance at its maximum-likelihood value, so the +-2 sigma band
  (which the adaptation stage reads as "freedom to deviate") keeps the spread of the demos;
  an inverse-Wishart prior needs at least 70 prior degrees of freedom for a 70-dimensional
  covariance, which with 20-50 demonstrations would let the prior's scale dominate the band;
- its intensity is estimated from the data (no scale matrix in rad^2 to guess), and it is
  small when correlations are strong and well supported, so the cross-joint coupling that makes
  conditioning on start and goal useful survives;
- the result is positive definite whenever the intensity or the jitter is positive.

Conditioning on a start and a goal uses Cholesky solves of the small (2 d x 2 d) innovation
covariance, never an explicit inverse; covariances are symmetrised and variances clipped at 0.
"""

import io
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError

from coadapt_ros.fileio import atomic_write_bytes

FORMAT_VERSION = 1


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


def resample(trajectory, n_steps):
    """Linearly interpolate a trajectory over normalised time onto ``n_steps`` samples.

    Parameters
    ----------
    trajectory : ndarray, shape (T, d)
        Samples equally spaced in time, T >= 2.
    n_steps : int
        Number of output samples.

    Returns
    -------
    ndarray, shape (n_steps, d)
    """
    source = np.linspace(0.0, 1.0, trajectory.shape[0])
    target = np.linspace(0.0, 1.0, n_steps)
    return np.column_stack([np.interp(target, source, trajectory[:, j])
                            for j in range(trajectory.shape[1])])


def shrink_covariance(weights, shrinkage=None, jitter=1e-10):
    """Maximum-likelihood covariance with its off-diagonal part shrunk towards the diagonal.

    Parameters
    ----------
    weights : ndarray, shape (N, D)
        One weight vector per row, N >= 2.
    shrinkage : float in [0, 1], optional
        Shrinkage intensity; ``None`` estimates it (Schaefer and Strimmer 2005, target D).
    jitter : float
        Added to the diagonal so the result is positive definite even with zero spread.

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
    if shrinkage is None:
        # sum_k (x_ki x_kj - s_ij)^2 without forming the (N, D, D) products
        squares = centred ** 2
        scatter_of_entries = squares.T @ squares - n * sample ** 2
        var_of_entries = np.clip(scatter_of_entries, 0.0, None) / (n * (n - 1))
        off = ~np.eye(sample.shape[0], dtype=bool)
        denominator = np.sum(sample[off] ** 2)
        intensity = 1.0 if denominator <= 0.0 else np.sum(var_of_entries[off]) / denominator
        intensity = float(np.clip(intensity, 0.0, 1.0))
    else:
        intensity = float(shrinkage)
    cov = (1.0 - intensity) * sample
    cov[np.diag_indices_from(cov)] = np.diag(sample) + jitter
    return 0.5 * (cov + cov.T), intensity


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
    shrinkage : float in [0, 1], optional
        Covariance shrinkage intensity; ``None`` estimates it from the demonstrations.
    jitter : float
        Variance (rad^2) added to the diagonal of ``Sigma_w`` so it stays positive definite.
    n_joints : int
        Number of joints (7 for Baxter's arm).
    normalize : bool
        Normalise the basis functions to a partition of unity.
    """

    def __init__(self, n_basis=10, n_steps=200, width=None, centres=None, ridge=1e-6,
                 shrinkage=None, jitter=1e-10, n_joints=7, normalize=True):
        if int(n_steps) != n_steps or n_steps < 2:
            raise ValueError(f'n_steps must be an integer >= 2, got {n_steps!r}')
        if int(n_joints) != n_joints or n_joints < 1:
            raise ValueError(f'n_joints must be a positive integer, got {n_joints!r}')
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
        if shrinkage is not None and not 0.0 <= shrinkage <= 1.0:
            raise ValueError(f'shrinkage must be in [0, 1] or None, got {shrinkage!r}')
        self.n_basis = int(n_basis)
        self.n_steps = int(n_steps)
        self.n_joints = int(n_joints)
        self.centres = centres
        self.width = float(width)
        self.ridge = float(ridge)
        self.shrinkage = None if shrinkage is None else float(shrinkage)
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
            ``self``, fitted.
        """
        demos = self._check_demos(demos)
        fits = [self.fit_weights(resample(demo, self.n_steps)) for demo in demos]
        weights = np.array([w for w, _ in fits])
        self.mean_weights = weights.mean(axis=0)
        self.weight_covariance, self.shrinkage_used = shrink_covariance(
            weights, self.shrinkage, self.jitter)
        self.noise_variance = np.maximum(np.mean([r for _, r in fits], axis=0), 1e-12)
        self.n_demonstrations = len(demos)
        return self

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
        steps = [int(k) for k in np.atleast_1d(steps)]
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
        if int(k) != k or k < 0:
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
        path = Path(path)
        if not path.parent.is_dir():
            raise ValueError(f'cannot save the ProMP: folder {path.parent} does not exist')
        arrays = dict(
            format_version=np.array(FORMAT_VERSION), n_basis=np.array(self.n_basis),
            n_steps=np.array(self.n_steps), n_joints=np.array(self.n_joints),
            centres=self.centres, width=np.array(self.width), ridge=np.array(self.ridge),
            shrinkage=np.array(np.nan if self.shrinkage is None else self.shrinkage),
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
        path = Path(path)
        if not path.is_file():
            raise ValueError(f'ProMP file not found: {path}')
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError) as err:
            raise ValueError(f'{path} is not a ProMP .npz file: {err}') from None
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
        out = cls(n_basis=int(arrays['n_basis']), n_steps=int(arrays['n_steps']),
                  width=float(arrays['width']), centres=arrays['centres'],
                  ridge=float(arrays['ridge']),
                  shrinkage=None if np.isnan(shrinkage) else shrinkage,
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
        out.mean_weights, out.weight_covariance, out.noise_variance = mean_w, cov_w, noise
        used = float(arrays.get('shrinkage_used', np.nan))
        out.shrinkage_used = None if np.isnan(used) else used
        out.n_demonstrations = int(arrays.get('n_demonstrations', 0))
        return out
