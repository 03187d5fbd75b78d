"""Reward weights and features: layout, box C, the paper's formulas and exact gradients."""

import copy

import numpy as np
import pytest

from coadapt_ros.rewards import (features, POSTURE_BUMPS, posture_basis, response_model,
                                 reward, reward_and_gradient, RewardWeights)
from coadapt_ros.scene import Obstacle, Scene

KINDS = ('bowl', 'duck')


def _trajectories(kin, samples=30, seed=0):
    """Return a smooth y_D, a perturbed y and a positive variance, all (T, 7)."""
    rng = np.random.default_rng(seed)
    start = np.array([-0.35, -0.16, -0.07, 0.75, 0.09, 0.98, 0.0])
    goal = np.array([-1.05, -0.19, -0.21, 0.85, 0.26, 0.94, 0.0])
    tau = np.linspace(0.0, 1.0, samples)[:, None]
    y_D = start + (goal - start) * tau + 0.3 * np.sin(np.pi * tau) * np.array(
        [0, -1, 0, 1, 0, 0, 0])
    y = y_D + 0.05 * rng.standard_normal(y_D.shape)
    var = 0.01 + 0.2 * np.sin(np.pi * tau) ** 2 * np.ones(7)
    return y, y_D, var


def _scene(kin, y_D):
    mid = kin.fk(y_D[len(y_D) // 2])
    return Scene(obstacles=(Obstacle(mid + [0.02, 0.0, -0.03], 0.12, 'bowl'),
                            Obstacle(mid + [0.0, 0.1, 0.0], 0.1, 'duck'),
                            Obstacle(mid + [-0.05, -0.1, 0.0], 0.1, 'bowl')))


def _weights():
    return RewardWeights(w_D=np.arange(1.0, 8.0), w_C=3.0,
                         obstacle={'bowl': [2.0, 0.0, 5.0, 40.0], 'duck': [1.0, -30.0, 0, 2.0]},
                         w_B=7.0, w_S=11.0, w_P=np.linspace(-20.0, 30.0, 7 * POSTURE_BUMPS))


def test_initial_weights_and_box():
    weights = RewardWeights.initial(KINDS)
    vec = weights.vector(KINDS)
    assert vec.shape == (7 + 1 + 8 + 2 + 7 * POSTURE_BUMPS,) == (RewardWeights.size(KINDS),)
    np.testing.assert_array_equal(vec[:7], 30.0)
    assert vec[7] == 10.0 and np.all(vec[8:] == 0.0)
    lower, upper = RewardWeights.lower_bounds(KINDS), RewardWeights.upper_bounds(KINDS)
    np.testing.assert_array_equal(lower[:8], 1.0)
    np.testing.assert_array_equal(lower[8:16], [0, -100, -100, -100] * 2)
    np.testing.assert_array_equal(lower[16:18], 0.0)
    np.testing.assert_array_equal(lower[18:], -100.0)   # posture weights are signed
    np.testing.assert_array_equal(upper, 100.0)
    assert weights.in_box()


def test_posture_bumps_are_smooth_zero_at_the_ends_and_cover_the_middle():
    for bumps in (1, 3):
        basis = posture_basis(101, bumps)
        assert basis.shape == (101, bumps)
        np.testing.assert_allclose(basis[[0, -1]], 0.0, atol=1e-15)
        assert np.all(basis >= 0.0) and np.all(basis <= 1.0)
        assert np.max(np.abs(np.diff(basis, 2, axis=0))) < 0.01   # no kinks
    np.testing.assert_allclose(posture_basis(101, 1)[:, 0],
                               np.sin(np.pi * np.linspace(0, 1, 101)) ** 2, atol=1e-12)
    np.testing.assert_allclose(posture_basis(101, 3)[25:76].sum(axis=1), 1.0, atol=1e-12)


def test_weight_files_without_posture_weights_load_with_zeros():
    data = RewardWeights.initial(KINDS).to_dict()
    del data['w_P']
    loaded = RewardWeights.from_dict(data)
    np.testing.assert_array_equal(loaded.w_P, 0.0)
    assert loaded == RewardWeights.initial(KINDS)
    assert RewardWeights(np.ones(7), 1.0, {}, 0.0, 0.0).w_P.shape == (7 * POSTURE_BUMPS,)
    with pytest.raises(ValueError, match='w_P'):
        RewardWeights(np.ones(7), 1.0, w_P=np.ones(3))


def test_vector_round_trip_order_and_projection():
    weights = _weights()
    vec = weights.vector(('duck', 'bowl'))
    np.testing.assert_array_equal(vec[8:12], [1.0, -30.0, 0.0, 2.0])  # order as given
    assert RewardWeights.from_vector(vec, ('duck', 'bowl')) == weights
    wild = RewardWeights(w_D=[0.0, 200, 5, 5, 5, 5, 5], w_C=-3.0,
                         obstacle={'bowl': [-1.0, -500.0, 50.0, 101.0]}, w_B=-2.0, w_S=300.0)
    projected = wild.project()
    np.testing.assert_array_equal(projected.w_D, [1.0, 100, 5, 5, 5, 5, 5])
    assert projected.w_C == 1.0 and projected.w_B == 0.0 and projected.w_S == 100.0
    np.testing.assert_array_equal(projected.obstacle['bowl'], [0.0, -100.0, 50.0, 100.0])
    assert projected.in_box() and not wild.in_box()
    assert wild.w_C == -3.0  # project returned a new object
    with pytest.raises(ValueError, match='entries'):
        RewardWeights.from_vector(vec[:-1], ('duck', 'bowl'))


def test_for_kinds_keeps_learned_blocks():
    weights = _weights().for_kinds(('cup',))
    assert set(weights.obstacle) == {'bowl', 'cup', 'duck'}
    np.testing.assert_array_equal(weights.obstacle['cup'], 0.0)
    np.testing.assert_array_equal(weights.obstacle['bowl'], [2.0, 0.0, 5.0, 40.0])


def test_weights_are_immutable_and_validated():
    weights = _weights()
    with pytest.raises(ValueError):
        weights.w_D[0] = 3.0
    with pytest.raises(TypeError):
        weights.obstacle['cup'] = np.zeros(4)
    assert copy.deepcopy(weights) == weights
    with pytest.raises(ValueError, match='w_D'):
        RewardWeights(w_D=np.ones(6), w_C=1.0)
    with pytest.raises(ValueError, match='w_C must be finite'):
        RewardWeights(w_D=np.ones(7), w_C=float('nan'))
    with pytest.raises(ValueError, match='bowl'):
        RewardWeights(w_D=np.ones(7), w_C=1.0, obstacle={'bowl': [1.0, 2.0]})


def test_dict_round_trip_is_plain():
    weights = _weights()
    data = weights.to_dict()
    assert all(type(v) is float for v in data['w_D'])
    assert RewardWeights.from_dict(data) == weights
    with pytest.raises(ValueError, match='missing'):
        RewardWeights.from_dict({'w_D': [1.0] * 7})
    with pytest.raises(ValueError, match='unknown'):
        RewardWeights.from_dict({**data, 'w_X': 1.0})


def test_features_match_the_written_formulas(kin):
    y, y_D, var = _trajectories(kin)
    scene = _scene(kin, y_D)
    phi = features(y, y_D, var, scene, kin)
    assert set(phi.obstacle) == set(KINDS)
    np.testing.assert_allclose(phi.w_D, -np.sum((y - y_D) ** 2 * np.exp(-var), axis=0))
    assert phi.w_C == pytest.approx(-np.sum((y[1:] - y[:-1]) ** 2))
    tool, tool_D = kin.fk(y), kin.fk(y_D)
    expected = {kind: np.zeros(4) for kind in KINDS}
    for obstacle in scene.obstacles:  # plain per-sample loop over the paper's expression
        for t in range(len(y)):
            dist = np.linalg.norm(tool[t] - obstacle.center)
            bracket = np.concatenate([[-dist], tool_D[t] - tool[t]])
            expected[obstacle.kind] -= bracket * np.exp(-dist ** 2 / obstacle.radius)
    for kind in KINDS:
        np.testing.assert_allclose(phi.obstacle[kind], expected[kind], rtol=1e-12)
    borders = scene.table.border_points
    phi_b = -sum(np.exp(-np.sum((tool - b) ** 2, axis=1) / 0.1).sum() for b in borders)
    assert phi.w_B == pytest.approx(phi_b)
    assert phi.w_S == pytest.approx(-np.sum((tool[:, 2] + 0.1) ** 2))
    basis = posture_basis(len(y))
    for joint in range(7):   # phi_P,jm = sum_t b_m(t) (y_j - y_D,j) exp(-var_j), joint-major
        for bump in range(POSTURE_BUMPS):
            assert phi.w_P[joint * POSTURE_BUMPS + bump] == pytest.approx(np.sum(
                basis[:, bump] * (y[:, joint] - y_D[:, joint]) * np.exp(-var[:, joint])),
                rel=1e-12)
    weights = _weights()
    assert reward(y, y_D, var, scene, weights, kin) == pytest.approx(
        weights.vector(KINDS) @ phi.vector(KINDS))


def test_imitation_features_vanish_on_the_imitation(kin):
    _, y_D, var = _trajectories(kin)
    phi = features(y_D, y_D, var, _scene(kin, y_D), kin)
    np.testing.assert_array_equal(phi.w_D, 0.0)
    np.testing.assert_allclose(phi.obstacle['bowl'][1:], 0.0)  # no deviation vector


def test_upward_deviation_scores_higher_with_an_upward_weight(kin):
    y, y_D, var = _trajectories(kin)
    scene = _scene(kin, y_D).with_obstacles(_scene(kin, y_D).obstacles[:1])
    up = RewardWeights.initial(('bowl',)).for_kinds(())
    up = RewardWeights(up.w_D, up.w_C, {'bowl': [0, 0, 0, 50.0]})
    lifted = y_D.copy()
    lifted[:, 1] -= 0.15 * np.sin(np.linspace(0, np.pi, len(y_D)))  # s1 up lifts the tool
    assert np.mean(kin.fk(lifted)[:, 2] - kin.fk(y_D)[:, 2]) > 0.02
    gain_up = features(lifted, y_D, var, scene, kin).obstacle['bowl'][3]
    assert gain_up > 0.0
    assert (reward(lifted, y_D, var, scene, up, kin) - reward(y_D, y_D, var, scene, up, kin)
            > reward(lifted, y_D, var, scene, RewardWeights(up.w_D, up.w_C), kin)
            - reward(y_D, y_D, var, scene, RewardWeights(up.w_D, up.w_C), kin))


def test_reward_gradient_matches_finite_differences(kin):
    y, y_D, var = _trajectories(kin, samples=12)
    scene = _scene(kin, y_D)
    weights = _weights()
    value, grad = reward_and_gradient(y, y_D, var, scene, weights, kin)
    assert value == pytest.approx(reward(y, y_D, var, scene, weights, kin), rel=1e-12)
    numeric = np.zeros_like(y)
    step = 1e-6
    for index in np.ndindex(y.shape):
        plus, minus = y.copy(), y.copy()
        plus[index] += step
        minus[index] -= step
        numeric[index] = (reward(plus, y_D, var, scene, weights, kin)
                          - reward(minus, y_D, var, scene, weights, kin)) / (2 * step)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6)


def test_response_hessian_matches_finite_differences(kin):
    _, y_D, _ = _trajectories(kin, samples=8)
    scene = _scene(kin, y_D)
    model = response_model(scene, _weights())
    rng = np.random.default_rng(3)
    tool_D = kin.fk(y_D)
    tool = tool_D + 0.05 * rng.standard_normal(tool_D.shape)
    cost, grad, hess = model.evaluate(tool, tool_D)
    step = 1e-5
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = step
        _, g_plus, _ = model.evaluate(tool + shift, tool_D)
        _, g_minus, _ = model.evaluate(tool - shift, tool_D)
        c_plus = model.cost(tool + shift, tool_D)
        c_minus = model.cost(tool - shift, tool_D)
        np.testing.assert_allclose(grad[:, axis], (c_plus - c_minus) / (2 * step), rtol=1e-6,
                                   atol=1e-7)
        np.testing.assert_allclose(hess[:, :, axis], (g_plus - g_minus) / (2 * step),
                                   rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(hess, np.swapaxes(hess, 1, 2), atol=1e-12)
    assert cost.shape == (8,)


def test_zero_weight_kinds_cost_nothing(kin):
    _, y_D, _ = _trajectories(kin)
    model = response_model(_scene(kin, y_D), RewardWeights.initial(KINDS))
    assert not model.active


def test_bad_inputs_raise(kin):
    y, y_D, var = _trajectories(kin)
    scene = _scene(kin, y_D)
    with pytest.raises(ValueError, match='y_D'):
        features(y, y_D[:-1], var, scene, kin)
    with pytest.raises(ValueError, match='var_D'):
        features(y, y_D, -var, scene, kin)
    bad = y.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        features(bad, y_D, var, scene, kin)
    features(y, y_D, var, scene, kin)
    assert np.isfinite(y).all()  # inputs untouched


def test_wrong_types_raise_value_errors_naming_the_argument(kin):
    y, y_D, var = _trajectories(kin)
    scene = _scene(kin, y_D)
    weights = RewardWeights.initial(KINDS)
    with pytest.raises(ValueError, match='weights must be RewardWeights, got dict'):
        reward(y, y_D, var, scene, {'w_D': [1.0] * 7, 'w_C': 1.0}, kin)
    with pytest.raises(ValueError, match='scene must be a Scene, got dict'):
        features(y, y_D, var, {'obstacles': []}, kin)
    with pytest.raises(ValueError, match='kin must be'):
        features(y, y_D, var, scene, None)
    with pytest.raises(ValueError, match='weights must be RewardWeights'):
        reward_and_gradient(y, y_D, var, scene, weights.to_dict(), kin)
    with pytest.raises(ValueError, match='weights must be RewardWeights'):
        response_model(scene, weights.to_dict())
    with pytest.raises(ValueError, match='dot needs RewardWeights'):
        weights.dot({'w_D': 1.0})
    with pytest.raises(ValueError, match=r'y must be a \(T, 7\) array of numbers'):
        features([[0.0] * 7, [0.0] * 6], y_D, var, scene, kin)
    with pytest.raises(ValueError, match='y_D must be'):
        features(y, 'abc', var, scene, kin)


def test_lists_integer_and_read_only_arrays_give_the_same_features(kin):
    y, y_D, var = _trajectories(kin)
    scene = _scene(kin, y_D)
    expected = features(y, y_D, var, scene, kin)
    frozen = [a.copy() for a in (y, y_D, var)]
    for a in frozen:
        a.setflags(write=False)
    assert features(*frozen, scene, kin) == expected
    assert features(y.tolist(), y_D.tolist(), var.tolist(), scene, kin) == expected
    whole = np.round(y).astype(int)
    assert features(whole, y_D, var, scene, kin) == features(whole.astype(float), y_D, var,
                                                             scene, kin)
    with pytest.raises(ValueError, match='at least 2 samples'):
        features(y[:1], y_D[:1], var[:1], scene, kin)
    with pytest.raises(ValueError, match=r'shape \(T, 7\)'):
        features(y[0], y_D[0], var[0], scene, kin)


def test_kinds_must_be_a_sequence_of_names_not_one_string():
    # a bare string is refused, not split into one kind per letter ('b', 'o', 'w', 'l')
    for call in (lambda: RewardWeights.initial('bowl'), lambda: RewardWeights.zeros('bowl'),
                 lambda: RewardWeights.initial(KINDS).vector('bowl'),
                 lambda: RewardWeights.initial().for_kinds('bowl')):
        with pytest.raises(ValueError, match="single string 'bowl'"):
            call()
    with pytest.raises(ValueError, match='sequence of kind names, got NoneType'):
        RewardWeights.initial().for_kinds(None)
    with pytest.raises(ValueError, match='non-empty strings, got 1'):
        RewardWeights(np.ones(7), 1.0, {1: [0.0] * 4, 'bowl': [0.0] * 4})


def test_weights_pickle_and_come_back_equal_and_immutable():
    """A read-only mapping does not pickle; weights do (multiprocessing, joblib, caches)."""
    import pickle
    w = RewardWeights(np.arange(1.0, 8.0), 3.0, {'bowl': [1, 2, 3, 4], 'cup': [0, 0, 1, 0]},
                      2.0, 5.0)
    back = pickle.loads(pickle.dumps(w))
    assert back == w and back.obstacle['cup'].tolist() == [0.0, 0.0, 1.0, 0.0]
    assert not back.w_D.flags.writeable
    with pytest.raises(TypeError):
        back.obstacle['bowl'] = np.zeros(4)
