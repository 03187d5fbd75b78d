"""Tests of coadapt_ros.learning: Algorithm 1's arithmetic, the learner and the weight store."""

import dataclasses
import json
import os
import re
import types

import numpy as np
import pytest
import yaml

from coadapt_ros import learning, rewards
from coadapt_ros.adaptation import AdaptationConfig
from coadapt_ros.learning import CoactiveLearner, store as weight_store, WeightStore
from coadapt_ros.util.resampling import resample
from coadapt_ros.scene import load_scenario

T = 40


@pytest.fixture(scope='module')
def task(kin):
    """Return a bottle scene with a straight joint-space imitation and two bumped variants."""
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    phase = np.linspace(0.0, 1.0, T)[:, None]
    y_D = start + phase * (goal - start)
    var_D = np.full((T, 7), 0.01)
    bump = np.sin(np.pi * phase)
    adapted = y_D + bump * np.array([0.0, -0.15, 0.0, 0.1, 0.0, 0.0, 0.0])
    feedback = y_D + bump * np.array([0.12, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0])
    return scene, y_D, var_D, adapted, feedback


def _weights(kinds=('bowl',), w_D=30.0, block=(0.0, 0.0, 0.0, 0.0)):
    """Return simple weights with the same block for every kind."""
    return rewards.RewardWeights(w_D=np.full(7, w_D), w_C=10.0,
                                 obstacle={k: np.array(block) for k in kinds}, w_B=2.0, w_S=3.0)


# --------------------------------------------------------------------------- arithmetic
def test_learning_rate_counts_from_one():
    assert learning.learning_rate(1) == 1.0
    assert learning.learning_rate(4) == pytest.approx(0.5)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match='counted from 1'):
            learning.learning_rate(bad)


def test_learning_error_is_mean_squared_joint_distance():
    y = np.zeros((4, 2))
    ybar = np.array([[0, 0], [1, 0], [1, 1], [0, 2]], dtype=float)
    assert learning.learning_error(ybar, y) == pytest.approx((0 + 1 + 2 + 4) / 4)
    with pytest.raises(ValueError, match='resample'):
        learning.learning_error(np.zeros((5, 2)), y)


def test_feedback_away_from_start_or_goal_is_rejected():
    adapted = np.zeros((10, 7))
    good = np.zeros((25, 7))
    learning.check_endpoints(good, adapted)
    late = good.copy()
    late[0, 3] = 0.2
    with pytest.raises(ValueError, match='start.*joint 3'):
        learning.check_endpoints(late, adapted)
    short = good.copy()
    short[-1, 1] = -0.1
    with pytest.raises(ValueError, match='goal'):
        learning.check_endpoints(short, adapted)
    learning.check_endpoints(short, adapted, tolerance=0.2)  # the tolerance is configurable
    with pytest.raises(ValueError, match='joints'):
        learning.check_endpoints(np.zeros((5, 6)), adapted)


def test_paper_step_adds_alpha_times_feature_difference_per_part():
    w = _weights(('bowl', 'duck'))
    good = _weights(('bowl', 'duck'), w_D=-1.0, block=(1.0, 2.0, 3.0, 4.0))
    bad = _weights(('bowl', 'duck'), w_D=-3.0, block=(0.0, 0.0, 1.0, 0.0))
    step = learning.coactive_step(w, good, bad, 0.5, {'bowl': 1.0, 'duck': 0.25})
    np.testing.assert_allclose(step.w_D, 30.0 + 0.5 * 2.0)
    assert step.w_C == pytest.approx(10.0)  # equal features: no change
    np.testing.assert_allclose(step.obstacle['bowl'], [1.0, 2.0, 2.0, 4.0])
    np.testing.assert_allclose(step.obstacle['duck'], 0.25 * np.array([1.0, 2.0, 2.0, 4.0]))
    with pytest.raises(ValueError, match='one learning rate per obstacle kind'):
        learning.coactive_step(w, good, bad, 0.5, {'bowl': 1.0})


# --------------------------------------------------------------------------- the learner
def test_update_uses_the_rewards_features_and_per_key_alphas(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    store = WeightStore(tmp_path / 'weights.yaml')
    learner = CoactiveLearner(store, rule='paper')
    w0 = learner.weights_for(scene)
    assert w0 == rewards.RewardWeights.initial(('bowl',))
    new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    diff = (rewards.features(feedback, y_D, var_D, scene, kin).vector(('bowl',))
            - rewards.features(adapted, y_D, var_D, scene, kin).vector(('bowl',)))
    paper_features = np.arange(diff.size) < diff.size - 7 * rewards.POSTURE_BUMPS
    expected = rewards.RewardWeights.from_vector(w0.vector(('bowl',)) + diff * paper_features,
                                                 ('bowl',))
    assert new == expected.project()   # the paper's features only: w_P stays at 0
    np.testing.assert_array_equal(new.w_P, 0.0)
    np.testing.assert_allclose(report.feature_difference.vector(('bowl',)), diff)
    assert report.alpha == {'base': 1.0, 'obstacles': {'bowl': 1.0}}
    assert report.error == pytest.approx(learning.learning_error(feedback, adapted))
    assert learner.weights_for(scene) == new

    _, second = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    assert second.alpha == {'base': pytest.approx(2 ** -0.5),
                            'obstacles': {'bowl': pytest.approx(2 ** -0.5)}}
    assert second.iteration == {'base': 2, 'obstacles': {'bowl': 2}}
    # A new obstacle kind with the same object: its own schedule starts at 1.
    both = scene.with_obstacles(scene.obstacles + (dataclasses.replace(
        scene.obstacles[0], kind='cup', center=scene.obstacles[0].center + 0.05),))
    _, third = learner.update(adapted, feedback, y_D, var_D, both, kin)
    assert third.alpha['obstacles']['cup'] == 1.0
    assert third.alpha['obstacles']['bowl'] == pytest.approx(3 ** -0.5)
    # Another manipulated object has keys of its own.
    knife = dataclasses.replace(scene, manipulated='knife')
    assert CoactiveLearner(store).weights_for(knife) == rewards.RewardWeights.initial(('bowl',))
    _, fourth = learner.update(adapted, feedback, y_D, var_D, knife, kin)
    assert fourth.alpha == {'base': 1.0, 'obstacles': {'bowl': 1.0}}
    assert store.iterations('leaking_bottle') == 3 and store.iterations('knife') == 1
    assert store.iterations('leaking_bottle', 'cup') == 1


def test_weights_never_leave_the_box(tmp_path, kin, task):
    scene, y_D, var_D, adapted, _ = task
    rng = np.random.default_rng(0)
    for rule in learning.LEARNING_RULES:
        learner = CoactiveLearner(WeightStore(tmp_path / f'{rule}.yaml'), rule=rule)
        for _ in range(6):
            wild = adapted + np.sin(np.linspace(0, np.pi, T))[:, None] * rng.normal(0, 1.5, 7)
            new, report = learner.update(adapted, wild, y_D, var_D, scene, kin)
            assert new.in_box()
            big = learning.coactive_step(report.old_weights, report.feature_difference,
                                         rewards.RewardWeights.zeros(('bowl',)), 1e6,
                                         {'bowl': 1e6})
            assert big.project().in_box()


def test_rejected_feedback_changes_nothing(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    store = WeightStore(tmp_path / 'weights.yaml')
    learner = CoactiveLearner(store, rule='paper', endpoint_tolerance=0.01)
    shifted = feedback + 0.05
    with pytest.raises(ValueError, match='feedback rejected'):
        learner.update(adapted, shifted, y_D, var_D, scene, kin)
    assert not store.path.exists() and store.history() == []
    # The adapted trajectory sent back, at another length: nothing to learn, nothing counted
    # (it would use up the learning rate alpha_1 = 1 on a zero step).
    longer = resample(adapted, 2 * T - 1)   # its samples and midpoints
    for rule in ('paper', 'checked'):
        with pytest.raises(ValueError, match='it is the adapted trajectory itself'):
            CoactiveLearner(store, rule=rule).update(adapted, longer, y_D, var_D, scene, kin)
    assert not store.path.exists() and store.history() == []
    assert store.iterations(scene.manipulated) == 0
    nudged = adapted.copy()
    nudged[T // 2, 0] += 1e-3   # a correction, however small, is learned from
    learner.update(adapted, nudged, y_D, var_D, scene, kin)
    assert store.iterations(scene.manipulated) == 1
    store.reset()
    # A longer, unevenly timed recording of the same movement is accepted and resampled.
    times = np.sort(np.r_[0.0, np.random.default_rng(1).uniform(0, 9, 300), 9.0])
    dense = np.stack([np.interp(times / 9.0, np.linspace(0, 1, T), feedback[:, j])
                      for j in range(7)], axis=1)
    _, report = learner.update(adapted, dense, y_D, var_D, scene, kin, feedback_times=times)
    assert report.error == pytest.approx(learning.learning_error(feedback, adapted), rel=1e-2)


# --------------------------------------------------------------------------- checked rule
def test_scaled_step_follows_the_paper_s_signs_in_each_feature_s_own_units():
    rng = np.random.default_rng(3)
    kinds = ('bowl',)
    width = rewards.RewardWeights.upper_bounds(kinds) - rewards.RewardWeights.lower_bounds(kinds)
    size = rewards.RewardWeights.size(kinds)
    for _ in range(20):
        scale = 10.0 ** rng.uniform(-4, 4, size=size)
        good = rewards.RewardWeights.from_vector(rng.normal(size=size) * scale, kinds)
        bad = rewards.RewardWeights.from_vector(rng.normal(size=size) * scale, kinds)
        step = learning.scaled_step(good, bad, kinds, T, eta=0.2)
        difference = good.vector(kinds) - bad.vector(kinds)
        assert np.all(np.abs(step) <= 0.2 * width + 1e-12)
        assert np.all(np.sign(step) == np.sign(difference))
        # five times the samples (every feature a sum over them, five times larger): the
        # same step, where the paper's grows five-fold (the posture floor, sum_t b(t), grows
        # with (T - 1) / 2)
        five = [rewards.RewardWeights.from_vector(5.0 * phi.vector(kinds), kinds)
                for phi in (good, bad)]
        np.testing.assert_allclose(learning.scaled_step(*five, kinds, 5 * T, eta=0.2), step,
                                   rtol=0.03)
    zero = rewards.RewardWeights.zeros(kinds)
    np.testing.assert_array_equal(learning.scaled_step(zero, zero, kinds, T), 0.0)


def test_posture_step_carries_the_imitation_optimum_onto_the_feedback_s_posture(task):
    _, y_D, var_D, _, _ = task
    rng = np.random.default_rng(4)
    var = var_D + rng.uniform(0.0, 0.5, size=var_D.shape)     # uneven freedom to deviate
    w_D = rng.uniform(5.0, 50.0, size=7)
    basis = rewards.posture_basis(T)

    def phi_P(y):
        return rewards.posture_features(y, y_D, var)

    held = rng.uniform(-0.9, 0.9, size=(7, basis.shape[1]))
    ybar = y_D + basis @ held.T                               # a held posture
    robot = y_D + basis @ rng.uniform(-0.3, 0.3, size=(7, basis.shape[1])).T
    w_P = rng.uniform(-20.0, 20.0, size=7 * basis.shape[1])   # the robot's, before the step
    good = rewards.RewardWeights.zeros(('bowl',))
    good = dataclasses.replace(good, w_P=phi_P(ybar))
    bad = dataclasses.replace(good, w_P=phi_P(robot))
    step = learning.posture_step(good, bad, w_D, var)
    # The per-sample optimum of the imitation and posture terms, y_D + B w_P / (2 w_D), moves by
    # B dw_P / (2 w_D): its posture features move by exactly the feature difference.
    before = y_D + basis @ (w_P.reshape(7, -1) / (2.0 * w_D[:, None])).T
    after = y_D + basis @ ((w_P + step).reshape(7, -1) / (2.0 * w_D[:, None])).T
    np.testing.assert_allclose(phi_P(after) - phi_P(before), phi_P(ybar) - phi_P(robot),
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(learning.posture_step(good, good, w_D, var), 0.0)
    # two samples: no sample between the ends, so no posture to learn (and no 1e-64 division)
    np.testing.assert_array_equal(learning.posture_step(good, bad, w_D, var[:2]), 0.0)


def _adapter_by_length(errors_by_length, feedback, calls):
    """Return an adapter whose trajectory lies ``errors_by_length[c]`` (e) from the feedback.

    It tells the length c from how far w_D moved (the rule's step is along one direction).
    """
    def adapter(y_D, var_D, scene, weights, kin, config):
        moved = float(np.abs(weights.w_P).max())
        calls.append(moved)
        for length, error in errors_by_length:
            if np.isclose(moved, length * calls[0]) if calls else False:
                if error is None:
                    return types.SimpleNamespace(trajectory=None, success=False,
                                                 status='infeasible')
                offset = np.zeros_like(feedback)
                offset[:, 0] = np.sqrt(error)
                return feedback + offset
        raise AssertionError(f'unexpected trial {moved}')
    return adapter


@pytest.mark.parametrize('errors, kept', [
    (((1.0, 0.5), (0.5, 0.1), (0.25, 0.0)), 1.0),     # the full step comes closer: kept
    (((1.0, 9.0), (0.5, None), (0.25, 0.01)), 0.25),  # too far, failed, then closer
    (((1.0, 9.0), (0.5, 9.0), (0.25, 9.0)), 0.0)])    # never closer: the weights stay
def test_checked_update_keeps_the_longest_step_that_comes_no_further(
        tmp_path, kin, task, errors, kept):
    scene, y_D, var_D, adapted, feedback = task
    before = learning.learning_error(feedback, adapted)
    errors = tuple((c, None if e is None else e * before) for c, e in errors)
    calls = []
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'),
                              adapter=_adapter_by_length(errors, feedback, calls))
    new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    tried = [t['length'] for t in report.trials]
    assert tried == [c for c, _ in errors][:len(tried)] and report.adaptations == len(calls)
    assert report.step == {'length': kept} and report.accepted == (kept > 0)
    if kept:
        assert report.error_after <= report.error
        assert len(tried) == [c for c, _ in errors].index(kept) + 1   # stops at the first
        assert np.any(new.w_P != 0.0) and new.in_box()
    else:
        assert new == report.old_weights and report.error_after == pytest.approx(before)
    assert [t['error'] is None for t in report.trials] == [
        e is None for _, e in errors[:len(tried)]]
    assert learner.weights_for(scene) == new and learner.store.iterations('leaking_bottle') == 1


def test_a_posture_correction_is_learned_into_the_posture_weights(tmp_path, kin, task):
    scene, y_D, var_D, _, _ = task
    from coadapt_ros.adaptation import adapt
    config = AdaptationConfig(duration=4.0)
    initial = rewards.RewardWeights.initial(('bowl',))
    robot = adapt(y_D, var_D, scene, initial, kin, config)
    assert robot.success
    bump = np.sin(np.pi * np.linspace(0.0, 1.0, T))[:, None] ** 2
    held = np.array([0.4, 0.0, -0.5, 0.0, 0.3, 0.0, 0.0])   # a person's own arm posture
    ybar = robot.trajectory + bump * held
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), config=config)
    new, report = learner.update(robot.trajectory, ybar, y_D, var_D, scene, kin)
    assert report.accepted and report.error_after < 0.2 * report.error
    w_P = new.w_P.reshape(7, -1).sum(axis=1)
    # One update carries the imitation optimum's offset, w_P / (2 w_D), most of the way to the
    # held posture and not far past it.
    reach = w_P[[0, 2, 4]] / (2.0 * initial.w_D[[0, 2, 4]]) / held[[0, 2, 4]]
    assert np.all((reach > 0.6) & (reach < 1.1)), reach
    after = adapt(y_D, var_D, scene, new, kin, config)
    assert after.success
    assert learning.learning_error(ybar, after.trajectory) == pytest.approx(report.error_after)
    # with the posture weights frozen the paper's features cannot come as close
    frozen = CoactiveLearner(WeightStore(tmp_path / 'f.yaml'), config=config, frozen=('w_P',))
    kept, without = frozen.update(robot.trajectory, ybar, y_D, var_D, scene, kin)
    np.testing.assert_array_equal(kept.w_P, 0.0)
    assert without.error_after > report.error_after


def test_the_upward_deviation_step_keeps_the_sign_of_the_feedback_s_manner(tmp_path, kin, task):
    scene, y_D, var_D, adapted, _ = task
    bowl = scene.obstacles[0]
    tool = kin.fk(adapted)
    phase = np.linspace(0.0, 1.0, len(tool))[:, None]
    straight = tool[0] + phase * (tool[-1] - tool[0])
    over = straight.copy()
    over[:, :2] = bowl.center[:2]               # right over the bowl's centre
    over[:, 2] = bowl.center[2] + 2 * bowl.radius
    beside = straight + np.array([0.0, 0.0, 0.0])
    beside[:, :2] = bowl.center[:2] + [0.0, 3 * bowl.radius]
    assert learning.path_manners(over, scene) == ('above',)
    assert learning.path_manners(beside, scene) == ('around',)
    step = np.zeros(rewards.RewardWeights.size(('bowl',)))
    up = 7 + 1 + 3
    step[up] = 5.0
    around = learning.learner._manner_signed(step, ('bowl',), ('around',), scene)
    assert around[up] == 0.0 and np.all(np.delete(around, up) == 0.0)
    assert learning.learner._manner_signed(step, ('bowl',), ('above',), scene)[up] == 5.0
    assert learning.learner._manner_signed(-step, ('bowl',), ('above',), scene)[up] == 0.0
    assert learning.learner._manner_signed(-step, ('bowl',), (None,), scene)[up] == -5.0


def test_zero_posture_weights_leave_the_adaptation_bit_identical(kin, task):
    scene, y_D, var_D, _, _ = task
    from coadapt_ros.adaptation import adapt
    config = AdaptationConfig(duration=4.0)
    plain = rewards.RewardWeights(np.full(7, 30.0), 10.0, {'bowl': np.zeros(4)})
    explicit = dataclasses.replace(plain, w_P=np.zeros(7 * rewards.POSTURE_BUMPS))
    first = adapt(y_D, var_D, scene, plain, kin, config)
    second = adapt(y_D, var_D, scene, explicit, kin, config)
    np.testing.assert_array_equal(first.trajectory, second.trajectory)
    pulled = adapt(y_D, var_D, scene, dataclasses.replace(
        plain, w_P=np.repeat([20.0, 0, 0, 0, 0, 0, 0], rewards.POSTURE_BUMPS)), kin, config)
    shift = (pulled.trajectory - first.trajectory)[:, 0]
    assert shift[T // 2] > 0.05 and abs(shift[0]) < 1e-9   # joint s0 pulled up mid-movement


def test_eased_ends_join_the_robot_s_start_and_goal_without_a_jump():
    phase = np.linspace(0.0, 1.0, 101)[:, None]
    own = 0.3 + phase * np.ones(7)           # a person's recording, 0.3 rad off at the start
    start, goal = np.zeros(7), np.ones(7) * 1.2
    eased = learning.ease_ends(own, start, goal, share=0.2)
    np.testing.assert_allclose(eased[[0, -1]], [start, goal], atol=1e-12)
    np.testing.assert_allclose(eased[25:75], own[25:75])            # its own path between
    assert np.max(np.abs(np.diff(eased, axis=0))) < 0.04             # no jump at the ends
    with pytest.raises(ValueError, match='share'):
        learning.ease_ends(own, start, goal, share=0.7)


# --------------------------------------------------------------------------- feedback
def _warped(trajectory, power):
    """Return ``trajectory`` run along the same path with phase ``t ** power``."""
    phase = np.linspace(0.0, 1.0, len(trajectory))
    return resample(trajectory, len(trajectory), phase ** (1.0 / power))


def test_alignment_by_tool_progress_ignores_timing(kin, task):
    _, y_D, _, adapted, feedback = task
    slow = _warped(feedback, 2.0)  # the same path, first slow then fast
    # a rest in the middle: the same samples repeated
    rest = np.concatenate([feedback[:T // 2], np.repeat(feedback[T // 2:T // 2 + 1], 15, 0),
                           feedback[T // 2:]])
    for other in (slow, rest):
        assert learning.learning_error(resample(other, T), feedback) > 1e-3
        aligned = learning.align_feedback(other, feedback, kin)
        assert aligned.shape == feedback.shape
        np.testing.assert_allclose(aligned, feedback, atol=0.02)
    np.testing.assert_array_equal(learning.align_feedback(slow, adapted, kin)[[0, -1]],
                                  slow[[0, -1]])
    progress = learning.tool_progress(rest, kin)
    assert progress[0] == 0.0 and progress[-1] == 1.0 and np.all(np.diff(progress) >= 0)
    assert np.all(np.diff(progress)[T // 2:T // 2 + 15] == 0.0)  # at rest: no progress
    # the arm's posture moving while the tool stands still still counts a little
    from coadapt_ros.synthetic.human_corrections import POSTURE_PATTERN, other_posture
    elbow = other_posture(kin, y_D[0], 0.3 * np.array(POSTURE_PATTERN))  # the same tool point
    assert 0.0 < learning.tool_progress(np.array([y_D[0], elbow, y_D[-1]]), kin)[1] < 0.01
    with pytest.raises(ValueError, match='never moves'):
        learning.tool_progress(np.repeat(y_D[:1], 5, axis=0), kin)


# --------------------------------------------------------------------------- the store
def _learned_store(tmp_path, kin, task, updates=1):
    scene, y_D, var_D, adapted, feedback = task
    store = WeightStore(tmp_path / 'weights.yaml')
    learner = CoactiveLearner(store, rule='paper')
    results = [learner.update(adapted, feedback, y_D, var_D, scene, kin)[0]
               for _ in range(updates)]
    return store, scene, results


def test_store_round_trips_a_readable_file_and_keeps_a_backup(tmp_path, kin, task):
    store, scene, (first, second) = _learned_store(tmp_path, kin, task, updates=2)
    text = store.path.read_text()
    assert text.rstrip().endswith('complete: true')
    document = yaml.safe_load(text)
    assert document['objects']['leaking_bottle']['iterations'] == 2
    assert len(document['objects']['leaking_bottle']['w_D']) == 7
    again = WeightStore(store.path)
    assert again.weights_for('leaking_bottle', ('bowl',)) == second
    assert again.iterations('leaking_bottle', 'bowl') == 2
    backup = WeightStore(tmp_path / 'copy.yaml')
    backup.path.write_bytes(store.backup_path.read_bytes())
    assert WeightStore(backup.path).weights_for('leaking_bottle', ('bowl',)) == first
    json.dumps(store.table())  # JSON-able for the reward/weights topic
    assert store.table()['objects']['leaking_bottle']['obstacles']['bowl']['iterations'] == 2
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]


def test_history_records_every_update(tmp_path, kin, task):
    store, scene, (first, second) = _learned_store(tmp_path, kin, task, updates=2)
    entries = store.history()
    assert [e['event'] for e in entries] == ['update', 'update']
    last = entries[-1]
    assert last['key'] == {'manipulated': 'leaking_bottle', 'obstacles': ['bowl']}
    assert rewards.RewardWeights.from_dict(last['old_weights']) == first
    assert rewards.RewardWeights.from_dict(last['new_weights']) == second
    assert last['alpha']['base'] == pytest.approx(2 ** -0.5) and last['error'] > 0
    assert 'time' in last


def test_rollback_and_reset(tmp_path, kin, task):
    store, scene, (first, second, third) = _learned_store(tmp_path, kin, task, updates=3)
    store.rollback(0)
    assert store.weights_for('leaking_bottle', ('bowl',)) == first
    assert store.iterations('leaking_bottle') == 1
    assert WeightStore(store.path).weights_for('leaking_bottle', ('bowl',)) == first
    store.rollback(2)  # the entries stay: one can roll forward again
    assert store.weights_for('leaking_bottle', ('bowl',)) == third
    store.reset()
    assert store.weights_for('leaking_bottle', ('bowl',)) == rewards.RewardWeights.initial(
        ('bowl',))
    assert [e['event'] for e in store.history()][-3:] == ['rollback', 'rollback', 'reset']
    with pytest.raises(ValueError, match='no history entry'):
        store.rollback(99)


@pytest.mark.parametrize('breakage, message', [
    (lambda text: text[:len(text) // 2], 'truncated|YAML|lacks|shape'),
    (lambda text: text.rsplit('complete', 1)[0], 'truncated'),
    (lambda text: 'objects: [unclosed\n', 'YAML'),
    (lambda text: re.sub(r'w_C: .*', 'w_C: [1, 2]', text), 'w_C must have shape'),
    (lambda text: text.replace('iterations: 1', 'iterations: -1', 1), 'iterations'),
    (lambda text: 'just a string\n', 'not a coadapt_ros weight store'),
])
def test_a_broken_file_raises_and_is_never_overwritten(tmp_path, kin, task, breakage, message):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    broken = breakage(store.path.read_text())
    store.path.write_text(broken)
    with pytest.raises(ValueError, match=message):
        WeightStore(store.path)
    assert store.path.read_text() == broken


def test_out_of_box_or_wrong_length_weights_are_rejected(tmp_path, kin, task):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    document = yaml.safe_load(store.path.read_text())
    entry = document['objects']['leaking_bottle']
    entry['obstacles']['bowl']['weights'] = [0.0, 0.0, 250.0, 0.0]
    store.path.write_text(yaml.safe_dump(document, sort_keys=False))
    with pytest.raises(ValueError, match='outside the box'):
        WeightStore(store.path)
    entry['obstacles']['bowl']['weights'] = [0.0, 0.0, 0.0]
    store.path.write_text(yaml.safe_dump(document, sort_keys=False))
    with pytest.raises(ValueError, match=r'shape \(4,\)'):
        WeightStore(store.path)
    entry['obstacles']['bowl']['weights'] = [0.0, 0.0, 0.0, 0.0]
    entry['w_D'] = [30.0] * 6
    store.path.write_text(yaml.safe_dump(document, sort_keys=False))
    with pytest.raises(ValueError, match='w_D'):
        WeightStore(store.path)


def test_a_failed_write_leaves_the_old_file_intact(tmp_path, kin, task, monkeypatch):
    store, scene, (first,) = _learned_store(tmp_path, kin, task)
    before = store.path.read_bytes()
    real_replace = os.replace

    def failing_replace(source, target):
        if os.fspath(target) == os.fspath(store.path):
            raise OSError('disk full')
        real_replace(source, target)

    monkeypatch.setattr(weight_store.os, 'replace', failing_replace)
    with pytest.raises(OSError, match='disk full'):
        store.reset()
    assert store.path.read_bytes() == before
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]
    monkeypatch.undo()
    assert WeightStore(store.path).weights_for('leaking_bottle', ('bowl',)) == first


def test_a_torn_history_line_is_left_out_and_recorded_once(tmp_path, kin, task):
    store, scene, (first, second) = _learned_store(tmp_path, kin, task, updates=2)
    text = store.history_path.read_text()
    store.history_path.write_text(text[:-20])  # crash in the middle of the last append
    assert store.torn_lines() == [2]
    assert [e['event'] for e in store.history()] == ['update']
    again = WeightStore(store.path)   # the next start records what the torn line lost
    (recovered,) = again.history()[1:]
    assert recovered['event'] == 'recovered' and recovered['torn_lines'] == [2]
    assert 'line(s) 2 cut short' in recovered['reason']
    assert again.rollback(-1) and again.weights_for('leaking_bottle', ('bowl',)) == second
    once_more = WeightStore(store.path)   # named once: later starts append nothing
    assert [e['event'] for e in once_more.history()] == ['update', 'recovered', 'rollback']
    store.reset()  # a new entry goes on a line of its own after the torn one
    lines = store.history_path.read_text().splitlines()
    assert json.loads(lines[-1])['event'] == 'reset'


def test_weights_for_names_exactly_the_scene_kinds(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    initial = rewards.RewardWeights(np.full(7, 20.0), 5.0, {'cup': [1, 2, 3, 4]})
    store = WeightStore(tmp_path / 'w.yaml', initial=initial)
    assert set(store.weights_for('knife', ('bowl',)).obstacle) == {'bowl'}
    assert store.weights_for('knife', ('cup',)).obstacle['cup'].tolist() == [1, 2, 3, 4]
    learned, _ = CoactiveLearner(store, rule='paper').update(adapted, feedback, y_D, var_D,
                                                             scene, kin)
    assert learned.w_C != 5.0 and set(learned.obstacle) == {'bowl'}
    assert store.weights_for('knife', ('bowl',)).w_C == 5.0  # another object: initial


@pytest.mark.parametrize('name, message', [
    ('', 'no file name'), ('weights.txt', 'must end in .yaml'), ('folder.yaml', 'is a directory'),
    ('plain/w.yaml', 'is not a folder')])
def test_store_path_is_validated(tmp_path, name, message):
    (tmp_path / 'folder.yaml').mkdir()
    (tmp_path / 'plain').write_text('a file, not a folder')
    with pytest.raises(ValueError, match=message):
        WeightStore(tmp_path / name if name else '')


# --------------------------------------------------------------------------- store bounds
def _initial_weights(kinds=('bowl',)):
    return rewards.RewardWeights.initial(kinds).for_kinds(kinds)


def test_history_lines_hold_the_change_not_the_whole_table(tmp_path):
    store = WeightStore(tmp_path / 'w.yaml')
    for index in range(12):
        store.record_update(f'object_{index:02d}', _initial_weights(), {'error': 0.0})
    lines = store.history_path.read_text().splitlines()
    entries = [json.loads(line) for line in lines]
    assert all('state' not in e for e in entries)
    assert [list(e['changes']) for e in entries] == [[f'object_{i:02d}'] for i in range(12)]
    sizes = [len(line) for line in lines]
    assert max(sizes) < 1.5 * min(sizes)  # the last line is not 12 times the first
    store.rollback(4)  # replaying the changes gives the state after entry 4
    assert set(store.table()['objects']) == {f'object_{i:02d}' for i in range(5)}
    store.reset()
    store.rollback(-3)
    assert set(store.table()['objects']) == {f'object_{i:02d}' for i in range(12)}


def test_names_and_counts_are_bounded(tmp_path, monkeypatch):
    from coadapt_ros import learning
    with pytest.raises(ValueError, match='at most 64'):
        learning.check_context_name('x' * (1 << 20))
    with pytest.raises(ValueError, match='control character, U[+]000A, at position 5'):
        learning.check_context_name('knife\n')
    # a no-break space is no control character: the message names what it is
    with pytest.raises(ValueError, match='separator other than a plain space, U[+]00A0 NO-BREAK'):
        learning.check_context_name('knife\u00a0duck')
    assert learning.check_context_name('knife duck') == 'knife duck'
    store = WeightStore(tmp_path / 'w.yaml')
    with pytest.raises(ValueError, match='at most 64'):
        store.record_update('y' * 65, _initial_weights(), {})
    with pytest.raises(ValueError, match='obstacle kind'):
        store.record_update('knife', _initial_weights(('z' * 65,)), {})
    monkeypatch.setattr(weight_store, 'MAX_OBJECTS', 3)
    for name in ('a', 'b', 'c'):
        store.record_update(name, _initial_weights(), {})
    with pytest.raises(ValueError, match='MAX_OBJECTS'):
        store.record_update('d', _initial_weights(), {})
    store.record_update('a', _initial_weights(), {})  # a known one still learns
    assert not store.path.read_text().count('\nd:')


def test_a_crash_between_the_weights_write_and_the_history_append_is_reconciled(
        tmp_path, monkeypatch):
    store = WeightStore(tmp_path / 'w.yaml')
    store.record_update('knife', _initial_weights(), {})

    def crash(path, line):
        raise OSError('power cut')
    monkeypatch.setattr(weight_store, '_append_line', crash)
    with pytest.raises(OSError):
        store.record_update('bottle', _initial_weights(), {})  # in the file, not the history
    monkeypatch.undo()
    assert [e['event'] for e in store.history()] == ['update']
    again = WeightStore(store.path)  # the restart notices and records the difference
    events = again.history()
    assert [e['event'] for e in events] == ['update', 'recovered']
    assert list(events[-1]['changes']) == ['bottle']
    assert weight_store._replay(events, len(events)) == again.table()['objects']
    assert [e['event'] for e in WeightStore(store.path).history()] == ['update', 'recovered']


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize('breakage, message', [
    (lambda text: '', 'not a coadapt_ros weight store'),                         # empty file
    (lambda text: re.sub(r'\n    w_C: .*', '', text), r"lacks \['w_C'\]"),      # missing key
    (lambda text: re.sub(r'w_C: .*', 'w_C: .nan', text), 'w_C contains NaN'),
    (lambda text: re.sub(r'w_S: .*', 'w_S: .inf', text), 'w_S contains NaN'),
    (lambda text: text.replace('iterations: 1', "iterations: '1'", 1), 'iterations'),
    (lambda text: text.replace('      bowl:', '      12:', 1), 'non-empty strings'),
    (lambda text: '\x00\x01', 'not a readable YAML'),
])
def test_more_broken_files_raise_naming_the_file_and_stay_as_they_are(
        tmp_path, kin, task, breakage, message):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    broken = breakage(store.path.read_text())
    store.path.write_text(broken)
    with pytest.raises(ValueError, match=message) as error:
        WeightStore(store.path)
    assert 'weights.yaml' in str(error.value)
    assert store.path.read_text() == broken


def test_a_history_that_is_not_text_is_reported(tmp_path, kin, task):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    store.history_path.write_bytes(b'\xff\xfe{not json}\n')
    with pytest.raises(ValueError, match='not a UTF-8 JSON-lines history'):
        store.history()
    with pytest.raises(ValueError, match='not a UTF-8 JSON-lines history'):
        store.rollback(0)
    assert store.path.exists() and WeightStore(store.path).iterations('leaking_bottle') == 1


def test_a_torn_history_line_loses_no_weights_and_later_lines(tmp_path, kin, task):
    store, scene, (first, second) = _learned_store(tmp_path, kin, task, updates=2)
    text = store.history_path.read_text()
    store.history_path.write_text(text[:-30])   # a crash in the middle of the last append
    again = WeightStore(store.path)              # the weights file itself is whole
    assert again.weights_for('leaking_bottle', ('bowl',)) == second
    assert again.iterations('leaking_bottle') == 2
    _, y_D, var_D, adapted, feedback = task
    CoactiveLearner(again, rule='paper').update(adapted, feedback, y_D, var_D, scene, kin)
    lines = again.history_path.read_text().splitlines()
    assert lines[0] == text.splitlines()[0] and lines[1] == text[:-30].splitlines()[1]
    assert json.loads(lines[-1])['event'] == 'update'
    assert again.iterations('leaking_bottle') == 3
    assert [e['event'] for e in again.history()] == ['update', 'recovered', 'update']
    # the history replays to the file: every step of it can be rolled back to
    assert again.rollback(1) and again.weights_for('leaking_bottle', ('bowl',)) == second
    again.history_path.write_text('{"event": "update", "changes": {}}\nnot json at all\n')
    with pytest.raises(ValueError, match=':2: not a JSON line'):
        again.history()   # other damage is no crash's: reported, never skipped
    again.history_path.write_text('{"event": "update", "changes": {}}\n{"event": "upd}\n')
    with pytest.raises(ValueError, match=':2: not a JSON line'):
        again.history()   # a closed line that is not JSON is not a torn one


@pytest.mark.parametrize('index', ['0', None, 1.5, True, float('nan')])
def test_rollback_needs_an_integer_index(tmp_path, kin, task, index):
    store, scene, _ = _learned_store(tmp_path, kin, task, updates=2)
    before = store.path.read_bytes()
    with pytest.raises(ValueError, match='history index must be an integer'):
        store.rollback(index)
    assert store.path.read_bytes() == before
    assert store.rollback(0.0)['objects']['leaking_bottle']['iterations'] == 1


def test_an_unwritable_folder_keeps_the_old_file_and_the_store_s_state(
        tmp_path, kin, task, monkeypatch):
    store, scene, (first,) = _learned_store(tmp_path, kin, task)
    before = store.path.read_bytes()
    history = store.history_path.read_bytes()

    def refused(*args, **kwargs):
        raise PermissionError(13, 'Permission denied', str(tmp_path))

    # a read-only folder refuses the temporary file (tests may run as root, so no chmod)
    monkeypatch.setattr('coadapt_ros.util.fileio.tempfile.mkstemp', refused)
    learner = CoactiveLearner(store, rule='paper')
    with pytest.raises(PermissionError):
        learner.update(task[3], task[4], task[1], task[2], scene, kin)
    assert store.path.read_bytes() == before and store.history_path.read_bytes() == history
    assert store.iterations('leaking_bottle') == 1
    assert store.weights_for('leaking_bottle', ('bowl',)) == first


@pytest.mark.parametrize('align', ['all', 'task', 'none', True, False])
def test_posture_and_task_space_features_are_taken_on_the_chosen_timing(tmp_path, kin, task,
                                                                        align):
    """'task' takes phi_P on the correction as given and the task-space terms pace-aligned."""
    scene, y_D, var_D, adapted, feedback = task
    late = _warped(feedback, 2.0)   # the same path at another pace
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), align=align,
                              adapter=lambda *args: adapted)
    _, report = learner.update(adapted, late, y_D, var_D, scene, kin)
    aligned = learning.align_feedback(late, adapted, kin)
    robot = rewards.features(adapted, y_D, var_D, scene, kin)
    expected = {'all': (aligned, aligned), True: (aligned, aligned), 'task': (late, aligned),
                'none': (late, late), False: (late, late)}[align]
    posture, task_space = (rewards.features(y, y_D, var_D, scene, kin) for y in expected)
    np.testing.assert_allclose(report.feature_difference.w_P, posture.w_P - robot.w_P)
    np.testing.assert_allclose(report.feature_difference.w_C, task_space.w_C - robot.w_C)
    np.testing.assert_allclose(report.feature_difference.obstacle['bowl'],
                               task_space.obstacle['bowl'] - robot.obstacle['bowl'])
    assert not np.allclose(rewards.features(late, y_D, var_D, scene, kin).w_P,
                           rewards.features(aligned, y_D, var_D, scene, kin).w_P)
    with pytest.raises(ValueError, match='align must be one of'):
        CoactiveLearner(None, align='posture')


def test_store_and_learner_settings_are_checked(tmp_path, kin, task):
    with pytest.raises(ValueError, match='weights file must be a path'):
        WeightStore(None)
    with pytest.raises(ValueError, match='initial must be RewardWeights, got dict'):
        WeightStore(tmp_path / 'w.yaml', initial=rewards.RewardWeights.initial().to_dict())
    outside = rewards.RewardWeights(np.full(7, 20.0), 0.5, {'cup': [1, 2, 3, 4]})  # w_C < 1
    with pytest.raises(ValueError, match=r'initial: weights outside the box C \(component 7 '):
        WeightStore(tmp_path / 'w.yaml', initial=outside)
    with pytest.raises(ValueError, match='store must be a WeightStore, got the path'):
        CoactiveLearner(str(tmp_path / 'w.yaml'))
    for kwargs, message in (({'eta': 'a'}, 'eta must be a number'),
                            ({'eta': 0.0}, r'eta must be in \(0, 1\]'),
                            ({'endpoint_tolerance': None}, 'endpoint_tolerance must be'),
                            ({'lengths': ()}, 'lengths must be step lengths'),
                            ({'lengths': (1.0, -0.5)}, 'lengths must be step lengths'),
                            ({'frozen': ('w_X',)}, 'unknown weight fields'),
                            ({'posture_units': 'rad'}, 'posture_units must be one of'),
                            ({'rule': 'normalized'}, 'unknown learning rule')):
        with pytest.raises(ValueError, match=message):
            CoactiveLearner(None, **kwargs)


def test_update_with_wrong_types_raises_and_records_nothing(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    store = WeightStore(tmp_path / 'weights.yaml')
    learner = CoactiveLearner(store, rule='paper')
    for bad_scene, bad_kin, message in ((scene.to_dict(), kin, 'scene must be a Scene'),
                                        (scene, None, 'kin must be')):
        with pytest.raises(ValueError, match=message):
            learner.update(adapted, feedback, y_D, var_D, bad_scene, bad_kin)
    with pytest.raises(ValueError, match='var_D contains NaN'):
        learner.update(adapted, feedback, y_D, var_D * np.nan, scene, kin)
    with pytest.raises(ValueError, match='y_D has 39 samples'):
        learner.update(adapted, feedback, y_D[:-1], var_D[:-1], scene, kin)
    assert not store.path.exists() and not store.history_path.exists()
    frozen = [a.copy() for a in (adapted, feedback, y_D, var_D)]
    for a in frozen:
        a.setflags(write=False)
    new, _ = learner.update(*frozen, scene, kin)
    np.testing.assert_array_equal(frozen[0], adapted)
    assert new == WeightStore(store.path).weights_for('leaking_bottle', ('bowl',))


def test_arithmetic_helpers_reject_non_numbers():
    for bad in (None, 'a', float('nan'), 1.5):
        with pytest.raises(ValueError, match='counted from 1'):
            learning.learning_rate(bad)
    for bad in ('a', None):
        with pytest.raises(ValueError, match='endpoint tolerance must be'):
            learning.prepare_feedback(np.zeros((5, 7)), np.zeros((5, 7)), tolerance=bad)
    with pytest.raises(ValueError, match='feedback is not a numeric array'):
        learning.learning_error({'a': 1}, np.zeros((5, 7)))
    with pytest.raises(ValueError, match=r'shape \(N >= 2, d\), got \(1, 7\)'):
        learning.learning_error(np.zeros((1, 7)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match='times must be strictly increasing'):
        learning.prepare_feedback(np.zeros((5, 7)), np.ones((4, 7)) * 0.0 + 1e-3,
                                  times=[0, 1, 3, 2, 4], tolerance=1.0)


def test_a_published_table_is_held_to_what_the_store_itself_writes(tmp_path, kin, task):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    table = store.table()
    long_name = json.loads(json.dumps(table))
    long_name['objects']['k' * 65] = long_name['objects'].pop('leaking_bottle')
    with pytest.raises(ValueError, match='object name is 65 characters long'):
        learning.weights_from_table(long_name, 'leaking_bottle', ('bowl',))
    long_kind = json.loads(json.dumps(table))
    entry = long_kind['objects']['leaking_bottle']
    entry['obstacles']['b' * 65] = entry['obstacles'].pop('bowl')
    with pytest.raises(ValueError, match='obstacle kind is 65 characters long'):
        learning.weights_from_table(long_kind, 'leaking_bottle', ('bowl',))
    for field, value in (('w_C', True), ('w_D', [True] + [30.0] * 6)):
        boolean = json.loads(json.dumps(table))
        boolean['objects']['leaking_bottle'][field] = value
        with pytest.raises(ValueError, match=f'{field} must be numbers, got a boolean'):
            learning.weights_from_table(boolean, 'leaking_bottle', ('bowl',))
    assert learning.weights_from_table(table, 'leaking_bottle', ('bowl',)) == \
        store.weights_for('leaking_bottle', ('bowl',))


def test_store_reads_need_a_sequence_of_kinds(tmp_path, kin, task):
    store, scene, _ = _learned_store(tmp_path, kin, task)
    for bad in ('bowl', None, 3):
        # a bare string used to be read as the kinds 'b', 'l', 'o', 'w'
        with pytest.raises(ValueError, match='sequence of kind'):
            store.weights_for('leaking_bottle', bad)
        with pytest.raises(ValueError, match='sequence of kind'):
            learning.weights_from_table(store.table(), 'leaking_bottle', bad)
        with pytest.raises(ValueError, match='sequence of kind'):
            learning.weights_from_table(None, 'leaking_bottle', bad)
    assert tuple(store.weights_for('leaking_bottle', ['bowl']).obstacle) == ('bowl',)


def test_history_lines_are_strict_json(tmp_path, kin, task):
    store, scene, (first,) = _learned_store(tmp_path, kin, task)
    store.record_update('leaking_bottle', first, {'error': float('nan'),
                                                  'ratio': [1.0, float('inf')]})

    def refuse(constant):
        raise AssertionError(f'{constant} is not JSON')
    last = json.loads(store.history_path.read_text().splitlines()[-1], parse_constant=refuse)
    assert last['error'] is None and last['report']['ratio'] == [1.0, None]
    assert last['new_weights'] == first.to_dict()


def test_record_update_checks_its_arguments_before_writing(tmp_path, kin, task):
    store, scene, (first,) = _learned_store(tmp_path, kin, task)
    before, history = store.path.read_bytes(), store.history_path.read_bytes()
    weights = rewards.RewardWeights.initial(('bowl',))
    for new, report, message in ((weights.to_dict(), {}, 'new_weights must be RewardWeights'),
                                 (weights, None, 'report must be a dict'),
                                 (weights, [1], 'report must be a dict'),
                                 (weights, {'note': object()}, 'not JSON-able')):
        with pytest.raises(ValueError, match=message):
            store.record_update('leaking_bottle', new, report)
        # nothing written: the weights file and the history still agree
        assert store.path.read_bytes() == before
        assert store.history_path.read_bytes() == history
        assert store.iterations('leaking_bottle') == 1
    again = WeightStore(store.path)
    assert len(again.history()) == 1   # no 'recovered' line was needed
    assert again.weights_for('leaking_bottle', ('bowl',)) == first


def test_tool_progress_needs_kinematics(kin, task):
    with pytest.raises(ValueError, match='kin must be an ArmKinematics'):
        learning.tool_progress(task[1], None)
