"""Situations of a scenario, shared by ``coadapt-demo``, ``coadapt-experiments`` and the tests.

A scenario (:data:`SCENARIOS`) names a shipped scene file (``config/scenarios``) and how a new
situation places its obstacles. From it:

* :func:`promp_imitation`: ``imitation(start, goal) -> (y_D, var_D)`` from a ProMP fitted to
  the shipped demonstrations, as imitation_node learns it;
* :func:`moved_configuration`: a start or goal whose tool point moved horizontally;
* :func:`place_nearest` and :func:`place_offset`: an obstacle moved with a new imitation's
  tool path (onto it, or beside it at the same offset);
* :func:`new_situation`: a whole new situation (ends moved, obstacles placed, checked);
* :func:`judge_manner`: how a tool path avoids the obstacles, against the user's wish.

Everything here is deterministic: random shifts are drawn by the caller and passed in.
"""

import dataclasses

import numpy as np

from coadapt_ros.synthetic import simulated_user


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One of the paper's scenarios.

    Attributes
    ----------
    file : str
        Scenario name for :func:`coadapt_ros.scene.load_scenario`.
    title : str
        Title of the demo's figures.
    short_title : str
        Title of the experiments' figures.
    placement : {'nearest', 'offset'}
        How a new situation places the obstacles (see :func:`new_situation`).
    """

    file: str
    title: str
    short_title: str
    placement: str


#: The paper's two scenarios: the bowl stands on the bottle's path, the duck beside the knife's.
SCENARIOS = {
    'leaking_bottle': Scenario('leaking_bottle_bowl', 'Leaking bottle past a bowl',
                               'Leaking bottle, bowl', 'nearest'),
    'knife': Scenario('knife_duck', 'Knife past a duck toy', 'Knife, duck toy', 'offset'),
}
#: Smallest gap (m) between a start or goal tool point and an obstacle's safety sphere, per
#: placement (the duck beside the path's low start is closer to it than the bowl).
END_CLEARANCE = {'nearest': 0.03, 'offset': 0.005}
PLACEMENTS = tuple(END_CLEARANCE)


@dataclasses.dataclass(frozen=True)
class Situation:
    """One context x_c: scene, start and goal, and the imitation conditioned on them.

    Attributes
    ----------
    scene : Scene
    start, goal : numpy.ndarray, shape (7,)
    y_D, var_D : numpy.ndarray, shape (T, 7)
        Imitation mean and variance.
    times : numpy.ndarray, shape (T,), optional
        Sample times (s) of the imitation, where known (from imitation_node).
    """

    scene: object
    start: np.ndarray
    goal: np.ndarray
    y_D: np.ndarray
    var_D: np.ndarray
    times: np.ndarray = None


def promp_imitation(n_steps=200, demonstrations_dir=None):
    """Return ``imitation(start, goal) -> (y_D, var_D)``, both (n_steps, 7).

    The ProMP is fitted to the demonstrations (the shipped ones unless ``demonstrations_dir``,
    a folder or file of recordings, is given) as imitation_node fits it (10 basis functions;
    trimming and regularisation chosen from the demonstrations) and conditioned on the start
    and goal with the same noise.
    """
    from coadapt_ros import demonstrations

    # learn_imitation's own default (paths=None) is the shipped demonstrations
    model = demonstrations.learn_imitation(demonstrations_dir, n_steps=n_steps)

    def imitation(start, goal):
        conditioned = model.condition(start, goal)
        return conditioned.mean(), conditioned.variance()
    return imitation


def moved_configuration(kin, configuration, shift):
    """Return a configuration whose tool point moved horizontally by ``shift`` (2,) m.

    IK from ``configuration`` with the tool pointing down.

    Raises
    ------
    ValueError
        If the inverse kinematics does not converge inside the joint limits.
    """
    target = kin.fk(np.asarray(configuration, dtype=float)) + np.r_[np.asarray(shift), 0.0]
    solution, converged = kin.inverse(target, configuration, tool_axis=(0.0, 0.0, -1.0))
    if not converged or not kin.within_limits(solution):
        raise ValueError(f'no configuration puts the tool at {np.round(target, 3).tolist()}')
    return solution


def nearest_sample(tool, point):
    """Return the index of the tool point (T, 3) horizontally nearest to ``point`` (>= 2,)."""
    return int(np.argmin(np.linalg.norm(np.asarray(tool)[:, :2] - np.asarray(point)[:2],
                                        axis=1)))


def path_anchor(tool, obstacle):
    """Return (sample, horizontal offset (2,)) of ``obstacle`` from its nearest tool point."""
    sample = nearest_sample(tool, obstacle.center)
    return sample, obstacle.center[:2] - tool[sample, :2]


def place_nearest(tool, obstacle, shift=(0.0, 0.0)):
    """Return ``obstacle`` on the tool path's point nearest to it, then moved by ``shift``.

    It keeps its height; ``shift`` (2,) m is horizontal.
    """
    nearest = tool[nearest_sample(tool, obstacle.center)]
    center = np.array([nearest[0] + shift[0], nearest[1] + shift[1], obstacle.center[2]])
    return dataclasses.replace(obstacle, center=center)


def place_offset(tool, obstacle, anchor, samples=0, sideways=0.0, shift=(0.0, 0.0)):
    """Return ``obstacle`` at its anchor's offset from a sample of the tool path.

    Parameters
    ----------
    tool : numpy.ndarray, shape (T, 3)
        The new imitation's tool path (m).
    obstacle : Obstacle
    anchor : (int, numpy.ndarray (2,))
        Sample and horizontal offset on the old path (:func:`path_anchor`).
    samples : int
        The obstacle moves this many samples along the new path (clipped to it).
    sideways : float
        The offset lengthens by this much (m; negative: towards the path).
    shift : (2,) float
        A further horizontal shift (m).

    Returns
    -------
    Obstacle
        At the same height; an obstacle beside the path stays beside it.
    """
    sample, offset = anchor
    moved = int(np.clip(sample + samples, 0, len(tool) - 1))
    length = np.linalg.norm(offset)
    direction = offset / length if length > 0 else np.array([1.0, 0.0])
    center = np.r_[tool[moved, :2] + offset + sideways * direction + np.asarray(shift),
                   obstacle.center[2]]
    return dataclasses.replace(obstacle, center=center)


def ends_clear(kin, scene, start, goal, placement):
    """Return whether the start and goal tool points keep :data:`END_CLEARANCE` from obstacles."""
    ends = kin.fk(np.array([start, goal]))
    return simulated_user.clearance(ends, scene) >= END_CLEARANCE[placement]


def check_placement(placement):
    """Return ``placement`` or raise ValueError naming the known ones."""
    if placement not in PLACEMENTS:
        raise ValueError(f'unknown placement {placement!r}; choose one of {PLACEMENTS}')
    return placement


def new_situation(kin, imitation, scene, start, goal, start_shift, goal_shift, obstacle_shift,
                  placement='nearest'):
    """Return (scene, start, goal) of a new situation: ends moved, obstacles with the new path.

    Each obstacle keeps its height and moves with the new imitation's tool path, then by
    ``obstacle_shift`` (2,) m horizontally. ``placement`` says how:

    * ``'nearest'``: onto the new path's point nearest (horizontally) to where it was, so the
      imitation meets it again (the bowl on the bottle's path);
    * ``'offset'``: at the same horizontal offset from the same sample of the new path as from
      the old imitation's sample nearest to it, so an obstacle beside the path stays beside it
      (the duck beside the knife's path).

    Raises
    ------
    ValueError
        If the placement is unknown, the inverse kinematics of an end fails or an obstacle
        comes too near the start or goal (:data:`END_CLEARANCE`).
    """
    check_placement(placement)
    old_tool = kin.fk(imitation(start, goal)[0])
    new_start = moved_configuration(kin, start, start_shift)
    new_goal = moved_configuration(kin, goal, goal_shift)
    tool = kin.fk(imitation(new_start, new_goal)[0])
    if placement == 'nearest':
        obstacles = [place_nearest(tool, o, obstacle_shift) for o in scene.obstacles]
    else:
        obstacles = [place_offset(tool, o, path_anchor(old_tool, o), shift=obstacle_shift)
                     for o in scene.obstacles]
    moved = scene.with_obstacles(obstacles)
    if not ends_clear(kin, moved, new_start, new_goal, placement):
        raise ValueError('the new situation puts an obstacle on its start or goal')
    return moved, new_start, new_goal


# --------------------------------------------------------------------------- manner
@dataclasses.dataclass(frozen=True)
class MannerJudgement:
    """How a tool path avoids a scene's obstacles, and what the user wanted.

    Attributes
    ----------
    wanted : str
        The user's manner (``'around'`` or ``'above'``).
    around, above : bool
        Whether the path goes around / above every obstacle the user cares about
        (:func:`coadapt_ros.synthetic.simulated_user.follows_manner`).
    clearance : float
        Smallest tool-point distance (m) to an obstacle's safety sphere (negative: inside).
    """

    wanted: str
    around: bool
    above: bool
    clearance: float

    @property
    def through_zone(self):
        """Return whether the tool passes through a safety sphere (beyond the tolerance)."""
        return self.clearance < -simulated_user.COLLISION_TOLERANCE

    @property
    def follows(self):
        """Return whether the path goes the wanted way (geometrically; zone not considered)."""
        return self.around if self.wanted == 'around' else self.above

    @property
    def follows_safely(self):
        """Return whether it goes the wanted way without passing through a safety sphere."""
        return self.follows and not self.through_zone

    @property
    def label(self):
        """Return ``'through the zone'``, ``'around'``, ``'above'`` or ``'neither'``."""
        if self.through_zone:  # through the safety zone: not a way of avoiding it
            return 'through the zone'
        return 'around' if self.around else 'above' if self.above else 'neither'


def judge_manner(tool, scene, context):
    """Return the :class:`MannerJudgement` of a tool path (T, 3) for a user's context."""
    kinds = context.obstacle_kinds
    return MannerJudgement(
        wanted=context.manner,
        around=simulated_user.follows_manner(tool, scene, 'around', kinds),
        above=simulated_user.follows_manner(tool, scene, 'above', kinds),
        clearance=simulated_user.clearance(tool, scene))
