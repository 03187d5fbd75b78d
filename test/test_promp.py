"""Tests of the ProMP: fitting, conditioning, sampling, likelihood, persistence, bad input."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from coadapt_ros.promp import default_centres, gaussian_basis, ProMP, resample, \
    shrink_covariance

D = 7


def correlated_weight_distribution(n_basis=10, seed=0):
    """Return a mean (70,) and a full covariance (70, 70) with cross-joint correlation."""
    rng = np.random.default_rng(seed)
    mean = rng.uniform(-1.0, 1.0, n_basis * D)
    # a few shared smooth modes across joints plus a small independent part
    modes = rng.normal(0.0, 0.15, (n_basis * D, 4))
    cov = modes @ modes.T + 1e-3 * np.eye(n_basis * D)
    return mean, cov


def demos_from_weights(weights, basis):
    """Turn weight vectors (N, 70) into trajectories (N, T, 7)."""
    n = basis.shape[1]
    return np.einsum('tn,kjn->ktj', basis, weights.reshape(len(weights), D, n))


def smooth_demos(count=12, seed=1, lengths=(150, 260)):
    """Return reaching-like demos of varied length with correlated joints."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(count):
        steps = int(rng.integers(*lengths))
        s = np.linspace(0.0, 1.0, steps)
        blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        start = rng.normal(0.0, 0.2, D)
        goal = start + 1.0 + rng.normal(0.0, 0.2, D)
        bump = rng.normal(0.5, 0.1) * np.sin(np.pi * s)
        demos.append(start + np.outer(blend, goal - start) +
                     np.outer(bump, np.linspace(1.0, -1.0, D)))
    return demos


@pytest.fixture(scope='module')
def fitted():
    return ProMP().fit(smooth_demos())


def test_default_basis_matches_the_issue():
    promp = ProMP()
    expected = np.concatenate([[-1.0 / 7.0], np.linspace(0.0, 1.0, 8), [8.0 / 7.0]])
    np.testing.assert_allclose(promp.centres, expected)
    np.testing.assert_allclose(default_centres(10), expected)
    assert promp.width == pytest.approx(1.0 / 7.0)
    assert promp.basis.shape == (200, 10)
    np.testing.assert_allclose(promp.basis.sum(axis=1), 1.0)
    custom = ProMP(n_basis=5, centres=[0.0, 0.25, 0.5, 0.75, 1.0], width=0.1, n_steps=50)
    np.testing.assert_allclose(custom.basis, gaussian_basis(np.linspace(0, 1, 50),
                                                            custom.centres, 0.1))


def test_condition_hits_start_and_goal_and_variance_shrinks_to_the_noise(fitted):
    start = np.linspace(-0.3, 0.3, D)
    goal = start + 1.2
    for noise in (1e-6, 1e-4):
        cond = fitted.condition(start, goal, noise=noise)
        mean, var = cond.mean(), cond.variance()
        assert mean.shape == var.shape == (200, D)
        assert np.all(np.abs(mean[0] - start) < 3.0 * np.sqrt(noise))
        assert np.all(np.abs(mean[-1] - goal) < 3.0 * np.sqrt(noise))
        assert np.all(var[[0, -1]] <= noise * (1.0 + 1e-9))
        assert np.all(var[[0, -1]] >= 0.5 * noise)  # shrinks to the noise, not to zero
        assert np.all(var[100] > var[0])  # the middle keeps freedom to adapt
        assert np.all(var >= 0.0)
        cov = cond.weight_covariance
        np.testing.assert_array_equal(cov, cov.T)
    per_joint = fitted.condition(start, goal, noise=np.full(D, 1e-6))
    np.testing.assert_allclose(per_joint.mean(), fitted.condition(start, goal).mean())


def test_fit_recovers_a_known_weight_distribution():
    mean_w, cov_w = correlated_weight_distribution()
    promp = ProMP()
    rng = np.random.default_rng(2)
    weights = rng.multivariate_normal(mean_w, cov_w, size=3000)
    promp.fit(demos_from_weights(weights, promp.basis))
    np.testing.assert_allclose(promp.mean_weights, mean_w, atol=0.03)
    assert promp.shrinkage_used < 0.05
    rel = np.linalg.norm(promp.weight_covariance - cov_w) / np.linalg.norm(cov_w)
    assert rel < 0.1
    # in trajectory space: mean and per-time variance of the known distribution
    expected_mean = promp.basis @ mean_w.reshape(D, 10).T
    big = np.kron(np.eye(D), promp.basis)
    expected_var = np.diag(big @ cov_w @ big.T).reshape(D, 200).T
    np.testing.assert_allclose(promp.mean(), expected_mean, atol=0.03)
    np.testing.assert_allclose(promp.variance(), expected_var, rtol=0.12)
    # the cross-joint block is kept, not zeroed
    off = promp.weight_covariance[:10, 10:20]
    np.testing.assert_allclose(off, cov_w[:10, 10:20], atol=0.01)
    assert np.max(np.abs(off)) > 0.02


def test_demos_of_any_length_are_resampled_over_normalised_time():
    demos = smooth_demos(count=5, lengths=(40, 400))
    promp = ProMP().fit(demos)
    same = ProMP().fit([resample(d, 200) for d in demos])
    np.testing.assert_allclose(promp.mean(), same.mean())
    two_samples = [np.zeros((2, D)), np.ones((2, D))]
    np.testing.assert_allclose(ProMP().fit(two_samples).mean()[:, 0].mean(), 0.5, atol=1e-6)


def test_samples_reproduce_mean_and_variance(fitted):
    cond = fitted.condition(np.zeros(D), np.ones(D), noise=1e-4)
    for model in (fitted, cond):
        samples = model.sample(4000, np.random.default_rng(3))
        assert samples.shape == (4000, 200, D)
        var = model.variance()
        stderr = np.sqrt(var / 4000)
        assert np.all(np.abs(samples.mean(axis=0) - model.mean()) < 5 * stderr + 1e-9)
        np.testing.assert_allclose(samples.var(axis=0), var, rtol=0.15, atol=1e-9)
    a = fitted.sample(3, 7)
    np.testing.assert_array_equal(a, fitted.sample(3, np.random.default_rng(7)))


def test_covariance_is_positive_definite_with_few_demos():
    promp = ProMP().fit(smooth_demos(count=3))
    cov = promp.weight_covariance
    np.testing.assert_array_equal(cov, cov.T)
    np.linalg.cholesky(cov)  # raises if not positive definite
    assert 0.0 <= promp.shrinkage_used <= 1.0
    cond = promp.condition(np.zeros(D), np.ones(D))
    assert np.all(cond.variance() >= 0.0)


def test_shrinkage_keeps_variances_and_shrinks_correlations():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(10, 6))
    cov, intensity = shrink_covariance(x, shrinkage=0.25, jitter=0.0)
    ml = np.cov(x.T, bias=True)
    np.testing.assert_allclose(np.diag(cov), np.diag(ml))
    off = ~np.eye(6, dtype=bool)
    np.testing.assert_allclose(cov[off], 0.75 * ml[off])
    assert intensity == 0.25
    identical = np.ones((5, 4))
    cov, _ = shrink_covariance(identical)
    np.linalg.cholesky(cov)


def test_log_likelihood_is_the_exact_marginal_and_ranks_trajectories():
    demos = smooth_demos(count=8)
    promp = ProMP(n_steps=30).fit(demos)
    traj = resample(demos[0], 30)
    big = np.kron(np.eye(D), promp.basis)
    cov = big @ promp.weight_covariance @ big.T + np.diag(np.repeat(promp.noise_variance, 30))
    expected = multivariate_normal(big @ promp.mean_weights, cov).logpdf(traj.T.ravel())
    assert promp.log_likelihood(traj) == pytest.approx(expected, rel=1e-6)
    assert promp.log_likelihood(demos[1]) > promp.log_likelihood(demos[1] + 0.3)


def test_mean_and_variance_at_given_phases(fitted):
    np.testing.assert_allclose(fitted.mean(fitted.phase[::10]), fitted.mean()[::10])
    np.testing.assert_allclose(fitted.variance(fitted.phase[::10]), fitted.variance()[::10])
    noisy = fitted.variance(include_noise=True)
    np.testing.assert_allclose(noisy - fitted.variance(), np.broadcast_to(
        fitted.noise_variance, noisy.shape))


def test_inputs_are_not_modified(fitted):
    demos = smooth_demos(count=4)
    copies = [d.copy() for d in demos]
    ProMP().fit(demos)
    for demo, copy in zip(demos, copies):
        np.testing.assert_array_equal(demo, copy)
    start, goal = np.zeros(D), np.ones(D)
    before_mean, before_cov = fitted.mean_weights.copy(), fitted.weight_covariance.copy()
    fitted.condition(start, goal)
    np.testing.assert_array_equal(start, np.zeros(D))
    np.testing.assert_array_equal(goal, np.ones(D))
    np.testing.assert_array_equal(fitted.mean_weights, before_mean)
    np.testing.assert_array_equal(fitted.weight_covariance, before_cov)
    traj = demos[0].copy()
    fitted.log_likelihood(traj)
    np.testing.assert_array_equal(traj, demos[0])


def test_save_and_load_round_trip(fitted, tmp_path):
    cond = fitted.condition(np.zeros(D), np.ones(D))
    path = tmp_path / 'model.npz'
    cond.save(path)
    with np.load(path, allow_pickle=False) as data:  # plain arrays only
        assert 'weight_covariance' in data.files
    loaded = ProMP.load(path)
    np.testing.assert_array_equal(loaded.mean(), cond.mean())
    np.testing.assert_array_equal(loaded.variance(), cond.variance())
    assert loaded.shrinkage_used == cond.shrinkage_used
    assert [p.name for p in tmp_path.iterdir()] == ['model.npz']  # no temp file left
    with pytest.raises(ValueError, match='does not exist'):
        cond.save(tmp_path / 'missing' / 'model.npz')


def test_load_rejects_bad_files(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        ProMP.load(tmp_path / 'missing.npz')
    garbage = tmp_path / 'garbage.npz'
    garbage.write_bytes(b'not a zip file')
    with pytest.raises(ValueError, match='not a ProMP'):
        ProMP.load(garbage)
    partial = tmp_path / 'partial.npz'
    np.savez(partial, n_basis=np.array(10))
    with pytest.raises(ValueError, match='lacks'):
        ProMP.load(partial)
    pickled = tmp_path / 'pickled.npz'
    np.savez(pickled, **{k: np.array(1) for k in (
        'format_version', 'n_basis', 'n_steps', 'n_joints', 'centres', 'width', 'ridge',
        'shrinkage', 'jitter', 'normalize', 'mean_weights', 'noise_variance')},
        weight_covariance=np.array([{'evil': 1}], dtype=object))
    with pytest.raises(ValueError):
        ProMP.load(pickled)


@pytest.mark.parametrize('demos, message', [
    ([np.zeros((10, 6)), np.zeros((10, 6))], 'joint count'),
    ([np.zeros((10, D)), np.zeros(10)], 'joint count'),
    ([np.zeros((10, D))], 'at least 2 demonstrations'),
    ([], 'at least 2 demonstrations'),
    ([np.zeros((10, D)), np.zeros((1, D))], 'at least 2 are needed'),
    ([np.zeros((10, D)), np.full((10, D), np.nan)], 'NaN or inf'),
    ([np.zeros((10, D)), np.full((10, D), np.inf)], 'NaN or inf'),
    ([np.zeros((10, D)), [['a'] * D] * 3], 'not a numeric array'),
    (5, 'list of'),
])
def test_fit_rejects_bad_demos(demos, message):
    with pytest.raises(ValueError, match=message):
        ProMP().fit(demos)


@pytest.mark.parametrize('start, goal, noise, message', [
    (np.zeros(6), np.zeros(D), 1e-6, 'start must have shape'),
    (np.zeros(D), np.zeros((D, 1)), 1e-6, 'goal must have shape'),
    (np.full(D, np.nan), np.zeros(D), 1e-6, 'start contains NaN'),
    (np.zeros(D), np.full(D, np.inf), 1e-6, 'goal contains NaN'),
    (np.zeros(D), np.zeros(D), 0.0, 'noise variances must be positive'),
    (np.zeros(D), np.zeros(D), np.ones(3), 'noise must be a scalar'),
    ('abc', np.zeros(D), 1e-6, 'start must be'),
])
def test_condition_rejects_bad_targets(fitted, start, goal, noise, message):
    with pytest.raises(ValueError, match=message):
        fitted.condition(start, goal, noise=noise)


def test_condition_on_via_points(fitted):
    via = np.full((1, D), 0.5)
    cond = fitted.condition_on([100], via, 1e-6)
    np.testing.assert_allclose(cond.mean()[100], via[0], atol=3e-3)
    assert np.all(cond.variance()[100] <= 1e-6 * (1 + 1e-9))
    with pytest.raises(ValueError, match='steps must be'):
        fitted.condition_on([200], via, 1e-6)
    with pytest.raises(ValueError, match='values must be'):
        fitted.condition_on([0, 10], via, 1e-6)


def test_methods_before_fit_raise():
    promp = ProMP()
    for call in (promp.mean, promp.variance, lambda: promp.sample(2),
                 lambda: promp.condition(np.zeros(D), np.zeros(D)),
                 lambda: promp.log_likelihood(np.zeros((5, D))),
                 lambda: promp.save('unused.npz')):
        with pytest.raises(ValueError, match='before fit'):
            call()


@pytest.mark.parametrize('kwargs, message', [
    (dict(n_steps=1), 'n_steps'),
    (dict(width=0.0), 'width'),
    (dict(centres=[0.0, 1.0]), 'centres'),
    (dict(ridge=-1.0), 'ridge'),
    (dict(shrinkage=1.5), 'shrinkage'),
    (dict(n_basis=2), 'n_basis'),
])
def test_constructor_rejects_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ProMP(**kwargs)
