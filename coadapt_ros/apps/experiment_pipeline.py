"""The experiments' pipeline: imitation and adaptation counted, held-out situations, scores.

:class:`Pipeline` runs the imitation and the adaptation for every experiment of
:mod:`coadapt_ros.apps.experiments` (counting calls, time and statuses);
:func:`held_out_situations` moves start, goal and obstacle of a scenario (seeded);
:func:`evaluate` scores weights on situations (verified collision-free, in the user's manner,
regret under the user's true weights).
"""

import time

import numpy as np

from coadapt_ros import adaptation, rewards
from coadapt_ros.synthetic import scenarios, simulated_user

#: Scenario of each experiment (:data:`coadapt_ros.synthetic.scenarios.SCENARIOS`): file, title
#: and how
#: its held-out situations place the obstacle (see :func:`held_out_situations`): the bowl on the
#: new imitation's path, the duck beside it, as far off the path as in the scenario (a side clip
#: for the initial weights).
EXPERIMENTS = scenarios.SCENARIOS
#: How far (m) held-out starts, goals and obstacles move from the scenario's.
SPREAD = {'start': 0.05, 'goal': 0.05, 'obstacle': 0.03}
#: 'offset' placement: the obstacle moves up to this many samples along the new imitation's
#: tool path and up to this far (m) towards or away from it.
OFFSET_SPREAD = {'samples': 8, 'sideways': 0.01}
END_CLEARANCE = scenarios.END_CLEARANCE
PLACEMENTS = scenarios.PLACEMENTS
Situation = scenarios.Situation
promp_imitation = scenarios.promp_imitation


#: Time limit (s) of the simulated user's own adaptation ``y*`` (:meth:`Pipeline.oracle`).
ORACLE_TIME_LIMIT = 120.0


class Pipeline:
    """Imitation and adaptation shared by all experiments (counts calls, time and statuses).

    Parameters
    ----------
    kin : ArmKinematics
        The arm.
    imitation : callable
        ``imitation(start, goal) -> (y_D, var_D)``, both (T, 7).
    adapter : callable, optional
        ``adapter(y_D, var_D, scene, weights, kin)`` returning an AdaptationResult (or just the
        (T, 7) trajectory); :func:`coadapt_ros.adaptation.adapt` by default.
    """

    def __init__(self, kin, imitation, adapter=None):
        self.kin = kin
        self.imitation = imitation
        self.adapter = adapter
        self.adapt_calls = 0
        self.adapt_seconds = 0.0
        self.statuses = {}
        self.last_status = None

    def situation(self, scene, start, goal):
        """Return the :class:`Situation` of a scene and task."""
        y_D, var_D = self.imitation(start, goal)
        return Situation(scene, np.array(start), np.array(goal), np.asarray(y_D),
                         np.asarray(var_D))

    def solve(self, y_D, var_D, scene, weights, kin, config=None):
        """Return the adapted trajectory (T, 7) (``config``: as :meth:`result`)."""
        return self.trajectory(self.result(y_D, var_D, scene, weights, kin, config))

    @staticmethod
    def trajectory(result):
        """Return the trajectory (T, 7) of an adapter's result (or of a bare trajectory)."""
        return np.array(getattr(result, 'trajectory', result), dtype=float)

    def oracle(self, y_D, var_D, scene, weights, kin):
        """Return the simulated user's ``y*`` (T, 7): the adaptation, with a longer time limit.

        ``y*`` is what the user would show, not a plan the robot must produce in real time:
        :data:`ORACLE_TIME_LIMIT` keeps it from depending on how busy the machine is (with the
        robot's 10 s, a loaded machine turned some T = 600 ``y*`` into a failed MPC run that
        misses the goal, and the user's feedback with it).
        """
        from coadapt_ros.adaptation import AdaptationConfig
        return self.solve(y_D, var_D, scene, weights, kin,
                          AdaptationConfig(time_limit=ORACLE_TIME_LIMIT))

    def learner_adapter(self, y_D, var_D, scene, weights, kin, config=None):
        """Return the adaptation result; the checked learner's re-adaptation (counted).

        ``config``: the learner's settings of this adaptation (as :meth:`result`).
        """
        return self.result(y_D, var_D, scene, weights, kin, config)

    def result(self, y_D, var_D, scene, weights, kin, config=None):
        """Return the adapter's result (an AdaptationResult, or a trajectory), counted.

        ``config`` reaches :func:`~coadapt_ros.adaptation.adapt`; a custom adapter of the
        pipeline ignores it.
        """
        began = time.perf_counter()
        if self.adapter is None:
            from coadapt_ros import adaptation
            result = adaptation.adapt(y_D, var_D, scene, weights, kin, config)
        else:
            result = self.adapter(y_D, var_D, scene, weights, kin)
        self.adapt_seconds += time.perf_counter() - began
        self.adapt_calls += 1
        status = getattr(result, 'status', 'trajectory')
        self.statuses[status] = self.statuses.get(status, 0) + 1
        self.last_status = status
        return result

    def adapt(self, situation, weights):
        """Return the adapted trajectory (T, 7) of ``situation`` under ``weights``."""
        return self.solve(situation.y_D, situation.var_D, situation.scene, weights, self.kin)

    def verified(self, trajectory, situation):
        """Return whether a trajectory passes the adaptation's exact-FK verification."""
        from coadapt_ros import adaptation
        return bool(adaptation.verify(trajectory, situation.y_D, situation.scene,
                                      self.kin).ok)


# --------------------------------------------------------------------------- situations
def held_out_situations(pipeline, scene, start, goal, count, rng, placement='nearest'):
    """Return ``count`` situations with the start, goal and obstacles moved at random.

    Starts and goals move horizontally by up to ``SPREAD`` (IK from the scenario's, tool
    pointing down; their tool heights stay at least the adaptation's table margin above the
    surface and their tool points :data:`END_CLEARANCE` off every safety sphere, and the
    adaptation's endpoint rule holds, whole arm included). Obstacles
    keep their height and move with the new imitation's tool path:

    * ``'nearest'``: onto the path's point nearest (horizontally) to the scenario's obstacle,
      then horizontally by up to ``SPREAD['obstacle']``, so the imitation still meets it;
    * ``'offset'``: the scenario's horizontal offset from the sample of its imitation's tool
      path nearest to the obstacle is kept, applied at a sample up to
      ``OFFSET_SPREAD['samples']`` away on the new path and lengthened or shortened by up to
      ``OFFSET_SPREAD['sideways']``; situations whose imitation misses the obstacle are
      skipped. An obstacle beside the path stays beside it (not re-centred on it).

    Parameters
    ----------
    pipeline : Pipeline
    scene : Scene
        The scenario's scene.
    start, goal : numpy.ndarray, shape (7,)
        The scenario's start and goal configurations.
    count : int
    rng : numpy.random.Generator
    placement : {'nearest', 'offset'}

    Returns
    -------
    list of Situation
    """
    scenarios.check_placement(placement)
    kin = pipeline.kin
    old_tool = kin.fk(np.asarray(pipeline.imitation(start, goal)[0]))
    anchors = [scenarios.path_anchor(old_tool, obstacle) for obstacle in scene.obstacles]
    found = []
    attempts = 0
    while len(found) < count:
        attempts += 1
        if attempts > 20 * count + 20:
            raise RuntimeError(f'could only make {len(found)} of {count} held-out situations')
        new_start = _moved_configuration(kin, start, SPREAD['start'], rng)
        new_goal = _moved_configuration(kin, goal, SPREAD['goal'], rng)
        if new_start is None or new_goal is None:
            continue
        y_D, _ = pipeline.imitation(new_start, new_goal)
        tool_D = kin.fk(np.asarray(y_D))
        if placement == 'nearest':
            obstacles = [_nearest_placement(tool_D, obstacle, rng) for obstacle in scene.obstacles]
        else:
            obstacles = [_offset_placement(tool_D, obstacle, anchor, rng)
                         for obstacle, anchor in zip(scene.obstacles, anchors)]
        moved = scene.with_obstacles(obstacles)
        if not scenarios.ends_clear(kin, moved, new_start, new_goal, placement):
            continue  # an obstacle on the start or goal makes no task
        if np.min(kin.fk(np.array([new_start, new_goal]))[:, 2]) < _lowest_end(scene):
            continue  # the tool must start and end the table margin above the surface
        if placement == 'offset' and simulated_user.clearance(tool_D, moved) >= 0:
            continue  # the imitation misses the obstacle: nothing to adapt
        if adaptation.endpoint_problems(y_D, moved, kin):
            continue  # a link in a body at the start or goal: no weights could adapt it
        found.append(pipeline.situation(moved, new_start, new_goal))
    return found


def _nearest_placement(tool_D, obstacle, rng):
    """Return ``obstacle`` on the tool path's point nearest to it, shifted at random."""
    shift = rng.uniform(-SPREAD['obstacle'], SPREAD['obstacle'], size=2)
    return scenarios.place_nearest(tool_D, obstacle, shift)


def _offset_placement(tool_D, obstacle, anchor, rng):
    """Return ``obstacle`` at its anchor's offset from a nearby sample of the tool path."""
    spread = OFFSET_SPREAD['samples']
    samples = rng.integers(-spread, spread + 1)
    sideways = rng.uniform(-OFFSET_SPREAD['sideways'], OFFSET_SPREAD['sideways'])
    return scenarios.place_offset(tool_D, obstacle, anchor, samples, sideways)


def _lowest_end(scene):
    """Return the lowest tool height (m) a start or goal may have: the adaptation's margin."""
    from coadapt_ros.adaptation import AdaptationConfig
    return scene.table.surface_height + AdaptationConfig().table_margin


def _moved_configuration(kin, configuration, spread, rng):
    """Return a configuration whose tool point is moved horizontally, or None if IK fails."""
    shift = rng.uniform(-spread, spread, size=2)
    try:
        return scenarios.moved_configuration(kin, configuration, shift)
    except ValueError:
        return None


# --------------------------------------------------------------------------- metrics
def cosine(a, b):
    """Return the cosine of two vectors (0 if one is zero)."""
    norm = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / norm) if norm > 0 else 0.0


def weight_cosines(weights, truth, kinds):
    """Return cos(w, w*) over all weights and over the obstacle blocks only."""
    w, w_star = weights.vector(kinds), truth.vector(kinds)
    start = rewards.N_JOINTS + 1
    stop = start + rewards.OBSTACLE_FEATURES * len(kinds)
    return {'all': cosine(w, w_star), 'obstacle': cosine(w[start:stop], w_star[start:stop])}


def evaluate(pipeline, user, situations, weights_of, reference):
    """Score adaptations under learned weights on held-out situations.

    Parameters
    ----------
    pipeline : Pipeline
    user : SimulatedUser
    situations : list of Situation
    weights_of : callable
        Scene -> RewardWeights to adapt with.
    reference : list of dict
        Per situation ``{'optimal': y*, 'f_star': f*(y*)}`` (computed once).

    Returns
    -------
    dict
        ``success`` (share collision-free and in the user's manner), ``collision_free``,
        ``manner`` shares, ``regret`` (summed), per-situation ``details``, and the paths.
    """
    details, paths = [], []
    for situation, ref in zip(situations, reference):
        y = pipeline.adapt(situation, weights_of(situation.scene))
        free = pipeline.verified(y, situation)
        judgement = scenarios.judge_manner(pipeline.kin.fk(y), situation.scene,
                                           user.context(situation.scene))
        f_y = user.true_reward(y, situation.y_D, situation.var_D, situation.scene, pipeline.kin)
        details.append({'collision_free': free, 'manner': judgement.follows,
                        'around': judgement.around, 'above': judgement.above,
                        'regret': ref['f_star'] - f_y})
        paths.append(y)
    count = max(len(details), 1)
    return {
        'success': sum(d['collision_free'] and d['manner'] for d in details) / count,
        'collision_free': sum(d['collision_free'] for d in details) / count,
        'manner': sum(d['manner'] for d in details) / count,
        'around': sum(d['around'] for d in details) / count,
        'above': sum(d['above'] for d in details) / count,
        'regret': float(sum(d['regret'] for d in details)),
        'details': details,
        'trajectories': paths,
    }
