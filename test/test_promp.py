"""Tests of the ProMP: fitting, conditioning, sampling, likelihood, persistence, bad input."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from coadapt_ros.promp import default_centres, ENDPOINT_TOLERANCE, fold_indices, \
    gaussian_basis, held_out_errors, ProMP, shrink_covariance, shrinkage_estimate
from coadapt_ros.util.resampling import resample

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
    (dict(shrinkage='auto'), 'shrinkage'),
    (dict(covariance_ridge=-1e-3), 'covariance_ridge'),
    (dict(covariance_ridge='estimate'), 'covariance_ridge'),
    (dict(cv_folds=1), 'cv_folds'),
    (dict(cv_noise=0.0), 'cv_noise'),
    (dict(n_basis=2), 'n_basis'),
])
def test_constructor_rejects_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ProMP(**kwargs)


# ---------------------------------------------------------------------- held-out selection
def brute_force_loo(demos, **settings):
    """Per-demo joint RMSE of ProMP(**settings) fitted on the others, conditioned on its ends."""
    errors = []
    for i in range(len(demos)):
        model = ProMP(**settings).fit(demos[:i] + demos[i + 1:])
        truth = resample(demos[i], model.n_steps)
        predicted = model.condition(truth[0], truth[-1]).mean()
        errors.append(np.sqrt(np.mean((predicted - truth) ** 2)))
    return np.array(errors)


def weights_of(demos, promp):
    resampled = [resample(d, promp.n_steps) for d in demos]
    fits = [promp.fit_weights(r) for r in resampled]
    return (np.array([w for w, _ in fits]),
            promp.n_steps * np.array([r.sum() for _, r in fits]),
            np.array([r[[0, -1]] for r in resampled]))


@pytest.mark.parametrize('folds', [None, 3])
def test_held_out_errors_equal_refitting_and_conditioning(folds):
    demos = smooth_demos(count=7, seed=5)
    promp = ProMP()
    weights, rss, observed = weights_of(demos, promp)
    errors, misses = held_out_errors(weights, rss, observed, promp.basis, [0.0, 0.2, 1.0],
                                     [0.0, 1e-2], folds=folds)
    assert errors.shape == misses.shape == (3, 2, 7)
    if folds is None:
        for a, shrinkage in enumerate([0.0, 0.2, 1.0]):
            for b, ridge in enumerate([0.0, 1e-2]):
                expected = brute_force_loo(demos, shrinkage=shrinkage, covariance_ridge=ridge)
                np.testing.assert_allclose(errors[a, b], expected, rtol=1e-4, atol=1e-6)
    else:  # 3 folds: each demo predicted by the model of the other folds
        fold = fold_indices(7, 3)
        i = 4
        train = [d for j, d in enumerate(demos) if fold[j] != fold[i]]
        model = ProMP(shrinkage=0.2, covariance_ridge=1e-2).fit(train)
        truth = resample(demos[i], 200)
        predicted = model.condition(truth[0], truth[-1]).mean()
        assert errors[1, 1, i] == pytest.approx(np.sqrt(np.mean((predicted - truth) ** 2)),
                                                rel=1e-4)
    assert np.all(misses >= 0.0) and np.all(np.isfinite(misses))


def coupled_demos(count=30, seed=6):
    """Demos whose middle is tightly coupled to their ends (a few shared modes, little else)."""
    mean_w, cov_w = correlated_weight_distribution(seed=seed)
    basis = ProMP().basis
    weights = np.random.default_rng(seed).multivariate_normal(mean_w, cov_w, size=count)
    rng = np.random.default_rng(seed + 1)
    return [d + rng.normal(0.0, 0.003, d.shape) for d in demos_from_weights(weights, basis)]


def test_default_fit_selects_a_setting_better_than_bad_fixed_ones():
    demos = coupled_demos()
    model = ProMP().fit(demos)
    sel = model.selection
    assert sel['folds'] == 30 and sel['candidates'] >= 30
    assert model.shrinkage_used == sel['shrinkage'] and sel['shrinkage'] < 0.1
    assert model.covariance_ridge_used == sel['covariance_ridge']
    chosen = brute_force_loo(demos, shrinkage=sel['shrinkage'],
                             covariance_ridge=sel['covariance_ridge'])
    assert np.median(chosen) == pytest.approx(sel['cv_error_median'], rel=1e-4)
    diagonal = brute_force_loo(demos, shrinkage=1.0, covariance_ridge=0.0)
    estimated = brute_force_loo(demos, shrinkage='estimate', covariance_ridge=0.0)
    assert np.median(chosen) < 0.8 * np.median(diagonal)
    assert np.median(chosen) <= np.median(estimated)
    assert sel['cv_error_estimated'] >= sel['cv_error_median']
    assert sel['estimated_shrinkage'] == pytest.approx(
        shrinkage_estimate(weights_of(demos, model)[0]))
    # the covariance is exactly the chosen regularisation of all the demonstrations
    fixed = ProMP(shrinkage=sel['shrinkage'], covariance_ridge=sel['covariance_ridge'])
    np.testing.assert_allclose(fixed.fit(demos).weight_covariance, model.weight_covariance)
    assert fixed.selection is None


def test_selected_model_reaches_starts_outside_the_demonstrations_span():
    demos = smooth_demos(count=5, seed=2)     # 5 demos: a rank-4 sample covariance
    model = ProMP().fit(demos)
    assert model.selection['cv_endpoint_miss'] <= ENDPOINT_TOLERANCE
    rng = np.random.default_rng(9)
    for _ in range(5):
        start = rng.normal(0.0, 0.3, D)
        goal = start + 1.0 + rng.normal(0.0, 0.3, D)
        mean = model.condition(start, goal).mean()
        np.testing.assert_allclose(mean[[0, -1]], [start, goal], atol=3e-3)


def test_selection_with_k_folds_fixed_parts_and_too_few_demos():
    demos = smooth_demos(count=12)
    model = ProMP(cv_folds=4).fit(demos)
    assert model.selection['folds'] == 4
    only_ridge = ProMP(shrinkage=0.0).fit(demos)
    assert only_ridge.selection['shrinkage'] == 0.0 and only_ridge.shrinkage_used == 0.0
    assert only_ridge.selection['candidates'] == 4
    two = ProMP().fit(smooth_demos(count=2))   # nothing to hold out: the estimate, no ridge
    assert two.selection is None and two.covariance_ridge_used == 0.0
    assert 0.0 <= two.shrinkage_used <= 1.0
    with pytest.raises(ValueError, match='folds'):
        fold_indices(5, 6)
    with pytest.raises(ValueError, match='fewer than 2'):
        fold_indices(3, 2)


def test_selection_survives_conditioning_save_and_load(tmp_path):
    model = ProMP().fit(smooth_demos(count=8))
    cond = model.condition(np.zeros(D), np.ones(D))
    assert cond.selection == model.selection and cond.selection is not model.selection
    cond.save(tmp_path / 'm.npz')
    loaded = ProMP.load(tmp_path / 'm.npz')
    assert loaded.selection == model.selection
    assert loaded.shrinkage == 'cv' and loaded.covariance_ridge == 'cv'
    assert loaded.covariance_ridge_used == model.covariance_ridge_used
    fixed = ProMP(shrinkage=0.3, covariance_ridge=1e-3).fit(smooth_demos(count=4))
    fixed.save(tmp_path / 'f.npz')
    again = ProMP.load(tmp_path / 'f.npz')
    assert again.shrinkage == 0.3 and again.covariance_ridge == 1e-3 and again.selection is None


def test_load_rejects_truncated_empty_and_inconsistent_files(fitted, tmp_path):
    good = tmp_path / 'model.npz'
    fitted.save(good)
    data = good.read_bytes()
    for name, content in (('half.npz', data[:len(data) // 2]), ('tail.npz', data[:-10]),
                          ('empty.npz', b'')):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=f'{name} is not a ProMP .npz file'):
            ProMP.load(tmp_path / name)
    with np.load(good) as stored:
        arrays = {key: stored[key] for key in stored.files}

    def variant(name, **changes):
        path = tmp_path / f'{name}.npz'
        np.savez(path, **dict(arrays, **changes))
        return path

    cov = arrays['weight_covariance']
    for path, message in (
            (variant('other_n_basis', n_basis=np.array(12)), 'centres must be 12'),
            (variant('text_n_basis', n_basis=np.array('x')), 'text_n_basis.npz: '),
            (variant('array_n_basis', n_basis=np.arange(3)), 'array_n_basis.npz: '),
            (variant('negative_noise', noise_variance=-arrays['noise_variance']),
             'noise variances must be positive'),
            (variant('asymmetric', weight_covariance=cov + np.triu(np.ones_like(cov), 1)),
             'not symmetric'),
            (variant('indefinite', weight_covariance=-np.eye(len(cov))),
             'not positive semi-definite')):
        with pytest.raises(ValueError, match=message) as error:
            ProMP.load(path)
        assert path.name in str(error.value)
    cond = fitted.condition(np.zeros(D), np.ones(D), noise=1e-12)
    cond.save(tmp_path / 'conditioned.npz')   # a tight posterior still loads
    np.testing.assert_array_equal(ProMP.load(tmp_path / 'conditioned.npz').mean(), cond.mean())
    with pytest.raises(ValueError, match='must be a path'):
        ProMP.load(None)


def test_save_refuses_a_folder_and_leaves_the_old_file(fitted, tmp_path):
    with pytest.raises(ValueError, match='is a folder'):
        fitted.save(tmp_path)
    with pytest.raises(ValueError, match='must be a path'):
        fitted.save(None)
    path = tmp_path / 'model.npz'
    fitted.save(path)
    before = path.read_bytes()
    with pytest.raises(ValueError, match='before fit'):
        ProMP().save(path)
    assert path.read_bytes() == before


@pytest.mark.parametrize('k', ['a', None, 1.5, -1, True])
def test_sample_rejects_a_bad_count(fitted, k):
    with pytest.raises(ValueError, match='k must be a non-negative integer'):
        fitted.sample(k)


@pytest.mark.parametrize('steps', [[1.5], ['a'], [np.nan], [[0, 1]]])
def test_condition_on_rejects_non_integer_steps(fitted, steps):
    with pytest.raises(ValueError, match='integer time step indices'):
        fitted.condition_on(steps, np.zeros((1, D)), 1e-6)


@pytest.mark.parametrize('kwargs', [{'n_basis': 'a'}, {'n_basis': None}, {'n_steps': 'a'},
                                    {'n_steps': True}, {'n_joints': 7.5},
                                    {'n_basis': 0, 'centres': []}])
def test_constructor_rejects_non_integer_sizes(kwargs):
    with pytest.raises(ValueError, match='integer'):
        ProMP(**kwargs)


def test_read_only_and_integer_demos_fit_like_float_copies():
    demos = smooth_demos(count=4)
    frozen = [d.copy() for d in demos]
    for d in frozen:
        d.setflags(write=False)
    expected = ProMP(shrinkage='estimate', covariance_ridge=0.0).fit(demos)
    model = ProMP(shrinkage='estimate', covariance_ridge=0.0).fit(frozen)
    np.testing.assert_array_equal(model.mean(), expected.mean())
    whole = [np.round(10 * d).astype(int) for d in demos]
    np.testing.assert_allclose(
        ProMP(shrinkage='estimate', covariance_ridge=0.0).fit(whole).mean(),
        ProMP(shrinkage='estimate', covariance_ridge=0.0).fit([w.astype(float) for w in whole])
        .mean())
    start = np.zeros(D)
    start.setflags(write=False)
    model.condition(start, np.ones(D))
