"""Tests of the experiment command's helpers (the full run is a command, not a test)."""

import dataclasses
import json

import numpy as np
import pytest

from coadapt_ros.apps import experiments
from coadapt_ros import learning, rewards
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.adaptation import AdaptationConfig
from coadapt_ros.scene import load_scenario
from coadapt_ros.util.jsonable import to_plain

TABLE_MARGIN = AdaptationConfig().table_margin


def line_imitation(start, goal):
    """Return a 40-sample joint-space line from ``start`` to ``goal`` and a small variance."""
    phase = np.linspace(0.0, 1.0, 40)[:, None]
    return start + phase * (goal - start), np.full((40, 7), 0.01)


@pytest.mark.parametrize('name', ['leaking_bottle_bowl', 'knife_duck'])
def test_shipped_scenarios_start_and_end_above_the_table_margin(kin, name):
    scene, start, goal = load_scenario(name)
    assert TABLE_MARGIN >= 0.005  # a realistic clearance, not a numerical one
    heights = kin.fk(np.array([start, goal]))[:, 2] - scene.table.surface_height
    assert np.all(heights >= TABLE_MARGIN) and np.all(heights <= 0.05)


def test_quick_caps_the_run_and_bad_counts_are_refused():
    args = experiments.parse_args(['--quick', '--output', 'x', '--seed', '3'])
    assert args.situations == 3 and args.iterations == 3 and args.seed == 3
    assert experiments.parse_args([]).situations == 20
    with pytest.raises(SystemExit):
        experiments.parse_args(['--situations', '0'])


def test_cosines_of_weights():
    kinds = ('bowl',)
    truth = rewards.RewardWeights.initial(kinds).for_kinds(kinds)
    truth = rewards.RewardWeights(truth.w_D, truth.w_C, {'bowl': [0, -60, 0, -10]})
    same = experiments.weight_cosines(truth, truth, kinds)
    assert same['all'] == pytest.approx(1.0) and same['obstacle'] == pytest.approx(1.0)
    initial = experiments.weight_cosines(rewards.RewardWeights.initial(kinds), truth, kinds)
    assert initial['obstacle'] == 0.0 and 0.0 < initial['all'] < 1.0


def test_held_out_situations_move_start_goal_and_obstacle(kin):
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    phase = np.linspace(0.0, 1.0, 30)[:, None]

    def imitation(s, g):
        return s + phase * (g - s), np.full((30, 7), 0.01)

    pipeline = experiments.Pipeline(kin, imitation, adapter=lambda *a: a[0])
    found = experiments.held_out_situations(pipeline, scene, start, goal, 4,
                                            np.random.default_rng(0))
    assert len(found) == 4
    for situation in found:
        assert not np.allclose(situation.start, start)
        assert np.linalg.norm(kin.fk(situation.start) - kin.fk(start)) <= 0.05 * np.sqrt(2) + 1e-3
        moved = situation.scene.obstacles[0].center
        assert moved[2] == scene.obstacles[0].center[2]
        nearest = np.min(np.linalg.norm(kin.fk(situation.y_D)[:, :2] - moved[:2], axis=1))
        assert nearest <= 0.03 * np.sqrt(2) + 1e-9
        ends = kin.fk(np.array([situation.start, situation.goal]))
        assert np.all(ends[:, 2] >= scene.table.surface_height + TABLE_MARGIN)
    assert pipeline.adapt(found[0], None) is not None and pipeline.adapt_calls == 1


def test_offset_placement_keeps_the_obstacle_beside_the_path(kin):
    shipped, start, goal = load_scenario('knife_duck')
    tool = kin.fk(line_imitation(start, goal)[0])
    duck = dataclasses.replace(shipped.obstacles[0], radius=0.1,
                               center=np.r_[tool[20, :2] + [0.085, 0.0], tool[20, 2]])
    scene = shipped.with_obstacles([duck])
    pipeline = experiments.Pipeline(kin, line_imitation, adapter=lambda *a: a[0])
    found = experiments.held_out_situations(pipeline, scene, start, goal, 4,
                                            np.random.default_rng(1), 'offset')
    spread = experiments.OFFSET_SPREAD
    anchor = np.argmin(np.linalg.norm(tool[:, :2] - duck.center[:2], axis=1))
    offset = duck.center[:2] - tool[anchor, :2]
    assert abs(anchor - 20) <= 1 and np.linalg.norm(offset) == pytest.approx(0.085, abs=0.005)
    for situation in found:
        center = situation.scene.obstacles[0].center
        path = kin.fk(situation.y_D)
        nearby = path[anchor - spread['samples']:anchor + spread['samples'] + 1, :2]
        residual = center[:2] - nearby - offset
        # beside a nearby sample, offset as in the scenario, +- the spread along the offset
        along = np.abs(residual @ offset) / np.linalg.norm(offset)
        across = np.abs(residual[:, 0] * offset[1] - residual[:, 1] * offset[0])
        across /= np.linalg.norm(offset)
        assert np.any((along <= spread['sideways'] + 1e-9) & (across < 1e-9))
        assert center[2] == duck.center[2]
        assert simulated_user.clearance(path, situation.scene) < 0  # the imitation meets it
    with pytest.raises(ValueError, match='placement'):
        experiments.held_out_situations(pipeline, scene, start, goal, 1,
                                        np.random.default_rng(1), 'anywhere')


def test_knife_initial_weights_go_around_the_duck(kin):
    """The shipped knife scenario: w_E = 0 slides past the duck's side, off its footprint.

    (Before the whole-arm constraints it also clipped the d_k disc; keeping the hand out of the
    duck's body now takes it wider.)
    """
    scene, start, goal = load_scenario('knife_duck')
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    situation = pipeline.situation(scene, start, goal)
    duck = scene.obstacles[0]
    assert simulated_user.clearance(kin.fk(situation.y_D), scene) < 0  # the imitation collides
    y = pipeline.adapt(situation, rewards.RewardWeights.initial(('duck',)))
    tool = kin.fk(y)
    assert pipeline.verified(y, situation)
    assert simulated_user.goes_around(tool, duck) and not simulated_user.goes_above(tool, duck)


def test_learning_curve_with_human_like_feedback_never_rises(tmp_path, kin):
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    pipeline = experiments.Pipeline(kin, line_imitation)
    situation = pipeline.situation(scene, start, goal)
    user = simulated_user.SimulatedUser(adapter=pipeline.solve)
    curve = experiments.learning_curve(pipeline, user, situation, 'checked', 2, tmp_path,
                                       'human', np.random.default_rng(0))
    assert len(curve['errors']) == len(curve['errors_3']) == 3 and curve['errors'][0] > 0.3
    budget = experiments.make_learner(pipeline, None, 'checked').budget
    # never further: each kept step was re-adapted and came no further from the correction
    assert all(b <= a for a, b in zip(curve['errors'], curve['errors'][1:]))
    assert curve['largest_rise'] <= 0.0
    assert all(1 <= n <= budget for n in curve['adaptations'])
    assert all(0 < e3 <= e for e3, e in zip(curve['errors_3'], curve['errors']))  # a subset
    weights = np.zeros((40, 7))
    weights[:, list(experiments.PAPER_JOINTS)] = 1.0
    assert experiments.error_3(weights, np.zeros((40, 7))) == pytest.approx(3.0)
    assert {kind for kind, _ in experiments.RUNS} == set(experiments.FEEDBACK_KINDS)


def test_a_learning_curve_ends_at_the_last_verified_adaptation(tmp_path, kin, monkeypatch):
    from coadapt_ros import adaptation
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    real = adaptation.adapt
    calls = []

    def adapt_failing_from_the_third(*args, **kwargs):   # the curve's own adaptations
        result = real(*args, **kwargs)
        calls.append(result)
        return dataclasses.replace(result, success=False, status='infeasible',
                                   reason='made up') if len(calls) >= 3 else result
    pipeline = experiments.Pipeline(kin, line_imitation)
    situation = pipeline.situation(scene, start, goal)
    user = simulated_user.SimulatedUser(adapter=pipeline.solve)
    monkeypatch.setattr(experiments, 'make_learner', lambda pipe, store, rule: learning.
                        CoactiveLearner(store, 'paper'))
    monkeypatch.setattr(adaptation, 'adapt', adapt_failing_from_the_third)
    curve = experiments.learning_curve(pipeline, user, situation, 'paper', 5, tmp_path,
                                       'human', np.random.default_rng(0))
    # y(0) and y(1) verified, the adaptation after update 2 failed: no e(2) of it
    assert len(curve['errors']) == len(curve['errors_3']) == 2
    assert curve['stopped']['iteration'] == 2 and curve['stopped']['adaptation_status'] == \
        'infeasible' and 'made up' in curve['stopped']['reason']
    assert curve['ratio'] == pytest.approx(curve['errors'][1] / curve['errors'][0])
    summary = experiments.summary_markdown(
        {'learning_curve': {'c': dict(curve, rule='paper', T=40)}, 'contexts': {},
         'situations': 1, 'seed': 0, 'adapt_calls': 3, 'adapt_statuses': {},
         'adapt_seconds': 1.0, 'seconds': 1.0}, 'x')
    assert '| – |' in summary and 'stopped at i = 2: the adaptation infeasible' in summary


def test_summary_table_lists_every_context_and_rule():
    rule = {'after': {'success': 1.0, 'collision_free': 1.0, 'around': 1.0, 'above': 0.0},
            'feedbacks': 3, 'normalized_regret': 0.05,
            'cos_after': {'all': 0.9, 'obstacle': 0.95}}
    context = {'imitation_collides': 1.0, 'rules': {'paper': rule, 'simulated, checked': rule},
               'before': {'success': 0.0, 'around': 0.0, 'above': 1.0},
               'cos_before': {'all': 0.8, 'obstacle': 0.0}}
    curve = {'rule': 'paper', 'T': 200, 'errors': [1.0, 0.5, 0.2, 0.1], 'ratio': 0.1,
             'largest_step': [0.1, 0.05, 0.02], 'clipped': [2, 1, 1], 'stopped': None}
    human = dict(curve, kind='human', scenario='knife', rule='checked', errors_3=[0.4, 0.3],
                 largest_rise=-0.05, adaptations=[8, 8, 8])
    context['rules']['human, checked'] = dict(rule, after_1={'success': 0.5})
    results = {'learning_curve': {'paper, T = 200': curve, 'human': human},
               'contexts': {'leaking_bottle': context, 'knife': context}, 'situations': 20,
               'seed': 0, 'adapt_calls': 5, 'adapt_statuses': {'converged': 5},
               'adapt_seconds': 1.0, 'seconds': 2.0}
    text = experiments.summary_markdown(results, 'coadapt-experiments --seed 0')
    assert '`coadapt-experiments --seed 0`' in text
    assert text.count('| leaking_bottle |') == 3 and text.count('| knife |') == 4
    assert '| paper | 200 | 1.0000 |' in text and '0.100' in text
    assert '| human | knife | checked | 200 |' in text and '| 24 |' in text
    assert '| 0% | 50% | 100% |' in text  # success before, after 1, after all
    plain = json.loads(json.dumps(to_plain({'a': np.arange(3), 'b': np.float64(1.5),
                                            'c': (np.bool_(True), np.int64(2))})))
    assert plain == {'a': [0, 1, 2], 'b': 1.5, 'c': [True, 2]}
    # what run() writes to results.json reads back as the same numbers
    written = json.loads(json.dumps(to_plain(results)))
    assert written['contexts']['knife']['rules']['human, checked']['after_1'] == {'success': 0.5}
    assert written['learning_curve']['human']['adaptations'] == [8, 8, 8]


def test_learner_options_reach_the_checked_learners_only(monkeypatch):
    pipeline = experiments.Pipeline(None, lambda s, g: None)
    monkeypatch.setattr(experiments, 'LEARNER_OPTIONS', {'eta': 0.5, 'frozen': ['w_D']})
    checked = experiments.make_learner(pipeline, None, 'checked')
    assert checked.eta == 0.5 and checked.frozen == ('w_D',)
    paper = experiments.make_learner(pipeline, None, 'paper')
    assert paper.eta == learning.learner.ETA and paper.frozen == learning.learner.FROZEN


def test_learner_options_parse_yaml_values_and_name_a_bad_pair():
    from coadapt_ros.apps import experiments

    assert dict(map(experiments.learner_option, ['frozen=[w_P]', 'eta=0.5', 'align=false'])) \
        == {'frozen': ['w_P'], 'eta': 0.5, 'align': False}
    with pytest.raises(ValueError, match="key=value, got 'budget'"):
        experiments.learner_option('budget')


def test_the_simulated_user_s_optimum_has_a_longer_time_limit_than_the_learner_s(
        monkeypatch, kin):
    from coadapt_ros import adaptation
    seen = []

    def fake_adapt(y_D, var_D, scene, weights, kin, config=None):
        seen.append(config)
        return np.asarray(y_D)
    monkeypatch.setattr(adaptation, 'adapt', fake_adapt)
    pipeline = experiments.Pipeline(kin, None)
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    y_D = np.linspace(start, goal, 20)
    weights = rewards.RewardWeights.initial()
    optimum = pipeline.oracle(y_D, np.zeros_like(y_D), scene, weights, kin)
    assert np.array_equal(optimum, y_D) and pipeline.adapt_calls == 1
    assert seen[-1].time_limit == experiments.ORACLE_TIME_LIMIT
    assert experiments.ORACLE_TIME_LIMIT > AdaptationConfig().time_limit
    robot = AdaptationConfig(time_limit=3.0)
    pipeline.learner_adapter(y_D, np.zeros_like(y_D), scene, weights, kin, robot)
    assert seen[-1] is robot  # the learner's own settings reach the adaptation


def test_a_recorded_correction_is_prepared_as_the_paper_did_and_given_again(tmp_path, kin):
    from coadapt_ros.synthetic import human_corrections
    scene, start, goal = load_scenario('leaking_bottle_bowl')
    pipeline = experiments.Pipeline(kin, line_imitation)
    situation = pipeline.situation(scene, start, goal)
    # a person's recording: 20 s at 100 Hz, slow then fast, in another posture (s0 0.3 rad
    # off from start to end), with a bump around the bowl
    times = np.arange(2001) / 100.0
    progress = (times / times[-1])[:, None] ** 1.5
    posture = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    joints = (start + progress * (goal - start) + posture
              + np.sin(np.pi * progress) * np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0]))
    statistics, curve = experiments.recorded_learning_curve(
        pipeline, situation, times, joints, 'paper', 2, tmp_path)
    assert statistics['duration'] == pytest.approx(20.0)
    assert statistics['rate'] == pytest.approx(100.0)
    assert statistics['start_offset'] == pytest.approx(0.3)   # norm over s0, e0, w0
    assert statistics['goal_offset'] == pytest.approx(0.3)
    feedback = curve['feedback']
    assert np.array_equal(feedback, human_corrections.prepare(joints, times, start, goal, 40))
    assert np.array_equal(feedback[0], start) and np.array_equal(feedback[-1], goal)
    assert statistics['error'] == pytest.approx(learning.learning_error(feedback,
                                                                        situation.y_D))
    # per joint, of the prepared correction (ends replaced), not of the recording
    assert np.allclose(statistics['rms'], np.sqrt(np.mean((feedback - situation.y_D) ** 2, 0)))
    tool_gap = np.linalg.norm(kin.fk(feedback) - kin.fk(situation.y_D), axis=1)
    assert statistics['tool_max'] == pytest.approx(tool_gap.max()) and tool_gap.max() > 0.05
    assert statistics['clearance'] == pytest.approx(
        simulated_user.clearance(kin.fk(joints), scene))
    assert len(curve['errors']) == 3 and not curve['stopped']
    first = pipeline.adapt(situation, rewards.RewardWeights.initial(scene.obstacle_kinds()))
    assert curve['errors'][0] == pytest.approx(learning.learning_error(feedback, first))
    assert list(tmp_path.glob('curve_recorded_leaking_bottle_paper_T40.yaml'))
    with pytest.raises(ValueError, match='the recording must have shape'):
        experiments.recorded_learning_curve(pipeline, situation, times, joints[:, :6],
                                            'paper', 1, tmp_path)
    with pytest.raises(ValueError, match='one entry per sample'):
        human_corrections.correction_statistics(joints, times[1:], situation.y_D, scene, kin)
