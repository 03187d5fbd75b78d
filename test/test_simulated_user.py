"""Tests of synthetic.simulated_user: manners, collisions, alpha-informative feedback."""

import dataclasses

import numpy as np
import pytest

from coadapt_ros import rewards
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.scene import load_scenario, Obstacle, Scene
from coadapt_ros.synthetic.simulated_user import SimulatedUser

T = 40


@pytest.fixture(scope='module')
def knife_task(kin):
    """Return a knife scene, a straight imitation through the duck and a lifted y*.

    The duck stands on the straight line's middle (the shipped scenario's duck stands beside
    the ProMP imitation, which this synthetic imitation does not follow).
    """
    shipped, start, goal = load_scenario('knife_duck')
    scene = shipped.with_obstacles([Obstacle(center=[0.72, 0.33, -0.01], radius=0.11,
                                             kind='duck')])
    phase = np.linspace(0.0, 1.0, T)[:, None]
    y_D = start + phase * (goal - start)
    var_D = np.full((T, 7), 0.01)
    lifted = y_D + np.sin(np.pi * phase) * np.array([0.0, -0.7, 0.0, 0.6, 0.0, 0.0, 0.0])
    return scene, y_D, var_D, lifted


def _keen_user(**kwargs):
    """Return a user who cares little for imitation and much for passing above the duck."""
    truth = rewards.RewardWeights(w_D=np.ones(7), w_C=1.0, obstacle={'duck': [0, 0, 0, 100.0]})
    context = simulated_user.UserContext('knife', truth, 'above', ('duck',))
    return SimulatedUser(contexts={'knife': context}, **kwargs)


def _fixed_adapter(trajectory):
    """Return an adapter that always answers ``trajectory`` (y* known in advance)."""
    return lambda y_D, var_D, scene, weights, kin: np.array(trajectory)


# --------------------------------------------------------------------------- geometry
def test_manners_are_decided_from_the_tool_path():
    bowl = Obstacle(center=[0.5, 0.0, 0.0], radius=0.1, kind='bowl')
    xs = np.linspace(0.2, 0.8, 61)

    def level(offset, height):
        return np.stack([xs, np.full_like(xs, offset), np.full_like(xs, height)], axis=1)

    beside = level(0.15, 0.0)
    over = np.stack([xs, np.zeros_like(xs), 0.1 + 0.2 * np.exp(-((xs - 0.5) / 0.1) ** 2)], 1)
    side_clip = level(0.08, 0.06)  # inside d_k, outside the 0.75 d_k footprint
    rim = level(0.06, 0.3)  # over the footprint, not over the top's middle
    under = over * np.array([1.0, 1.0, -1.0])
    assert simulated_user.goes_around(beside, bowl)
    assert not simulated_user.goes_above(beside, bowl)
    assert simulated_user.goes_above(over, bowl) and not simulated_user.goes_around(over, bowl)
    assert simulated_user.goes_around(side_clip, bowl)  # beside the object, in its safety zone
    assert not simulated_user.goes_around(side_clip, bowl, footprint=1.0)  # the d_k disc
    assert not simulated_user.goes_above(side_clip, bowl)
    assert not simulated_user.goes_around(rim, bowl)  # over the footprint, at any height
    assert not simulated_user.goes_above(rim, bowl)  # ...but not over the top's middle
    assert simulated_user.goes_above(rim, bowl, inner=1.0)
    assert not simulated_user.goes_above(under, bowl)
    low_entry = over.copy()
    low_entry[25, 2] = -0.01  # over the footprint (0.05 from the axis) below the centre
    assert not simulated_user.goes_above(low_entry, bowl)
    scene = Scene(obstacles=(bowl, dataclasses.replace(bowl, kind='cup', center=[0.5, 0.4, 0])))
    assert simulated_user.follows_manner(over, scene, 'above', kinds=('bowl',))
    assert not simulated_user.follows_manner(over, scene, 'above')
    assert simulated_user.follows_manner(side_clip, scene, 'around', kinds=('bowl',))
    assert not simulated_user.follows_manner(side_clip, scene, 'around', ('bowl',), 1.0)
    with pytest.raises(ValueError, match='unknown manner'):
        simulated_user.follows_manner(over, scene, 'through')
    with pytest.raises(ValueError, match=r'\(N >= 1, 3\)'):
        simulated_user.goes_around(np.zeros((5, 2)), bowl)
    with pytest.raises(ValueError, match='footprint'):
        simulated_user.goes_around(beside, bowl, footprint=0.0)
    with pytest.raises(ValueError, match='inner'):
        simulated_user.goes_above(over, bowl, inner=1.5)


def test_collision_check_uses_exact_kinematics(kin, knife_task):
    scene, y_D, _, lifted = knife_task
    assert simulated_user.clearance(kin.fk(y_D), scene) < 0
    assert not simulated_user.is_collision_free(y_D, scene, kin)
    assert simulated_user.is_collision_free(lifted, scene, kin)
    beyond = lifted.copy()
    beyond[5, 3] = kin.upper[3] + 0.1
    assert not simulated_user.is_collision_free(beyond, scene, kin)


# --------------------------------------------------------------------------- contexts
def test_paper_contexts_prefer_around_bowls_and_above_the_duck():
    contexts = simulated_user.paper_contexts()
    bottle, knife = contexts['leaking_bottle'], contexts['knife']
    assert bottle.manner == 'around' and knife.manner == 'above'
    assert bottle.weights.in_box() and knife.weights.in_box()
    assert bottle.weights.obstacle['bowl'][3] < 0  # moving up near a bowl costs
    assert np.hypot(*bottle.weights.obstacle['bowl'][1:3]) > 0  # moving sideways pays
    assert knife.weights.obstacle['duck'][3] > 0  # moving up near the duck pays
    with pytest.raises(ValueError, match='lack obstacle weights'):
        simulated_user.UserContext('knife', knife.weights, 'above', ('bowl',))


def test_true_weights_follow_the_scene(knife_task):
    scene = knife_task[0]
    user = SimulatedUser()
    truth = user.true_weights(scene)
    assert truth == user.contexts['knife'].weights
    with_bowl = scene.with_obstacles(scene.obstacles + (
        Obstacle(center=[0.5, 0.5, 0.0], radius=0.1, kind='bowl'),))
    assert np.all(user.true_weights(with_bowl).obstacle['bowl'] == 0)
    with pytest.raises(ValueError, match='no preference'):
        user.true_weights(dataclasses.replace(scene, manipulated='sponge'))


# --------------------------------------------------------------------------- feedback
@pytest.mark.parametrize('alpha, noise', [(0.3, 0.0), (0.8, 0.0), (0.5, 0.05)])
def test_feedback_is_alpha_informative_and_collision_free(kin, knife_task, alpha, noise):
    scene, y_D, var_D, lifted = knife_task
    user = _keen_user(alpha=alpha, noise=noise, adapter=_fixed_adapter(lifted), seed=4)
    answer = user.feedback(y_D, y_D, var_D, scene, kin)
    assert answer.trajectory is not None
    f = user._scorer(y_D, var_D, scene, kin)
    assert f(lifted) > f(y_D)
    assert f(answer.trajectory) - f(y_D) >= alpha * (f(lifted) - f(y_D)) - 1e-9
    assert answer.gain == pytest.approx(f(answer.trajectory) - f(y_D))
    assert answer.informativeness >= alpha
    assert simulated_user.is_collision_free(answer.trajectory, scene, kin)
    np.testing.assert_allclose(answer.trajectory[[0, -1]], y_D[[0, -1]], atol=1e-12)
    assert answer.blend <= 1.0
    if noise:
        assert answer.noisy or answer.blend == 1.0


def test_a_user_needs_a_better_collision_free_trajectory(kin, knife_task):
    scene, y_D, var_D, lifted = knife_task
    satisfied = _keen_user(adapter=_fixed_adapter(lifted)).feedback(
        lifted, y_D, var_D, scene, kin)
    assert satisfied.trajectory is None and satisfied.informativeness == 1.0
    through = _keen_user(adapter=_fixed_adapter(y_D))
    worse = y_D + 0.01 * np.sin(np.linspace(0, np.pi, T))[:, None]
    with pytest.raises(ValueError, match='no collision-free alpha-informative'):
        through.feedback(worse, y_D, var_D, scene, kin)
    with pytest.raises(ValueError, match='alpha'):
        SimulatedUser(alpha=0.0)


def test_true_reward_is_the_rewards_dot_product(kin, knife_task):
    scene, y_D, var_D, lifted = knife_task
    user = SimulatedUser(adapter=_fixed_adapter(lifted))
    expected = rewards.reward(lifted, y_D, var_D, scene, user.true_weights(scene), kin)
    assert user.true_reward(lifted, y_D, var_D, scene, kin) == pytest.approx(expected)
    assert user.follows_manner(lifted, scene, kin)
    assert not user.follows_manner(y_D, scene, kin)


# --------------------------------------------------------------------------- integration
def test_a_few_feedbacks_teach_the_bottle_to_go_around_the_bowl(tmp_path, kin):
    """Imitation (ProMP), adaptation (MPC), simulated user and learner in one short loop."""
    from coadapt_ros.apps.experiments import Pipeline, promp_imitation
    from coadapt_ros.learning import CoactiveLearner, WeightStore

    scene, start, goal = load_scenario('leaking_bottle_bowl')
    pipeline = Pipeline(kin, promp_imitation())
    situation = pipeline.situation(scene, start, goal)
    y_D, var_D = situation.y_D, situation.var_D
    user = SimulatedUser(adapter=pipeline.solve)
    learner = CoactiveLearner(WeightStore(tmp_path / 'weights.yaml'))
    y = first = pipeline.adapt(situation, learner.weights_for(scene))
    assert simulated_user.clearance(kin.fk(y_D), scene) < 0  # the imitation collides
    assert pipeline.verified(y, situation)
    assert simulated_user.follows_manner(kin.fk(y), scene, 'above')  # initial: over the bowl
    for feedbacks in range(1, 4):
        answer = user.feedback(y, y_D, var_D, scene, kin)
        assert answer.trajectory is not None and answer.informativeness >= user.alpha
        assert user.follows_manner(answer.trajectory, scene, kin)  # feedback shows the manner
        learned, report = learner.update(y, answer.trajectory, y_D, var_D, scene, kin)
        assert learned.in_box()
        assert report.alpha['obstacles']['bowl'] == pytest.approx(feedbacks ** -0.5)
        y = pipeline.adapt(situation, learned)
        assert pipeline.verified(y, situation)
        if user.follows_manner(y, scene, kin):
            break
    assert user.follows_manner(y, scene, kin), 'still not around the bowl after 3 feedbacks'
    assert (user.true_reward(y, y_D, var_D, scene, kin)
            > user.true_reward(first, y_D, var_D, scene, kin))


def test_tool_paths_must_be_finite_points(knife_task):
    scene = knife_task[0]
    obstacle = scene.obstacles[0]
    for bad, message in ((np.full((5, 3), np.nan), 'NaN or inf'),
                         (np.zeros((0, 3)), r'shape \(N >= 1, 3\)'),
                         (np.zeros((5, 2)), r'shape \(N >= 1, 3\)'),
                         ('abc', 'array of numbers')):
        for call in (lambda: simulated_user.clearance(bad, scene),
                     lambda: simulated_user.follows_manner(bad, scene, 'above'),
                     lambda: simulated_user.goes_around(bad, obstacle),
                     lambda: simulated_user.goes_above(bad, obstacle)):
            with pytest.raises(ValueError, match=message):
                call()


def test_contexts_and_users_check_their_settings():
    with pytest.raises(ValueError, match='scale must be >= 0'):
        simulated_user.paper_contexts(-1.0)
    with pytest.raises(ValueError, match='scale must be a number'):
        simulated_user.paper_contexts('a')
    weights = rewards.RewardWeights.initial(('bowl',))
    with pytest.raises(ValueError, match='true weights must be RewardWeights, got dict'):
        simulated_user.UserContext('bottle', weights.to_dict(), 'around', ('bowl',))
    with pytest.raises(ValueError, match='single string'):
        simulated_user.UserContext('bottle', weights, 'around', 'bowl')
    for kwargs, message in (({'alpha': 'a'}, 'alpha must be a number'),
                            ({'noise': None}, 'noise must be a number'),
                            ({'satisfied_below': float('nan')}, 'satisfied_below must be')):
        with pytest.raises(ValueError, match=message):
            simulated_user.SimulatedUser(**kwargs)
