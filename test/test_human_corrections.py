"""Tests of synthetic.human_corrections: corrections recorded as a person would."""

import numpy as np
import pytest

from coadapt_ros.synthetic import human_corrections, simulated_user
from coadapt_ros import learning, rewards
from coadapt_ros.apps.experiments import Pipeline, promp_imitation
from coadapt_ros.nodes.feedback_node import check_humanly_possible
from coadapt_ros.scene import load_scenario


@pytest.fixture(scope='module')
def situations(kin):
    """Return per scenario (scene, start, goal, y_D, robot's adaptation under w_0)."""
    pipeline = Pipeline(kin, promp_imitation())
    out = {}
    for name in ('leaking_bottle_bowl', 'knife_duck'):
        scene, start, goal = load_scenario(name)
        situation = pipeline.situation(scene, start, goal)
        y = pipeline.adapt(situation, rewards.RewardWeights.initial(scene.obstacle_kinds()))
        out[name] = (scene, start, goal, situation.y_D, y)
    return out


@pytest.mark.parametrize('name, manner', [('leaking_bottle_bowl', 'around'),
                                          ('knife_duck', 'above')])
@pytest.mark.parametrize('seed', [0, 1])
def test_a_correction_looks_like_a_person_s(kin, situations, name, manner, seed):
    scene, start, goal, y_D, y = situations[name]
    made = human_corrections.human_correction(y, scene, kin, manner, rng=seed)
    # a person's length at Baxter's 100 Hz
    assert 20.0 <= made.duration <= 30.0 and len(made.times) >= 2000
    np.testing.assert_allclose(np.diff(made.times), 0.01, atol=1e-9)
    # rests at both ends and at least one hesitation on the way (no motion for >= 0.5 s)
    speed = np.linalg.norm(np.diff(made.joints, axis=0), axis=1)
    assert np.all(speed[:100] == 0.0) and np.all(speed[-100:] == 0.0)
    assert len(made.rests) >= 3
    for begin, end in made.rests[1:-1]:
        inside = (made.times[:-1] >= begin) & (made.times[1:] <= end)
        assert end - begin >= 0.4 and np.all(speed[inside] < 1e-9)
    # a person's arm never flips posture between samples
    assert np.max(np.abs(np.diff(made.joints, axis=0))) <= human_corrections.MAX_JUMP
    # uneven timing: the speed while moving varies by more than a factor 2 beyond the ramps
    moving = speed[speed > 0.05 * speed.max()]
    assert np.percentile(moving, 90) > 2 * np.percentile(moving, 10)
    # another arm posture: the recording starts and ends a few tenths of a radian away from
    # the robot's start and goal (over s0, e0, w0)
    swing = [0, 2, 4]
    assert 0.15 <= np.linalg.norm((made.joints[0] - start)[swing]) <= 1.0
    assert 0.15 <= np.linalg.norm((made.joints[-1] - goal)[swing]) <= 1.0
    assert np.max(np.abs(made.joints[-1] - goal)) <= 0.8  # no other IK branch at the goal
    # a posture held mid-movement (by the progress along the path): larger there than at the
    # start, a few tenths of a radian at s0, e0, w0, s0 and w0 one way and e0 the other
    middle = (learning.align_feedback(made.prepared, y, kin) - y)[len(y) // 2]
    assert np.all(np.abs(middle[swing]) >= 0.15) and np.max(np.abs(middle[swing])) <= 1.5
    assert np.sign(middle[0]) == -np.sign(middle[2]) == np.sign(middle[4])
    assert np.linalg.norm(middle[swing]) > np.linalg.norm((made.joints[0] - start)[swing])
    rms = np.sqrt(np.mean((made.prepared - y_D) ** 2, axis=0))
    assert max(rms[1], rms[5]) < 0.35
    np.testing.assert_allclose(kin.fk(made.joints[0]), kin.fk(start), atol=1e-4)
    # prepared: T samples, ends eased onto the robot's start and goal without a jump
    assert made.prepared.shape == y.shape
    np.testing.assert_allclose(made.prepared[[0, -1]], y[[0, -1]], atol=1e-12)
    steps = np.abs(np.diff(made.prepared, axis=0))
    assert steps[[0, 1, -2, -1]].max() < 0.01   # no jump onto the robot's ends
    learning.check_endpoints(made.prepared, y)
    # e(0) of order 1 rad^2 against the robot's trajectory and the imitation
    for reference in (y, y_D):
        assert 0.3 <= learning.learning_error(made.prepared, reference) <= 3.0
    # clears every obstacle's zone, above the table, in the person's manner
    assert made.clearance > 0.0
    assert simulated_user.clearance(kin.fk(made.joints), scene) > 0.0
    assert simulated_user.is_collision_free(made.prepared, scene, kin)
    assert simulated_user.follows_manner(kin.fk(made.prepared), scene, manner)
    other = 'above' if manner == 'around' else 'around'
    assert not simulated_user.follows_manner(kin.fk(made.prepared), scene, other)


def test_corrections_are_seeded_and_inputs_checked(kin, situations):
    scene, _, _, _, y = situations['leaking_bottle_bowl']
    first = human_corrections.human_correction(y, scene, kin, 'around', rng=3)
    again = human_corrections.human_correction(y, scene, kin, 'around', rng=3)
    other = human_corrections.human_correction(y, scene, kin, 'around', rng=4)
    np.testing.assert_array_equal(first.joints, again.joints)
    assert first.joints.shape != other.joints.shape or not np.allclose(first.joints,
                                                                       other.joints)
    with pytest.raises(ValueError, match='manner'):
        human_corrections.human_correction(y, scene, kin, 'under', rng=0)
    with pytest.raises(ValueError, match='no obstacle of kinds'):
        human_corrections.human_correction(y, scene, kin, 'around', rng=0, kinds=('cup',))
    with pytest.raises(ValueError, match='shape'):
        human_corrections.human_correction(y[:, :6], scene, kin, 'around', rng=0)


def test_the_generator_does_not_use_the_reward_model():
    import inspect
    source = inspect.getsource(human_corrections)
    assert 'rewards' not in source.replace('reward model', '')
    assert 'features(' not in source and 'adapt(' not in source


@pytest.mark.parametrize('kwargs, message', [
    ({'reference': 'abc'}, 'reference must be a'),
    ({'reference': 'nan'}, 'reference contains NaN'),
    ({'scene': 'dict'}, 'scene must be a Scene, got dict'),
    ({'kin': None}, 'kin must be an ArmKinematics'),
    ({'kinds': 'bowl'}, 'single string'),
    ({'posture': np.zeros(6)}, 'posture must have shape'),
    ({'posture': np.full(7, np.nan)}, 'posture contains NaN'),
    ({'clearance': -0.1}, 'clearance must be a positive gap'),
    ({'clearance': float('nan')}, 'clearance must be finite'),
    ({'start_range': 0.9}, 'start_range must be a pair'),
    ({'start_range': (np.nan, 1.0)}, 'start_range low must be finite'),
    ({'lift_range': (0.06, 0.02)}, 'low <= high'),
    ({'berth_range': (-0.1, 0.0)}, 'must not be negative'),
    ({'duration_range': (40.0, 20.0)}, 'low <= high'),
    ({'duration_range': (-5.0, -1.0)}, 'duration_range must be positive'),
    ({'rate': 0}, 'rate must be a positive'),
    ({'ik_samples': 0}, 'ik_samples must be an integer >= 2'),
    ({'rng': 'seed'}, 'rng must be'),
])
def test_bad_correction_settings_raise_value_errors(kin, situations, kwargs, message):
    scene, _, _, _, y = situations['leaking_bottle_bowl']
    arguments = dict(reference=y, scene=scene, kin=kin, manner='around', rng=0)
    arguments.update(kwargs)
    if isinstance(arguments['reference'], str) and arguments['reference'] == 'nan':
        arguments['reference'] = np.where(np.arange(len(y))[:, None] == 5, np.nan, y)
    if arguments['scene'] == 'dict':
        arguments['scene'] = scene.to_dict()
    with pytest.raises(ValueError, match=message):
        human_corrections.human_correction(**arguments)


def test_prepare_and_other_posture_check_their_vectors(kin, situations):
    _, start, goal, _, y = situations['leaking_bottle_bowl']
    times = np.arange(len(y), dtype=float)
    with pytest.raises(ValueError, match='start must have shape'):
        human_corrections.prepare(y, times, start[:6], goal, 10)
    with pytest.raises(ValueError, match='goal contains NaN'):
        human_corrections.prepare(y, times, start, np.full(7, np.nan), 10)
    with pytest.raises(ValueError, match='posture offset must have shape'):
        human_corrections.other_posture(kin, start, np.zeros(6))
    frozen = y.copy()
    frozen.setflags(write=False)
    out = human_corrections.prepare(frozen, times, start, goal, 10)
    np.testing.assert_allclose(out[0], start, atol=1e-12)
    np.testing.assert_array_equal(frozen, y)


def test_a_person_repeats_their_posture_and_pace_varies(kin, situations):
    """The same posture for the same person, another one for another person."""
    first = human_corrections.person_posture(5)
    np.testing.assert_array_equal(first, human_corrections.person_posture(5))
    assert not np.allclose(first, human_corrections.person_posture(6))
    assert 0.4 <= abs(first[0]) <= 0.9 and first[0] == -first[2] == first[4]
    scene, _, _, _, y = situations['knife_duck']
    made = [human_corrections.human_correction(y, scene, kin, 'above', rng=seed, posture=first)
            for seed in (0, 1)]
    middles = [(learning.align_feedback(m.prepared, y, kin) - y)[len(y) // 2] for m in made]
    assert np.all(np.sign(middles[0][[0, 2, 4]]) == np.sign(middles[1][[0, 2, 4]]))
    assert made[0].duration != made[1].duration


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_corrections_stay_within_the_arm_s_limits(kin, situations, seed):
    """Every correction of the shipped scenarios passes feedback_node's check of a person's."""
    for name, manner in (('leaking_bottle_bowl', 'around'), ('knife_duck', 'above')):
        scene, _, _, _, y = situations[name]
        made = human_corrections.human_correction(
            y, scene, kin, manner, rng=seed, posture=human_corrections.person_posture(seed))
        check_humanly_possible(kin, made.times, made.joints)
        check_humanly_possible(kin, made.times, learning.ease_ends(made.joints, y[0], y[-1]))


def test_a_too_fast_recording_is_slowed_down_on_the_same_path(kin):
    """Re-timing keeps the spacing, path and rests; only the pace at the fast part changes."""
    times = np.arange(1001) / human_corrections.RATE
    progress = np.clip((times - 1.0) / 8.0, 0.0, 1.0)
    path = np.outer(progress, np.full(7, 0.3))
    path[500:, 3] += 0.03   # e1 jumps at twice its velocity limit for 10 ms
    rests = ((0.0, 1.0), (9.0, 10.0))
    anywhere = {'table_height': -np.inf}   # the joint path is made up: speeds only
    with pytest.raises(ValueError, match='velocity limit'):
        check_humanly_possible(kin, times, path, **anywhere)
    out_times, slowed, moved = human_corrections.within_limits(kin, times, path, rests)
    np.testing.assert_allclose(np.diff(out_times), 0.01)
    assert len(out_times) >= len(times)
    check_humanly_possible(kin, out_times, slowed, **anywhere)
    speed = np.abs(np.diff(slowed, axis=0)) / 0.01 / kin.velocity_limits
    assert speed.max() <= human_corrections.LIMIT_SHARE
    np.testing.assert_array_equal(slowed[[0, -1]], path[[0, -1]])
    assert moved[0] == (0.0, pytest.approx(1.0)) and moved[1][1] == pytest.approx(out_times[-1])
    assert np.all(slowed[out_times <= moved[0][1]] == 0.0)
    # the same path: each sample is the recording at some time (read off s0's progress)
    at = 1.0 + 8.0 * slowed[:, 0] / 0.3
    np.testing.assert_allclose(slowed[:, 3], np.interp(at, times, path[:, 3]), atol=1e-12)
    slow = np.outer(progress, [0.01] * 7)
    same_times, untouched, same = human_corrections.within_limits(kin, times, slow, rests)
    np.testing.assert_array_equal(same_times, times)
    np.testing.assert_array_equal(untouched, slow)
    assert same == rests
