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
from coadapt_ros.learning import CoactiveLearner, WeightStore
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


def test_resample_maps_any_timing_onto_the_phase():
    line = np.linspace(0.0, 1.0, 7)[:, None] * np.array([[1.0, -2.0]])
    out = learning.resample_trajectory(line, 11)
    assert out.shape == (11, 2)
    np.testing.assert_allclose(out[:, 0], np.linspace(0, 1, 11))
    times = np.array([0.0, 0.1, 0.2, 5.0])  # uneven, seconds, not starting at 0 phase 0.5
    values = np.array([[0.0], [1.0], [2.0], [3.0]])
    out = learning.resample_trajectory(values, 3, times + 100.0)
    np.testing.assert_allclose(out[:, 0], [0.0, np.interp(2.5, times, values[:, 0]), 3.0])
    with pytest.raises(ValueError, match='strictly increasing'):
        learning.resample_trajectory(values, 3, [0, 1, 1, 2])
    with pytest.raises(ValueError, match='n_steps'):
        learning.resample_trajectory(values, 1)
    with pytest.raises(ValueError, match='NaN'):
        learning.resample_trajectory([[0.0], [np.nan]], 3)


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
    with pytest.raises(ValueError, match='unknown learning rule'):
        learning.coactive_step(w, good, bad, 0.5, {'bowl': 1.0, 'duck': 1.0}, rule='adam')


def test_normalized_step_is_bounded_and_still_ranks_the_feedback_higher():
    rng = np.random.default_rng(3)
    kinds = ('bowl',)
    w = _weights(kinds)
    width = w.upper_bounds(kinds) - w.lower_bounds(kinds)
    for _ in range(20):
        scale = 10.0 ** rng.uniform(-4, 4, size=rewards.RewardWeights.size(kinds))
        good = rewards.RewardWeights.from_vector(rng.normal(size=scale.size) * scale, kinds)
        bad = rewards.RewardWeights.from_vector(rng.normal(size=scale.size) * scale, kinds)
        new = learning.coactive_step(w, good, bad, 0.7, {'bowl': 0.7}, rule='normalized',
                                     eta=0.2)
        change = new.vector(kinds) - w.vector(kinds)
        assert np.all(np.abs(change) <= 0.7 * 0.2 * width + 1e-12)
        difference = good.vector(kinds) - bad.vector(kinds)
        assert change @ difference >= 0.0
        assert np.all(np.sign(change) == np.sign(difference))


def test_normalized_step_equals_the_paper_step_for_small_differences():
    kinds = ('bowl',)
    w = _weights(kinds)
    tiny = rewards.RewardWeights.from_vector(np.linspace(-0.01, 0.01, 14), kinds)
    zero = rewards.RewardWeights.zeros(kinds)
    paper = learning.coactive_step(w, tiny, zero, 0.5, {'bowl': 0.5})
    normed = learning.coactive_step(w, tiny, zero, 0.5, {'bowl': 0.5}, rule='normalized')
    np.testing.assert_allclose(normed.vector(kinds), paper.vector(kinds), atol=1e-8)
    # Five times the sampling rate: the paper's step grows five-fold, the normalised one
    # stays within a quarter of the box.
    big = rewards.RewardWeights.from_vector(np.full(14, 400.0), kinds)
    slammed = learning.coactive_step(w, big, zero, 1.0, {'bowl': 1.0}).project()
    capped = learning.coactive_step(w, big, zero, 1.0, {'bowl': 1.0}, rule='normalized')
    assert np.all(slammed.vector(kinds) == w.upper_bounds(kinds))
    assert np.all(capped.vector(kinds) < w.upper_bounds(kinds))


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
    expected = rewards.RewardWeights.from_vector(w0.vector(('bowl',)) + diff, ('bowl',))
    assert new == expected.project()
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
    longer = learning.resample_trajectory(adapted, 2 * T - 1)   # its samples and midpoints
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


def test_normalized_rule_through_the_learner(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    normed = CoactiveLearner(WeightStore(tmp_path / 'n.yaml'), rule='normalized', eta=0.01)
    w_n, report = normed.update(adapted, feedback, y_D, var_D, scene, kin)
    assert report.rule == 'normalized'
    change = w_n.vector(('bowl',)) - report.old_weights.vector(('bowl',))
    width = w_n.upper_bounds(('bowl',)) - w_n.lower_bounds(('bowl',))
    assert np.all(np.abs(change) <= 0.01 * width + 1e-12)
    assert change @ report.feature_difference.vector(('bowl',)) > 0
    with pytest.raises(ValueError, match='eta'):
        CoactiveLearner(normed.store, rule='normalized', eta=0.0)


# --------------------------------------------------------------------------- checked rule
@pytest.fixture(scope='module')
def knife_correction(kin):
    """Return the knife scenario's ProMP situation, w_0's adaptation and a person's correction.

    The correction (human-like, seed 2) is large (e ~ 0.5 rad^2) and the paper's first step
    on it makes the next adaptation further from it (checked in the test).
    """
    from coadapt_ros import human_corrections
    from coadapt_ros.experiments import Pipeline, promp_imitation

    scene, start, goal = load_scenario('knife_duck')
    pipeline = Pipeline(kin, promp_imitation())
    situation = pipeline.situation(scene, start, goal)
    y = pipeline.adapt(situation, rewards.RewardWeights.initial(('duck',)))
    made = human_corrections.human_correction(y, scene, kin, 'above', rng=2)
    return pipeline, situation, y, made.prepared


def test_checked_update_never_moves_further_where_the_paper_rule_does(
        tmp_path, kin, knife_correction):
    pipeline, situation, y, ybar = knife_correction
    args = (situation.y_D, situation.var_D, situation.scene, kin)
    before = learning.learning_error(ybar, y)
    assert before > 0.3  # a large, person-like correction
    paper = CoactiveLearner(WeightStore(tmp_path / 'paper.yaml'), rule='paper')
    w_paper, _ = paper.update(y, ybar, *args)
    assert learning.learning_error(ybar, pipeline.adapt(situation, w_paper)) > 1.02 * before
    checked = CoactiveLearner(WeightStore(tmp_path / 'checked.yaml'))
    assert checked.rule == 'checked'  # the default
    assert checked.manner_slack == learning.MANNER_SLACK == 0.02
    strict = CoactiveLearner(WeightStore(tmp_path / 'strict.yaml'), manner_slack=0.0)
    for learner in (checked, strict):
        current = y
        for _ in range(3):
            w, report = learner.update(current, ybar, *args)
            assert report.error_before == pytest.approx(learning.learning_error(ybar, current))
            if report.error_after > report.error_before:
                # only to take on the person's manner, and by at most the slack
                assert report.manner['before'] == 2 and report.manner['after'] < 2
                assert report.error_after <= (1 + learner.manner_slack) * report.error_before
            nxt = pipeline.adapt(situation, w)  # the robot's next move: what the check measured
            assert learning.learning_error(ybar, nxt) == pytest.approx(report.error_after)
            assert w.in_box()
            current = nxt
        assert learning.learning_error(ybar, current) <= (1 + learner.manner_slack) * before
    with pytest.raises(ValueError, match='manner_slack'):
        CoactiveLearner(WeightStore(tmp_path / 'bad.yaml'), manner_slack=-0.1)


def test_checked_report_states_step_errors_and_cost(tmp_path, kin, knife_correction):
    pipeline, situation, y, ybar = knife_correction
    store = WeightStore(tmp_path / 'w.yaml')
    learner = CoactiveLearner(store, budget=5, manner_slack=0.0)
    new, report = learner.update(y, ybar, situation.y_D, situation.var_D, situation.scene, kin)
    checks = report.manner['checks'] if report.manner else 0
    assert 1 <= len(report.trials) <= 5 and report.adaptations == len(report.trials) + checks
    assert set(CoactiveLearner.DIRECTIONS) <= set(report.step)
    assert all(length >= 0.0 for length in report.step.values())
    assert report.accepted == (new != report.old_weights) == any(report.step.values())
    # the default criterion: the trial closest in tool path and e together (each relative to
    # the robot's trajectory) among trials no further in e
    assert report.criterion == 'both'
    eligible = [t for t in report.trials
                if t['error'] is not None and t['error'] <= report.error_before]
    assert all(t['tool_error'] is not None for t in eligible)

    def score(trial):  # manner first (rank, moved situations failed), then closeness
        return (trial['manner_rank'], trial['moved_failures'],
                trial['tool_error'] / report.tool_error + trial['error'] / report.error_before)
    if report.accepted:
        kept = min(eligible, key=score)
        assert report.tool_error_after == pytest.approx(kept['tool_error'])
        assert score(kept)[2] < 2.0 or score(kept)[0] < report.manner['before']
        assert report.error_after == pytest.approx(kept['error'])
    else:
        assert report.error_after == pytest.approx(report.error)
    assert report.tool_error == pytest.approx(learning.tool_path_error(ybar, y, kin))
    # the kept weights are Proj_C(w + sum_g c_g d_g) along the directions of the paper's step s
    # (and the compass directions the search tried)
    kinds = ('duck',)
    paper = CoactiveLearner(WeightStore(tmp_path / 'p.yaml'), rule='paper')
    raw = learning.coactive_step(report.old_weights, rewards.features(
        ybar, situation.y_D, situation.var_D, situation.scene, kin), rewards.features(
        y, situation.y_D, situation.var_D, situation.scene, kin), 1.0, {'duck': 1.0})
    step = raw.vector(kinds) - report.old_weights.vector(kinds)
    search = learning._CheckedSearch(paper, report.old_weights, kinds, ybar, situation.y_D,
                                     situation.var_D, situation.scene, kin, None)
    directions, _ = search.search_directions(step, y)
    expected = report.old_weights.vector(kinds) + sum(
        report.step[name] * directions[name] for name in report.step)
    np.testing.assert_allclose(new.vector(kinds), np.clip(expected, new.lower_bounds(kinds),
                                                          new.upper_bounds(kinds)))
    entry = store.history()[-1]
    for key in ('error_before', 'error_after', 'step', 'adaptations', 'accepted', 'trials'):
        assert key in entry['report']
    json.dumps(report.to_dict())
    assert store.iterations('knife', 'duck') == 1


def test_checked_update_ranks_a_person_s_manner_first(tmp_path, kin, knife_correction):
    pipeline, situation, y, ybar = knife_correction
    scene = situation.scene
    # the person passes the duck above where the robot, under w_0, goes around it
    assert learning.path_manners(kin.fk(ybar), scene) == ('above',)
    assert learning.path_manners(kin.fk(y), scene) == ('around',)
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'))
    new, report = learner.update(y, ybar, situation.y_D, situation.var_D, scene, kin)
    assert report.manner['feedback'] == ['above'] and report.manner['before'] == 2
    ranked = [t['manner_rank'] for t in report.trials if t['manner_rank'] is not None]
    assert report.manner['after'] == min(ranked + [2])  # the best rank any trial reached
    # further in e only by the slack, and only for the person's manner
    assert report.error_after <= (1 + learner.manner_slack) * report.error_before
    if report.error_after > report.error_before:
        assert report.manner['after'] < 2
    nxt = pipeline.adapt(situation, new)
    assert learning.learning_error(ybar, nxt) == pytest.approx(report.error_after)
    if report.manner['after'] < 2:  # kept for its manner: the next move goes above
        assert learning.path_manners(kin.fk(nxt), scene) == ('above',)
    # the step's upward deviation weight never fell (the person went above)
    assert new.obstacle['duck'][3] >= report.old_weights.obstacle['duck'][3]
    assert np.array_equal(new.w_D, report.old_weights.w_D)  # posture waits for the manner


def _adapter_answering(trajectory, success=True):
    """Return a checked-rule adapter that always answers ``trajectory``."""
    result = types.SimpleNamespace(trajectory=np.array(trajectory), success=success,
                                   status='converged' if success else 'infeasible')
    calls = []

    def adapter(y_D, var_D, scene, weights, kin, config):
        calls.append(weights)
        return result
    adapter.calls = calls
    return adapter


def test_checked_update_keeps_the_weights_when_no_trial_comes_closer(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    for worse, success in ((adapted + 0.3, True), (feedback, False)):
        store = WeightStore(tmp_path / f'w{success}.yaml')
        adapter = _adapter_answering(worse, success)
        learner = CoactiveLearner(store, adapter=adapter, budget=6)
        old = learner.weights_for(scene)
        new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
        assert new == old and not report.accepted
        assert all(v == 0.0 for v in report.step.values())
        assert report.error_after == pytest.approx(report.error_before)
        assert len(report.trials) == 6  # the budget is kept
        assert report.adaptations == len(adapter.calls)  # trials and moved-scene checks
        assert all(w.in_box() for w in adapter.calls)
        # a failed adaptation (its trajectory equals the feedback) is never taken
        assert all(t['error'] is None for t in report.trials) == (not success)
        assert store.iterations('leaking_bottle') == 1  # the feedback still counts
        assert store.history()[-1]['report']['accepted'] is False
    with pytest.raises(ValueError, match='budget'):
        CoactiveLearner(store, budget=0)


@pytest.mark.parametrize('criterion', learning.CRITERIA)
def test_checked_update_stays_in_the_box_on_wild_feedback(tmp_path, kin, task, criterion):
    scene, y_D, var_D, adapted, _ = task
    rng = np.random.default_rng(5)
    wild = adapted + np.sin(np.linspace(0, np.pi, T))[:, None] * rng.normal(0, 1.5, 7)
    # an adapter that makes any weight change look better: the search goes to the box
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'),
                              adapter=_adapter_answering(wild), budget=8, criterion=criterion)
    new, report = learner.update(adapted, wild, y_D, var_D, scene, kin)
    assert new.in_box() and report.accepted and report.error_after == 0.0
    first = CoactiveLearner.ORDER[criterion][0]
    assert report.step[first] == 1.0  # the first step, clipped to C, came no closer after
    assert report.trials[0]['direction'] == first


def _adapter_by_weights(adapted, feedback):
    """Return a deterministic adapter whose answer depends on the weights, counting calls."""
    calls = []

    def adapter(y_D, var_D, scene, weights, kin, config):
        calls.append(weights)
        share = 0.5 * (1.0 + np.tanh(0.01 * (weights.vector(('bowl',)).sum() - 120.0)))
        return adapted + share * (feedback - adapted)
    adapter.calls = calls
    return adapter


def test_the_memo_answers_repeated_adaptations_without_changing_the_update(
        tmp_path, kin, task):
    scene, y_D, var_D, adapted, _ = task
    rng = np.random.default_rng(5)
    wild = adapted + np.sin(np.linspace(0, np.pi, T))[:, None] * rng.normal(0, 1.5, 7)
    runs = {}
    for memo in (0, learning.MEMO_SIZE):
        adapter = _adapter_by_weights(adapted, wild)
        learner = CoactiveLearner(WeightStore(tmp_path / f'w{memo}.yaml'), adapter=adapter,
                                  budget=8, memo=memo)
        y, reports = adapted, []
        for _ in range(3):   # the paper's protocol: the same correction, re-adapting after each
            new, report = learner.update(y, wild, y_D, var_D, scene, kin)
            reports.append(report)
            y = adapter(y_D, var_D, scene, new, kin, None)
        for report in reports:   # every trial and check: an adaptation or the memo
            checks = report.manner['checks'] if report.manner else 0
            assert report.adaptations + report.reused == len(report.trials) + checks
        # every call but the protocol's own three re-adaptations is one the reports count
        assert sum(r.adaptations for r in reports) == len(adapter.calls) - 3
        runs[memo] = reports
    plain, remembered = runs[0], runs[learning.MEMO_SIZE]
    assert all(r.reused == 0 for r in plain)
    assert sum(r.reused for r in remembered) > 0   # e.g. the kept weights checked again
    for a, b in zip(plain, remembered):            # the same search, the same outcome
        assert a.new_weights == b.new_weights and a.error_after == b.error_after
        assert a.trials == b.trials
    assert remembered[0].to_dict()['reused'] == remembered[0].reused
    with pytest.raises(ValueError, match='memo'):
        CoactiveLearner(WeightStore(tmp_path / 'x.yaml'), memo=-1)


def test_adaptation_memo_keeps_what_may_be_reused_only(kin, task):
    scene, y_D, var_D, adapted, _ = task
    weights = rewards.RewardWeights.initial(scene.obstacle_kinds())
    kinds = tuple(sorted(scene.obstacle_kinds()))
    memo = learning.AdaptationMemo(2)
    key = memo.key(y_D, var_D, scene, weights, kinds, None)
    assert key == memo.key(y_D.copy(), var_D.copy(), scene, weights, kinds, None)
    memo.put(key, kin, 'done', adapted)
    status, answer = memo.get(key, kin)
    assert status == 'done' and np.array_equal(answer, adapted)
    answer += 1.0   # a copy: the memo's entry is untouched
    assert np.array_equal(memo.get(key, kin)[1], adapted)
    assert memo.get(key, object()) is None   # adapted with other kinematics
    others = [memo.key(y_D, var_D, scene, weights, kinds, AdaptationConfig(horizon=h))
              for h in (9, 13)]
    assert key not in others and others[0] != others[1]   # the settings are in the key
    moved = memo.key(y_D + 1e-9, var_D, scene, weights, kinds, None)
    assert moved != key
    memo.put(moved, kin, 'time_limit', None)   # cut short: a second try may finish
    assert memo.get(moved, kin) is None
    memo.put(others[0], kin, 'infeasible', None)
    memo.put(others[1], kin, 'done', adapted)
    assert len(memo) == 2 and memo.get(key, kin) is None   # the oldest went first
    assert memo.get(others[0], kin) == ('infeasible', None)
    assert memo.key(y_D, var_D, scene, weights, kinds, lambda: None) is None  # not picklable
    nothing = learning.AdaptationMemo(0)
    nothing.put(key, kin, 'done', adapted)
    assert len(nothing) == 0


def test_compass_directions_find_a_weight_the_coactive_directions_miss(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    # a model in which only raising w_D at e1 against the paper's sign brings y closer
    closer = adapted + 0.5 * (feedback - adapted)

    def adapter(y_D, var_D, scene, weights, kin, config):
        return closer if weights.w_D[3] > 40.0 else adapted + 0.2
    found = {}
    for compass in (False, True):
        learner = CoactiveLearner(WeightStore(tmp_path / f'w{compass}.yaml'), adapter=adapter,
                                  compass=compass, keep_manner=False)
        for update in range(1, 15):  # the same correction again, as in the paper's protocol
            new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
            assert report.adaptations == learner.budget or report.accepted
            assert report.error_after <= report.error_before and new.in_box()
            if report.accepted:
                found[compass] = (update, report)
                break
    assert False not in found  # the paper's directions never raise w_D[e1] here
    update, report = found[True]
    # the compass tries one weight further each update: e1 (index 3) at the 4th at the latest
    assert update <= 4 and report.step['w_D[e1]+'] > 0.0
    assert report.error_after == pytest.approx(learning.learning_error(feedback, closer))
    names = learning.component_names(('bowl',))
    assert names[3] == 'w_D[e1]' and len(names) == rewards.RewardWeights.size(('bowl',))


def _line(start, stop, n=50):
    """Return n points on the segment from start to stop."""
    return np.linspace(np.asarray(start, float), np.asarray(stop, float), n)


def test_path_manners_tell_above_from_around(task):
    scene = task[0]
    bowl = scene.obstacles[0]
    c, d = bowl.center, bowl.radius
    over = _line(c + [0.0, -0.3, d + 0.02], c + [0.0, 0.3, d + 0.02])
    beside = _line(c + [-1.2 * d, -0.3, 0.0], c + [-1.2 * d, 0.3, 0.0])
    rim = _line(c + [-0.6 * d, -0.3, d], c + [-0.6 * d, 0.3, d])  # over the rim only
    assert learning.path_manners(over, scene) == ('above',)
    assert learning.path_manners(beside, scene) == ('around',)
    assert learning.path_manners(rim, scene) == (None,)


def test_moved_scenes_move_the_obstacles_with_a_manner_sideways(task):
    scene = task[0]
    bowl = scene.obstacles[0]
    path = _line(bowl.center + [0.0, -0.3, 0.1], bowl.center + [0.0, 0.3, 0.1])
    moved = learning.moved_scenes(scene, path, ('around',), share=0.5)
    assert len(moved) == 2
    shifts = [m.obstacles[0].center - bowl.center for m in moved]
    for shift in shifts:  # perpendicular to the transfer (along y), horizontal, 0.5 d_k
        np.testing.assert_allclose(np.abs(shift), [0.5 * bowl.radius, 0.0, 0.0], atol=1e-12)
    assert shifts[0][0] == -shifts[1][0]
    assert learning.moved_scenes(scene, path, (None,)) == ()


def test_moved_ends_move_start_and_goal_across_the_transfer_and_the_obstacle_along(kin, task):
    scene, y_D, var_D = task[:3]
    tool = kin.fk(y_D)
    along = tool[-1, :2] - tool[0, :2]
    side = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    bowl = scene.obstacles[0]
    sample = int(np.argmin(np.linalg.norm(tool[:, :2] - bowl.center[:2], axis=1)))
    offset = bowl.center[:2] - tool[sample, :2]
    found = learning.moved_ends(y_D, var_D, scene, kin, shift=0.03)
    assert 1 <= len(found) <= 4
    assert len({v.label for v in found}) == len(found)
    for variation in found:
        new_tool = kin.fk(variation.y_D)
        moves = [new_tool[i, :2] - tool[i, :2] for i in (0, -1)]
        for move in moves:  # 3 cm across the transfer, tool height kept
            np.testing.assert_allclose(abs(move @ side), 0.03, atol=1e-3)
            assert abs(move @ along) < 1e-3
        np.testing.assert_allclose(new_tool[[0, -1], 2], tool[[0, -1], 2], atol=1e-3)
        # the blended imitation keeps the old variance; the bowl keeps its offset from the path
        assert variation.var_D is var_D or np.array_equal(variation.var_D, var_D)
        moved = variation.scene.obstacles[0]
        np.testing.assert_allclose(moved.center[:2] - new_tool[sample, :2], offset, atol=1e-9)
        assert moved.center[2] == bowl.center[2] and moved.radius == bowl.radius
    # the robot's imitation, where given, gives the new y_D and var_D
    asked = []

    def imitation(start, goal):
        asked.append((start, goal))
        return y_D + 0.0, var_D * 2.0
    given = learning.moved_ends(y_D, var_D, scene, kin, shift=0.03, imitation=imitation)
    assert len(asked) == len(given) and all(np.array_equal(v.var_D, 2 * var_D) for v in given)
    with pytest.raises(ValueError, match='shape'):
        learning.moved_ends(y_D, var_D, scene, kin, imitation=lambda s, g: (y_D[:5], var_D))
    with pytest.raises(ValueError, match='shift'):
        learning.moved_ends(y_D, var_D, scene, kin, shift=0.0)


def test_a_call_s_imitation_model_serves_its_moved_end_checks(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    monkeypatch.setattr(learning, 'path_manners', lambda tool, scene: ('around',))
    calls = {'learner': 0, 'call': 0}

    def counting(name):
        def imitation(start, goal):
            calls[name] += 1
            return y_D, var_D
        return imitation

    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), jitter=0.0,
                              imitation_model=counting('learner'))
    old = _weights(('bowl',))
    learning._CheckedSearch(learner, old, ('bowl',), feedback, y_D, var_D, scene, kin, None,
                            imitation_model=counting('call'))
    assert calls['call'] > 0 and calls['learner'] == 0   # the call's, not the learner's
    learning._CheckedSearch(learner, old, ('bowl',), feedback, y_D, var_D, scene, kin, None)
    assert calls['learner'] == calls['call']
    with pytest.raises(ValueError, match='imitation_model must be callable'):
        learner.update(adapted, feedback, y_D, var_D, scene, kin, imitation_model=3)


def test_a_failure_that_used_up_its_time_is_not_remembered(tmp_path, kin, task):
    # adapt() reports an MPC failure whose fallback ran out of time with the MPC's status:
    # only its total time tells; a second try (a less busy machine) must run again
    scene, y_D, var_D, adapted, feedback = task
    config = AdaptationConfig(time_limit=2.0)
    answers = []

    def adapter(y_D, var_D, scene, weights, kin, config):
        answers.append(weights)
        return types.SimpleNamespace(trajectory=adapted, success=False, status='infeasible',
                                     total_time=elapsed)
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), adapter=adapter)
    old = _weights(('bowl',))
    search = learning._CheckedSearch(learner, old, ('bowl',), feedback, y_D, var_D, scene, kin,
                                     config)
    elapsed = 2.0   # the whole budget
    assert search.adapt(old) == ('time_limit', None) and len(learner.memo) == 0
    assert search.adapt(old) == ('time_limit', None) and len(answers) == 2  # tried again
    elapsed = 0.3   # failed within its time: final, remembered
    assert search.adapt(old) == ('infeasible', None) and len(learner.memo) == 1
    assert search.adapt(old) == ('infeasible', None) and len(answers) == 3
    assert search.reused == 1


def test_the_checks_try_first_the_situation_that_failed_before(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    monkeypatch.setattr(learning, 'path_manners', lambda tool, scene: ('around',))
    order = []

    def adapter(y_D, var_D, scene, weights, kin, config):
        index = next((i for i, v in enumerate(search.variations)
                      if v.y_D is y_D and v.scene is scene), None)
        order.append(index)
        failing = index is not None and index == len(search.variations) - 1
        return types.SimpleNamespace(trajectory=adapted, success=not failing,
                                     status='infeasible' if failing else 'converged')
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), adapter=adapter, memo=0)
    old = _weights(('bowl',))
    search = learning._CheckedSearch(learner, old, ('bowl',), feedback, y_D, var_D, scene, kin,
                                     None)
    n = len(search.variations)
    assert n >= 2
    assert search.manner_key(adapted, old, 0.5) == (1, 1, 0.5)   # the last situation fails
    assert order == list(range(n))
    del order[:]
    trial = _weights(('bowl',), w_D=31.0)
    # a best that failed once already: a trial failing once cannot beat it; it is cut at
    # its first check, the one that failed before (in the given order it was the last)
    assert search.manner_key(adapted, trial, 0.6, beat=(1, 1, 0.4)) == (1, 1, 0.6)
    assert order == [n - 1]
    del order[:]
    assert search.manner_key(adapted, trial, 0.6) == (1, 1, 0.6)   # the full count: the same
    assert order == [n - 1] + list(range(n - 1))


def test_imitation_steps_that_fail_where_the_ends_move_are_not_kept(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    # the robot already goes around, as the feedback; weights with a changed w_D bring the
    # next move closer on the training situation but fail (infeasible) where the ends move
    near = adapted + 0.5 * (feedback - adapted)
    monkeypatch.setattr(learning, 'path_manners', lambda tool, scene: ('around',))
    failed = types.SimpleNamespace(trajectory=adapted, success=False, status='infeasible')

    def adapter(y_D_used, var_D, moved, weights, kin, config):
        if not np.allclose(weights.w_D, 30.0):  # a w_D step
            return near if np.array_equal(y_D_used, y_D) else failed
        return adapted
    kept = {}
    for ends in (0.0, learning.END_SHIFT):
        learner = CoactiveLearner(WeightStore(tmp_path / f'w{ends}.yaml'), adapter=adapter,
                                  imitation='always', jitter=0.0, ends=ends)
        store_weights = _weights()
        learner.store.record_update('leaking_bottle', store_weights, {})
        new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
        assert report.error_after <= report.error_before
        kept[ends] = (new, report)
    new, report = kept[0.0]  # without moved ends the w_D step is kept
    assert report.accepted and not np.allclose(new.w_D, 30.0)
    new, report = kept[learning.END_SHIFT]
    assert report.manner['situations'] and report.manner['failed_before'] == 0
    assert np.allclose(new.w_D, 30.0)  # it failed elsewhere: not kept
    assert report.manner['after'] == 0
    assert report.adaptations == len(report.trials) + report.manner['checks']


def test_moved_situation_checks_adapt_without_the_fallback_unless_asked(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    monkeypatch.setattr(learning, 'path_manners', lambda tool, scene: ('around',))
    near = adapted + 0.5 * (feedback - adapted)
    robot_config = AdaptationConfig(time_limit=7.0)
    for check_fallback in (False, True):
        seen = []  # (training situation?, config) of every adaptation

        def adapter(y_D_used, var_D, moved, weights, kin, config):
            seen.append((moved is scene and y_D_used is y_D, config))
            return near
        learner = CoactiveLearner(WeightStore(tmp_path / f'w{check_fallback}.yaml'),
                                  adapter=adapter, config=robot_config, jitter=0.25,
                                  check_fallback=check_fallback)
        _, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
        training = [config for home, config in seen if home]
        checks = [config for home, config in seen if not home]
        assert training and checks and len(checks) == report.manner['checks']
        assert all(config is robot_config for config in training)  # the robot's own
        assert all(config.time_limit == 7.0 for config in checks)
        assert all(config.whole_fallback is check_fallback for config in checks)


def _judged(kin, verdicts):
    """Return a path_manners stand-in: the verdict of the trajectory whose tool path it gets."""
    tools = [(np.asarray(kin.fk(trajectory)), verdict) for trajectory, verdict in verdicts]

    def judge(tool_path, scene):
        for tool, verdict in tools:
            if tool.shape == np.shape(tool_path) and np.allclose(tool, tool_path):
                return (verdict,)
        return (None,)
    return judge


def test_checked_update_keeps_the_feedback_s_manner_before_closeness(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    # the robot goes above, the feedback around; every second trial comes closer in e but
    # still goes above, the others come less close and go around
    closer = adapted + 0.6 * (feedback - adapted)
    around = adapted + 0.3 * (feedback - adapted)
    monkeypatch.setattr(learning, 'path_manners', _judged(
        kin, [(feedback, 'around'), (around, 'around'), (closer, 'above'),
              (adapted, 'above')]))
    for keep in (True, False):
        calls = []

        def adapter(y_D, var_D, scene, weights, kin, config):
            calls.append(weights)
            return closer if len(calls) % 2 else around
        learner = CoactiveLearner(WeightStore(tmp_path / f'w{keep}.yaml'), adapter=adapter,
                                  keep_manner=keep, jitter=0.0, ends=0.0)
        new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
        assert report.accepted and new.in_box()
        assert report.error_after <= report.error_before
        kept = learning.learning_error(feedback, around if keep else closer)
        assert report.error_after == pytest.approx(kept)
        if keep:
            assert report.manner == {'feedback': ['around'], 'before': 2, 'after': 0,
                                     'checks': 0, 'situations': [], 'failed_before': 0,
                                     'failed_after': 0}
            ranks = [t['manner_rank'] for t in report.trials if t['manner_rank'] is not None]
            assert min(ranks) == report.manner['after']
        else:
            assert report.manner is None


def test_moved_scene_checks_rank_weights_whose_manner_holds_elsewhere_first(
        tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    # two candidates go around where the bowl stands and come equally close; only weights
    # with a strong sideways deviation keep going around when the bowl stands elsewhere
    near = adapted + 0.5 * (feedback - adapted)
    monkeypatch.setattr(learning, 'path_manners', _judged(
        kin, [(feedback, 'around'), (near, 'around'), (adapted, 'above')]))
    bowl = scene.obstacles[0]

    def adapter(y_D, var_D, moved, weights, kin, config):
        at_home = np.allclose(moved.obstacles[0].center, bowl.center)
        if at_home or abs(weights.obstacle['bowl'][1]) > 1.0:
            return near
        return adapted  # elsewhere it goes above again
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), adapter=adapter)
    new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    assert report.manner['checks'] > 0
    assert report.adaptations == len(report.trials) + report.manner['checks']
    ranks = {t['manner_rank'] for t in report.trials if t['manner_rank'] is not None}
    if 0 in ranks:  # some trial moved the sideways deviation weight far enough
        assert report.manner['after'] == 0 and abs(new.obstacle['bowl'][1]) > 1.0
    else:
        assert report.manner['after'] == 1


def test_manner_signs_and_a_held_manner_shape_the_step(tmp_path, kin, task, monkeypatch):
    scene, y_D, var_D, adapted, feedback = task
    kinds = ('bowl',)
    monkeypatch.setattr(learning, 'path_manners', lambda tool, scene: ('around',))
    old = _weights(kinds, block=(1.0, -4.0, 0.0, -3.0))
    learner = CoactiveLearner(WeightStore(tmp_path / 'w.yaml'), jitter=0.0, across=False,
                              imitation='always')
    search = learning._CheckedSearch(learner, old, kinds, feedback, y_D, var_D, scene, kin,
                                     None)
    z = rewards.N_JOINTS + 1 + 3
    assert search.manner_signs()[z] == -1.0  # around: dev_z may not rise
    step = np.zeros(rewards.RewardWeights.size(kinds))
    step[:rewards.N_JOINTS] = -5.0
    step[rewards.N_JOINTS + 1:rewards.N_JOINTS + 5] = [2.0, -2.0, 6.0, 4.0]
    directions, order = search.search_directions(step, adapted)
    dev = slice(rewards.N_JOINTS + 2, rewards.N_JOINTS + 5)
    # the robot passes the bowl as the feedback does: the deviation weights only lengthen
    unit = old.vector(kinds)[dev] / np.linalg.norm(old.vector(kinds)[dev])
    moved = directions['obstacles'][dev]
    np.testing.assert_allclose(moved, (np.r_[-2.0, 6.0, 0.0] @ unit) * unit)
    assert np.r_[-2.0, 6.0, 0.0] @ unit > 0.0
    assert directions['obstacles'][z] <= 0.0
    assert directions['obstacles'][rewards.N_JOINTS + 1] == 2.0  # distance weight: free
    np.testing.assert_allclose(directions['w_D'][:rewards.N_JOINTS], -5.0)
    assert order[0] == 'obstacles'
    never = learning._CheckedSearch(CoactiveLearner(WeightStore(tmp_path / 'n.yaml'),
                                                    imitation='never'), old,
                                    kinds, feedback, y_D, var_D, scene, kin, None)
    assert not np.any(never.search_directions(step, adapted)[0]['all'][:rewards.N_JOINTS])
    for bad in ({'imitation': 'sometimes'}, {'jitter': 2.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            CoactiveLearner(WeightStore(tmp_path / 'b.yaml'), **bad)
    options = {'manner_sign': False, 'hold_manner': False, 'jitter': 0.0}
    for across in (False, True):
        free = learning._CheckedSearch(
            CoactiveLearner(WeightStore(tmp_path / 'f.yaml'), across=across, **options), old,
            kinds, feedback, y_D, var_D, scene, kin, None)
        shown = free.search_directions(step, adapted)[0]['obstacles'][dev]
        ends = kin.fk(feedback[[0, -1]])
        along = np.r_[ends[1, :2] - ends[0, :2], 0.0]
        if across:  # no deviation along the transfer: the person's lead or lag
            assert shown @ along == pytest.approx(0.0, abs=1e-9)
            assert shown[2] == 4.0
        else:
            np.testing.assert_allclose(shown, [-2.0, 6.0, 4.0])


def _warped(trajectory, power):
    """Return ``trajectory`` run along the same path with phase ``t ** power``."""
    phase = np.linspace(0.0, 1.0, len(trajectory))
    return learning.resample_trajectory(trajectory, len(trajectory), phase ** (1.0 / power))


def test_alignment_by_tool_progress_ignores_timing(kin, task):
    _, y_D, _, adapted, feedback = task
    slow = _warped(feedback, 2.0)  # the same path, first slow then fast
    # a rest in the middle: the same samples repeated
    rest = np.concatenate([feedback[:T // 2], np.repeat(feedback[T // 2:T // 2 + 1], 15, 0),
                           feedback[T // 2:]])
    for other in (slow, rest):
        assert learning.learning_error(learning.resample_trajectory(other, T), feedback) > 1e-3
        aligned = learning.align_feedback(other, feedback, kin)
        assert aligned.shape == feedback.shape
        np.testing.assert_allclose(aligned, feedback, atol=0.02)
        assert learning.tool_path_error(other, feedback, kin) < 1e-5
    np.testing.assert_array_equal(learning.align_feedback(slow, adapted, kin)[[0, -1]],
                                  slow[[0, -1]])
    progress = learning.tool_progress(rest, kin)
    assert progress[0] == 0.0 and progress[-1] == 1.0 and np.all(np.diff(progress) >= 0)
    assert np.all(np.diff(progress)[T // 2:T // 2 + 15] == 0.0)  # at rest: no progress
    # the arm's posture moving while the tool stands still still counts a little
    from coadapt_ros.human_corrections import POSTURE_PATTERN, other_posture
    elbow = other_posture(kin, y_D[0], 0.3 * np.array(POSTURE_PATTERN))  # the same tool point
    assert 0.0 < learning.tool_progress(np.array([y_D[0], elbow, y_D[-1]]), kin)[1] < 0.01
    assert learning.tool_path_error(adapted, feedback, kin) > 1e-4
    with pytest.raises(ValueError, match='never moves'):
        learning.tool_progress(np.repeat(y_D[:1], 5, axis=0), kin)


def test_tool_criterion_never_takes_a_trial_further_in_e(tmp_path, kin, task):
    scene, y_D, var_D, adapted, feedback = task
    before = learning.learning_error(feedback, adapted)
    # the feedback's own path, badly timed: its tool path is the feedback's, but e is larger
    late = _warped(feedback, 4.0)
    assert learning.learning_error(feedback, late) > before
    assert learning.tool_path_error(feedback, late, kin) < 1e-5
    learner = CoactiveLearner(WeightStore(tmp_path / 'a.yaml'),
                              adapter=_adapter_answering(late), budget=4)
    new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    assert not report.accepted and new == report.old_weights
    assert all(t['tool_error'] is None for t in report.trials)
    # timed a little differently, within the robot's e: taken for its tool path
    near = _warped(feedback, 1.15)
    assert learning.learning_error(feedback, near) < before
    learner = CoactiveLearner(WeightStore(tmp_path / 'b.yaml'),
                              adapter=_adapter_answering(near), budget=4)
    new, report = learner.update(adapted, feedback, y_D, var_D, scene, kin)
    assert report.accepted and report.tool_error_after < 1e-5 < report.tool_error
    with pytest.raises(ValueError, match='criterion'):
        CoactiveLearner(WeightStore(tmp_path / 'c.yaml'), criterion='speed')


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

    monkeypatch.setattr(learning.os, 'replace', failing_replace)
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


# ------------------------------------------------------------------ store bounds (issue 16)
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
    monkeypatch.setattr(learning, 'MAX_OBJECTS', 3)
    for name in ('a', 'b', 'c'):
        store.record_update(name, _initial_weights(), {})
    with pytest.raises(ValueError, match='MAX_OBJECTS'):
        store.record_update('d', _initial_weights(), {})
    store.record_update('a', _initial_weights(), {})  # a known one still learns
    assert not store.path.read_text().count('\nd:')


def test_a_crash_between_the_weights_write_and_the_history_append_is_reconciled(
        tmp_path, monkeypatch):
    from coadapt_ros import learning
    store = WeightStore(tmp_path / 'w.yaml')
    store.record_update('knife', _initial_weights(), {})

    def crash(path, line):
        raise OSError('power cut')
    monkeypatch.setattr(learning, '_append_line', crash)
    with pytest.raises(OSError):
        store.record_update('bottle', _initial_weights(), {})  # in the file, not the history
    monkeypatch.undo()
    assert [e['event'] for e in store.history()] == ['update']
    again = WeightStore(store.path)  # the restart notices and records the difference
    events = again.history()
    assert [e['event'] for e in events] == ['update', 'recovered']
    assert list(events[-1]['changes']) == ['bottle']
    assert learning._replay(events, len(events)) == again.table()['objects']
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
    monkeypatch.setattr('coadapt_ros.fileio.tempfile.mkstemp', refused)
    learner = CoactiveLearner(store, rule='paper')
    with pytest.raises(PermissionError):
        learner.update(task[3], task[4], task[1], task[2], scene, kin)
    assert store.path.read_bytes() == before and store.history_path.read_bytes() == history
    assert store.iterations('leaking_bottle') == 1
    assert store.weights_for('leaking_bottle', ('bowl',)) == first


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
                            ({'endpoint_tolerance': None}, 'endpoint_tolerance must be'),
                            ({'jitter': None}, 'jitter must be a number'),
                            ({'ends': float('nan')}, 'ends must be finite'),
                            ({'manner_slack': 'x'}, 'manner_slack must be a number'),
                            ({'budget': 'a'}, 'budget must be an integer')):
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
        with pytest.raises(ValueError, match='n_steps must be an integer'):
            learning.resample_trajectory(np.zeros((5, 7)), bad)
    for bad in ('a', None):
        with pytest.raises(ValueError, match='endpoint tolerance must be'):
            learning.prepare_feedback(np.zeros((5, 7)), np.zeros((5, 7)), tolerance=bad)
    with pytest.raises(ValueError, match='feedback is not a numeric array'):
        learning.learning_error({'a': 1}, np.zeros((5, 7)))
    with pytest.raises(ValueError, match=r'shape \(N >= 2, d\), got \(1, 7\)'):
        learning.learning_error(np.zeros((1, 7)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match='times must be finite and strictly increasing'):
        learning.resample_trajectory(np.zeros((5, 7)), 4, times=[0, 1, 3, 2, 4])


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
