"""Co-active rewards learning (paper Section IV-C, Algorithm 1) and the weight store.

After the robot ran an adapted trajectory ``y`` the user may give a better, possibly still
sub-optimal, trajectory ``ybar``. Algorithm 1 then moves the reward weights towards the
features of the feedback::

    w <- Proj_C( w + alpha_i * (phi(ybar) - phi(y)) ),      alpha_i = 1 / sqrt(i)

split into the ``w_D``, ``w_C`` and ``w_E`` parts as the paper writes it. ``phi`` is exactly
:func:`coadapt_ros.rewards.features`, the function the adaptation maximises (``f = w . phi``),
so learner and optimiser can never disagree on what a weight means. The projection onto the
box ``C`` is a clip (the Euclidean projection onto a box), done by ``RewardWeights.project``.

Iteration counting. The paper writes ``for i = 0 to T_l`` and ``alpha = 1/sqrt(i)``, which
divides by zero at the first feedback. Here feedback iterations are counted from 1: the first
feedback for a key uses ``alpha = 1``, the second ``1/sqrt(2)``, ...

Per-object preferences. Preferences belong to the object being manipulated (a leaking bottle
goes around bowls, a knife above a duck toy), so weights are stored per key: the obstacle
weights ``w_O`` per (manipulated kind, obstacle kind) and the rest (``w_D``, ``w_C``, ``w_B``,
``w_S``) per manipulated kind. Each key has its own iteration count and hence its own
``alpha`` schedule; a key that was never updated uses the paper's initial weights.

The checked update (``rule='checked'``, the default). A person's correction lies far from the
robot's trajectory (e ~ 1 rad^2, not the ~0.07 of a simulated user that draws it from the
reward model), and the paper's step ``alpha_i (phi(ybar) - phi(y))`` then slams weights to the
box and swings the next adaptation between manners: e rises after some updates. The checked
update never keeps weights whose adapted trajectory is further from the feedback than the
trajectory the robot ran. It is a validated pattern search (a compass / generalised pattern
search, each trial checked by re-adapting) whose first directions are the co-active ones:

1. The paper's step ``s = alpha_i (phi(ybar) - phi(y))``, its parts on the feature groups (the
   obstacle blocks; w_D; w_C; w_B and w_S) and ``'w_D shape'``, s's w_D part less its mean
   (it raises the imitation weights of the joints where the person kept closer to the
   imitation than on average and lowers the others: which joints may leave the imitation,
   not how much the imitation weighs against the other rewards).
2. Along each direction, from the best weights so far, the length 1 is tried; if the
   re-adapted trajectory comes closer to the feedback, further steps, each twice the last,
   are taken while it keeps improving (lengths 1, 3, 7, ...); otherwise the length is cut
   (x0.25) until it improves or gets below 5%. Every trial is
   projected onto C and re-adapted (with the adaptation the robot uses); a trial whose
   adaptation fails is rejected.
3. With ``compass=True`` (off by default, see below) the last ``COMPASS_RESERVE`` (2)
   adaptations of each update go to compass directions: one
   weight at a time moved by ``COMPASS_SHARE`` (a quarter) of its box width, the paper's
   sign first, then the other (length 1, then 0.25). The co-active directions alone do not
   span the weight space positively, so a search along them can stall where a better weight
   is one coordinate away (on human-like corrections the best weights found by a plain
   coordinate search raise w_D on some joints, against the paper's sign). The weight the
   compass starts from moves on by one with each feedback of the key (its iteration count,
   persisted in the store), so repeated feedback, as in the paper's protocol, tries every
   weight in turn: the directions accumulate across updates without extra state.
4. If no trial passes the obstacles the way the feedback does yet, the last
   ``MANNER_RESERVE`` (2) adaptations try the obstacle blocks again, from the best weights so
   far (whose other directions may have lowered e enough for the manner to fit under it).
5. The best trial is kept only if it is better than the robot's trajectory; otherwise the
   weights stay as they were (step 0). At most ``budget`` trials are spent (10 by default,
   about 3 s at T = 200), plus the moved-scene checks below.

The manner of the correction (``keep_manner``, on by default). Held-out situations showed why
the learned weights did not carry a person's manner to new situations: a search that only
asks "closer to the feedback?" keeps trials that lower e by fitting the person's posture and
timing while the manner is left to chance, and those weights then pass the object the other
way (or the adaptation fails) once the object stands elsewhere. What a person shows first is
how the tool passes the object, so the checked rule ranks trials first by that:

* The feedback's manner per obstacle, from its tool path and the scene alone
  (:func:`path_manners`: above, around or neither, the geometric tests of
  :mod:`coadapt_ros.simulated_user`; nothing hidden from the robot). A trial's rank is 0 if
  its trajectory passes every obstacle that way and the same weights still do (their
  adaptation succeeds, verified collision-free, and keeps the manner) in situations built
  from the training one alone: the obstacles moved sideways by ``jitter`` (a quarter) of
  ``d_k`` to either side (:func:`moved_scenes`: a preference about an object is not about one
  placement of it), and the start and goal moved by ``ends`` (4 cm) across the transfer in
  the four sign combinations, the obstacles keeping their offset from the new imitation's
  path (:func:`moved_ends`, the imitation conditioned on the new ends where the learner has
  ``imitation_model``); 1 if only where they stand, with the number of those situations that
  failed; 2 if not. Trials are compared by rank first, then by the failures, then by the
  criterion. A trial that cannot beat the best so far even with no failures is not checked,
  and its checks stop once it cannot (cost: the robot's own weights are checked once per
  update, each trial that could win up to six times more). The checks adapt without the
  whole-trajectory fallback (``check_fallback=False``): weights pass where the MPC itself
  adapts them, and a failing check costs one MPC run instead of an MPC run and a fallback
  that fails or takes seconds (bottle updates 2-2.5x faster, the same weights kept).
* The moved ends are what a w_D step must survive: the person's other arm posture dominates
  e, and a w_D step that fits it on the training scene can make the adaptation fail where the
  start or goal stand elsewhere (before these checks, with ``imitation='held'`` one bottle
  correction's ``'w_D shape'`` step, w_D then 4-43, took held-out success from 70% to 0%:
  every adaptation infeasible, which the sideways moves alone did not see).
* The step's upward deviation weight may not move against the manner (``manner_sign``): not
  up for an object the feedback passes around (its lift on the way is no wish to go over the
  object), not down for one it passes above.
* The deviation weights' step leaves out the part along the straight transfer (``across``):
  near the object, a deviation along the transfer is the person's lead or lag at that moment,
  not where they passed it (before, this part, a random timing sign per correction, turned
  the deviation weights from one correction to the next).
* Once the robot already passes the obstacles the feedback's way (``hold_manner``), the
  deviation weights may only lengthen along their current direction, not turn: a correction
  in the same manner carries no news about the manner, only posture and timing.
* The imitation weights w_D move only once the robot passes the obstacles the feedback's way
  (``imitation='held'``, the default; ``'never'`` leaves them, ``'always'`` as the paper):
  until then the correction's news is its manner, and a w_D step would fit the posture
  instead. Their trials are checked on the moved situations like every other.

What "better" means is the ``criterion``. None keeps a trial whose e is above the e of the
robot's trajectory (the next move is never further from the feedback in joint space), with
one exception: where the robot does not pass the obstacles the feedback's way, a trial that
does may be up to ``manner_slack`` (2%, the issue's bar) of the robot's e further (on a
human-like knife correction going above the duck as the person did cost 0.7% of e: "never
further" kept the robot going around, and held-out success after one correction was 0%):

* ``'both'`` (the default): the trial with the smallest ``d_tool / d_tool(y) + e / e(y)``,
  its tool-path distance to the feedback and its e, each relative to the robot's trajectory's
  (so a trial must gain in one more than it loses in the other, and neither unit rules).
* ``'tool'``: the trial whose tool path comes closest to the
  feedback's, :func:`tool_path_error` after time-aligning the feedback to the trial by the
  progress along each tool path (:func:`align_feedback`); the obstacle blocks are tried
  first (also for ``'both'``). A person's correction says where the tool should go. In joint
  space it also carries
  their other arm posture (an elbow swing that leaves the tool where it is, invisible to every
  reward feature) and their timing (rests, hesitations), and these dominate e: on a
  human-like knife correction e is 0.58 rad^2 for the robot going around the duck and 0.55 for
  going above it as the person did, so judging by e alone picks weights by posture and timing
  and the manner is left to chance. The tool-path distance of the same two trajectories is
  0.044 against 0.025 m^2. Ranking by the tool path alone, though, keeps no trial that only
  lowers e, and e stalls (e(10)/e(0) 0.92-0.99 on human-like corrections; 0.75-0.84 with
  ``'both'`` and the compass, see the README).
* ``'error'``: the trial with the lowest e (all directions in :attr:`CoactiveLearner.DIRECTIONS`
  order).

A trial along the co-active directions is ``w + sum_g c_g s_g`` with ``c_g >= 0`` before the
projection, so it moves each weight in the sign of its feature difference, as the paper's
update does; only how far to go along it (and along which groups) is measured on the robot's
own next move instead of assumed. The compass trials (``compass=True`` turns them on) may
move one weight against that sign, and are kept only when the robot's next move comes closer
to the correction. They are off by default: on held-out situations, the compass steps that
were kept were mostly one imitation weight set near the floor of C (w_D[e0] 26 -> 1 on one
knife correction), which lowered e on the training scene by fitting the person's posture and
broke the manner elsewhere (held-out success 100% -> 40% for that update, see the README).
The iteration counts and ``alpha_i`` stay the paper's, so later feedback still starts from
shorter steps.

The optional ``rule='normalized'`` (off by default; ``'paper'`` reproduces the paper) is for
features of very different scales. The features are sums over the T samples of terms in rad^2,
m and m^2, so the size of one paper step depends on the units and on the sampling rate (the
same movement recorded at 5x the rate gives 5x the step), and one step can slam weights to the
box. The normalised rule measures each feature difference in units of its own largest allowed
step ``s_j = eta * (u_j - l_j)`` (a fraction of weight j's box width) and saturates it softly::

    dw_j = alpha * s_j * tanh((phi_j(ybar) - phi_j(y)) / s_j)

For differences small against ``s_j`` this is the paper's step (tanh x ~ x); large ones are
capped at ``alpha * s_j``, so no single feedback moves a weight by more than ``eta`` of its box
whatever the feature's scale. Each weight still moves in the sign of its feature difference, so
``dw . (phi(ybar) - phi(y)) >= 0``: before the projection, the updated weights rank the feedback
higher than the robot's trajectory by at least as much as before (the co-active direction).
"""

from collections import OrderedDict
import dataclasses
import datetime
import hashlib
import json
import math
import os
from pathlib import Path
import pickle
import unicodedata

import numpy as np
import yaml

from coadapt_ros import rewards
from coadapt_ros.fileio import atomic_write_bytes, fsync_dir
from coadapt_ros.jsonable import to_plain
from coadapt_ros.resampling import interpolate
from coadapt_ros.validation import finite_float

LEARNING_RULES = ('checked', 'paper', 'normalized')
#: How the checked rule ranks its trials (see the module docstring).
CRITERIA = ('both', 'tool', 'error')
#: Length of a compass direction of the checked rule: this share of the weight's box width.
COMPASS_SHARE = 0.25
#: How far the checked rule moves each obstacle sideways, as a share of its d_k, to check that
#: a trial's manner is the object's and not one placement's (:func:`moved_scenes`).
JITTER = 0.25
#: How far (m) the checked rule moves the start and goal tool points horizontally, across the
#: straight transfer, to check that a trial's manner and adaptation hold where the ends stand
#: elsewhere (:func:`moved_ends`); the held-out situations move them by up to 5 cm per axis.
END_SHIFT = 0.04
#: How much further (a share of the robot's e) a checked trial may take the next move from the
#: feedback when it takes on the feedback's manner and the robot's trajectory does not (the
#: issue's bar: no update raises e by more than 2% of e(0)).
MANNER_SLACK = 0.02
#: Re-adaptations a checked learner remembers (:class:`AdaptationMemo`): ~11 KB each at
#: T = 200, so a few MB; an update spends up to ~70, the paper's protocol repeats them.
MEMO_SIZE = 256
#: Closest (m) a moved start or goal tool point may come to an obstacle's safety sphere.
END_CLEARANCE = 0.005
#: When the checked rule may move the imitation weights w_D: 'always', 'held' (only once the
#: robot passes the obstacles the way the feedback does) or 'never'.
IMITATION_STEPS = ('always', 'held', 'never')
#: Names of the components of ``RewardWeights.vector`` for the reports (w_D per joint).
JOINT_NAMES = ('s0', 's1', 'e0', 'e1', 'w0', 'w1', 'w2')
OBSTACLE_NAMES = ('distance', 'dev_x', 'dev_y', 'dev_z')
#: Weight of the joint-space path length in :func:`tool_progress` (keeps the progress strictly
#: increasing where the arm moves but the tool does not, e.g. a posture change at rest).
PROGRESS_JOINT_SHARE = 1e-3
#: Feedback within this many rad of the adapted trajectory at every sample is that trajectory
#: sent back (a person's recording differs by its sensor noise, ~1e-3 rad): refused.
SAME_AS_ADAPTED = 1e-6
#: Rules whose step is a plain formula (no re-adaptation): what :func:`coactive_step` does.
STEP_RULES = ('paper', 'normalized')
STORE_FORMAT = 'coadapt_ros/reward_weights'
STORE_VERSION = 1
_BASE_FIELDS = ('w_D', 'w_C', 'w_B', 'w_S')
_BOX_TOLERANCE = 1e-9
#: Longest manipulated-object or obstacle kind name (characters) the store accepts as a key.
MAX_NAME_LENGTH = 64
#: Most manipulated-object kinds one store holds (each has its own weights).
MAX_OBJECTS = 100
#: Most obstacle kinds per manipulated object.
MAX_OBSTACLE_KINDS = 100


#: What :func:`check_context_name` calls a character that ``str.isprintable`` refuses, by its
#: Unicode category (Z: any separator other than the plain space, e.g. a no-break space).
_UNPRINTABLE = {'Cc': 'a control character', 'Cf': 'a format character',
                'Z': 'a space or separator other than a plain space'}


def check_context_name(name, what='context'):
    """Return ``name`` if it can be a weight-store key (a ``task/context`` or obstacle kind).

    Parameters
    ----------
    name : str
    what : str
        What the name is, for the error message.

    Raises
    ------
    ValueError
        If it is not a non-empty printable string of at most :data:`MAX_NAME_LENGTH`
        characters.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f'{what} must be a non-empty string')
    if len(name) > MAX_NAME_LENGTH:
        raise ValueError(f'{what} is {len(name)} characters long; at most {MAX_NAME_LENGTH} '
                         f'are accepted (it starts {name[:20]!r})')
    if not name.isprintable():
        index, char = next((i, c) for i, c in enumerate(name) if not c.isprintable())
        category = unicodedata.category(char)
        sort = _UNPRINTABLE.get(category[0] if category[0] == 'Z' else category,
                                'a non-printable character')
        label = unicodedata.name(char, '')
        raise ValueError(f'{what} {name[:20]!r} contains {sort}, U+{ord(char):04X}'
                         f'{" " + label if label else ""}, at position {index}: only printable '
                         'characters (and plain spaces) are accepted')
    return name


# --------------------------------------------------------------------------- arithmetic
def learning_rate(iteration):
    """Return the paper's learning rate ``alpha_i = 1 / sqrt(i)``, iterations counted from 1.

    Parameters
    ----------
    iteration : int
        Feedback iteration of one key, 1 for its first feedback (the paper's ``i = 0`` would
        divide by zero).

    Returns
    -------
    float
        The learning rate.
    """
    if not _is_count(iteration) or iteration < 1:
        raise ValueError(f'feedback iterations are counted from 1, got {iteration!r}')
    return 1.0 / math.sqrt(int(iteration))


def learning_error(feedback, adapted):
    """Return the paper's learning error ``e = (1/T) sum_t ||ybar(t) - y(t)||^2``.

    Parameters
    ----------
    feedback : array_like, shape (T, d)
        The user's trajectory ``ybar`` (already resampled to the adapted trajectory's T).
    adapted : array_like, shape (T, d)
        The robot's adapted trajectory ``y``.

    Returns
    -------
    float
        Mean over the T time steps of the squared joint-space distance (rad^2).
    """
    ybar = _trajectory(feedback, 'feedback')
    y = _trajectory(adapted, 'adapted trajectory')
    if ybar.shape != y.shape:
        raise ValueError(f'feedback has shape {ybar.shape} but the adapted trajectory has '
                         f'{y.shape}; resample the feedback first (resample_trajectory)')
    return float(np.mean(np.sum((ybar - y) ** 2, axis=1)))


def resample_trajectory(trajectory, n_steps, times=None):
    """Resample a trajectory of any length or timing to ``n_steps`` evenly spaced phases.

    Parameters
    ----------
    trajectory : array_like, shape (N, d)
        Samples, N >= 2.
    n_steps : int
        Number of output samples T >= 2.
    times : array_like, shape (N,), optional
        Strictly increasing sample times (any unit and origin); evenly spaced if omitted.
        The movement is mapped onto the phase [0, 1] so that its duration does not matter.

    Returns
    -------
    numpy.ndarray, shape (n_steps, d)
        Piecewise-linear interpolation at phases ``linspace(0, 1, n_steps)``.
    """
    samples = _trajectory(trajectory, 'feedback')
    if not _is_count(n_steps) or n_steps < 2:
        raise ValueError(f'n_steps must be an integer >= 2, got {n_steps!r}')
    phase = _phase(times, len(samples))
    target = np.linspace(0.0, 1.0, int(n_steps))
    return interpolate(target, phase, samples)


def check_endpoints(feedback, adapted, tolerance=0.05):
    """Reject feedback that does not start at the adapted start or end at its goal.

    Parameters
    ----------
    feedback : array_like, shape (N, d)
        The user's trajectory (any length).
    adapted : array_like, shape (T, d)
        The robot's adapted trajectory.
    tolerance : float
        Largest joint difference (rad, max over joints) accepted at either end.

    Raises
    ------
    ValueError
        If the joint counts differ or an end is further than ``tolerance`` away.
    """
    ybar = _trajectory(feedback, 'feedback')
    y = _trajectory(adapted, 'adapted trajectory')
    if ybar.shape[1] != y.shape[1]:
        raise ValueError(f'feedback has {ybar.shape[1]} joints, the adapted trajectory '
                         f'{y.shape[1]}')
    if finite_float(tolerance, 'endpoint tolerance') < 0:
        raise ValueError(f'endpoint tolerance must be a finite number >= 0, got {tolerance!r}')
    for name, index in (('start', 0), ('goal', -1)):
        gap = np.abs(ybar[index] - y[index])
        if gap.max() > tolerance:
            joint = int(np.argmax(gap))
            raise ValueError(
                f'feedback rejected: it does not {"start at" if index == 0 else "end at"} the '
                f'adapted trajectory\'s {name} (joint {joint} differs by {gap[joint]:.4f} rad, '
                f'tolerance {tolerance:g} rad); record the feedback from the robot\'s '
                f'{name} configuration')


def prepare_feedback(feedback, adapted, times=None, tolerance=0.05):
    """Validate a feedback trajectory against the adapted one and resample it to its T.

    Parameters
    ----------
    feedback : array_like, shape (N, d)
        The user's trajectory, any length and timing.
    adapted : array_like, shape (T, d)
        The robot's adapted trajectory.
    times : array_like, shape (N,), optional
        Sample times of the feedback (see :func:`resample_trajectory`).
    tolerance : float
        Endpoint tolerance (rad), see :func:`check_endpoints`.

    Returns
    -------
    numpy.ndarray, shape (T, d)
        The feedback on the adapted trajectory's time grid.

    Raises
    ------
    ValueError
        If an end is off (:func:`check_endpoints`), or if the feedback is the adapted
        trajectory itself (within :data:`SAME_AS_ADAPTED` rad at every sample): no better
        trajectory, nothing to learn (the update would only use up a learning rate).
    """
    check_endpoints(feedback, adapted, tolerance)
    ybar = resample_trajectory(feedback, len(adapted), times)
    largest = float(np.abs(ybar - np.asarray(adapted, dtype=float)).max())
    if largest <= SAME_AS_ADAPTED:
        raise ValueError(f'feedback rejected: it is the adapted trajectory itself (largest '
                         f'difference {largest:.2g} rad), so there is nothing to learn from it; '
                         'send a corrected trajectory')
    return ybar


def tool_progress(trajectory, kin, joint_share=PROGRESS_JOINT_SHARE):
    """Return the progress along a trajectory's tool path, from 0 at its start to 1 at its end.

    Parameters
    ----------
    trajectory : array_like, shape (N, 7)
        Joint angles (rad).
    kin : ArmKinematics
        Provides ``fk`` (tool point, m).
    joint_share : float
        Share of the progress measured along the joint-space path instead (>= 0), so that the
        progress grows where only the arm's posture changes.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Non-decreasing; constant only where the trajectory stands still.
    """
    q = _trajectory(trajectory, 'trajectory')
    if not callable(getattr(kin, 'fk', None)):
        raise ValueError(f'kin must be an ArmKinematics, got {type(kin).__name__}')
    if not np.isfinite(joint_share) or joint_share < 0:
        raise ValueError(f'joint_share must be a finite number >= 0, got {joint_share!r}')
    lengths = []
    for points in (np.asarray(kin.fk(q)), q):
        step = np.linalg.norm(np.diff(points, axis=0), axis=1)
        lengths.append(np.r_[0.0, np.cumsum(step)])
    tool, joints = lengths
    if joints[-1] <= 0.0:
        raise ValueError('the trajectory never moves: it has no progress to align by')
    tool = tool / tool[-1] if tool[-1] > 0.0 else np.zeros_like(tool)
    progress = tool + joint_share * joints / joints[-1]
    return progress / progress[-1]


def align_feedback(feedback, reference, kin):
    """Return ``feedback`` retimed so that its tool is as far along its path as the reference's.

    A person's timing (rests, hesitations, an uneven speed) carries no preference; what their
    correction says is where the tool goes. Sample t of the result is the feedback at the
    point of its own tool path (by :func:`tool_progress`) that the reference's tool has reached
    at its sample t. The feedback's first and last samples are kept.

    Parameters
    ----------
    feedback : array_like, shape (N, 7)
        The user's trajectory, any length.
    reference : array_like, shape (T, 7)
        The trajectory whose timing is taken (e.g. the robot's adapted trajectory).
    kin : ArmKinematics

    Returns
    -------
    numpy.ndarray, shape (T, 7)
    """
    ybar = _trajectory(feedback, 'feedback')
    y = _trajectory(reference, 'reference trajectory')
    if ybar.shape[1] != y.shape[1]:
        raise ValueError(f'feedback has {ybar.shape[1]} joints, the reference {y.shape[1]}')
    own, target = tool_progress(ybar, kin), tool_progress(y, kin)
    return interpolate(target, own, ybar)


def tool_path_error(feedback, adapted, kin):
    """Return the mean squared tool distance (m^2) of two paths, the feedback time-aligned.

    Parameters
    ----------
    feedback : array_like, shape (N, 7)
        The user's trajectory.
    adapted : array_like, shape (T, 7)
        The robot's trajectory; the feedback is aligned to it (:func:`align_feedback`).
    kin : ArmKinematics

    Returns
    -------
    float
        ``(1/T) sum_t ||E(ybar_aligned(t)) - E(y(t))||^2``.
    """
    y = _trajectory(adapted, 'adapted trajectory')
    aligned = align_feedback(feedback, y, kin)
    gap = np.asarray(kin.fk(aligned)) - np.asarray(kin.fk(y))
    return float(np.mean(np.sum(gap ** 2, axis=1)))


def path_manners(tool_path, scene):
    """Return how a tool path passes each obstacle of a scene: above, around or neither.

    Parameters
    ----------
    tool_path : array_like, shape (T, 3)
        Tool points (m).
    scene : Scene

    Returns
    -------
    tuple of str or None
        Per obstacle of ``scene.obstacles``: ``'above'`` (over the object's top,
        :func:`coadapt_ros.simulated_user.goes_above`), ``'around'`` (never over its footprint,
        :func:`coadapt_ros.simulated_user.goes_around`) or None (neither: it grazes the
        footprint's rim).
    """
    from coadapt_ros import simulated_user  # late: only the checked rule judges paths
    out = []
    for obstacle in scene.obstacles:
        if simulated_user.goes_above(tool_path, obstacle):
            out.append('above')
        elif simulated_user.goes_around(tool_path, obstacle):
            out.append('around')
        else:
            out.append(None)
    return tuple(out)


def moved_scenes(scene, tool_path, manners, share=JITTER):
    """Return the scene twice with its obstacles moved sideways, to check a manner on.

    Each obstacle with a manner (not None in ``manners``) moves horizontally by ``share`` of
    its ``d_k``, perpendicular to the straight transfer from the path's first to its last tool
    point: once to one side, once to the other (the side on which passing is cheaper is what
    such a move changes).

    Parameters
    ----------
    scene : Scene
    tool_path : array_like, shape (T, 3)
        Tool points (m) of the trajectory whose transfer is used.
    manners : sequence of str or None
        Per obstacle of ``scene.obstacles`` (:func:`path_manners`).
    share : float
        Move as a share of each obstacle's ``d_k``.

    Returns
    -------
    tuple of Scene
        Two scenes (none if no obstacle has a manner or the transfer is vertical).
    """
    path = np.asarray(tool_path, dtype=float)
    along = path[-1, :2] - path[0, :2]
    if np.linalg.norm(along) < 1e-9 or not any(m is not None for m in manners):
        return ()
    side = np.array([-along[1], along[0], 0.0]) / np.linalg.norm(along)
    out = []
    for sign in (1.0, -1.0):
        obstacles = [dataclasses.replace(o, center=o.center + sign * share * o.radius * side)
                     if manner is not None else o
                     for o, manner in zip(scene.obstacles, manners)]
        out.append(scene.with_obstacles(obstacles))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Variation:
    """A situation built from the training one alone, to check a trial's weights on.

    Attributes
    ----------
    scene : Scene
        The scene with its obstacles moved.
    y_D, var_D : numpy.ndarray, shape (T, 7)
        The imitation (and its variance) of that situation's start and goal.
    label : str
        What was moved (for the reports).
    """

    scene: object
    y_D: object
    var_D: object
    label: str


def moved_ends(y_D, var_D, scene, kin, shift=END_SHIFT, imitation=None):
    """Return the training situation with its start and goal moved, the obstacles with them.

    The start's and the goal's tool points move horizontally by ``shift`` across the straight
    transfer (inverse kinematics from the old ends, the tool pointing down, as
    :func:`coadapt_ros.experiments.held_out_situations` moves them), in the four sign
    combinations: both to one side, both to the other (the task elsewhere on the table) and
    one to each side (the transfer turned). Each obstacle keeps its height and its horizontal
    offset from the same sample of the new imitation's tool path as from the old one's
    nearest sample (:func:`coadapt_ros.scenarios.place_offset`): the same task, elsewhere.
    Nothing of a held-out set is used.

    Parameters
    ----------
    y_D, var_D : array_like, shape (T, 7)
        The training situation's imitation and variance.
    scene : Scene
    kin : ArmKinematics
    shift : float
        How far (m) each end's tool point moves (> 0).
    imitation : callable, optional
        ``imitation(start, goal) -> (y_D, var_D)`` of the robot (e.g. the ProMP conditioned
        on the new ends), each (T, 7). Without it the new imitation is the old one plus the
        ends' joint changes blended linearly over the phase (the start's at the start, the
        goal's at the goal), with the old variance.

    Returns
    -------
    list of Variation
        Up to four; ends whose inverse kinematics fails or whose tool point comes within
        :data:`END_CLEARANCE` of a safety sphere are left out.
    """
    from coadapt_ros import scenarios, simulated_user  # late: only the checked rule uses them
    mean = _trajectory(y_D, 'y_D')
    variance = _trajectory(var_D, 'var_D')
    if not np.isfinite(shift) or shift <= 0:
        raise ValueError(f'the ends\' shift must be a finite number > 0 (m), got {shift!r}')
    tool = np.asarray(kin.fk(mean), dtype=float)
    along = tool[-1, :2] - tool[0, :2]
    if np.linalg.norm(along) < 1e-9:
        return []
    side = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    phase = np.linspace(0.0, 1.0, len(mean))[:, None]
    out = []
    for first, last in ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0)):
        try:
            start = scenarios.moved_configuration(kin, mean[0], first * shift * side)
            goal = scenarios.moved_configuration(kin, mean[-1], last * shift * side)
        except ValueError:
            continue  # no configuration puts the tool there
        if imitation is None:
            new_mean = mean + (1.0 - phase) * (start - mean[0]) + phase * (goal - mean[-1])
            new_variance = variance
        else:
            new_mean, new_variance = (np.array(a, dtype=float) for a in imitation(start, goal))
            if new_mean.shape != mean.shape or new_variance.shape != mean.shape:
                raise ValueError(f'the imitation gave shapes {new_mean.shape} and '
                                 f'{new_variance.shape} for moved ends; y_D has {mean.shape}')
        new_tool = np.asarray(kin.fk(new_mean), dtype=float)
        obstacles = [scenarios.place_offset(new_tool, o, scenarios.path_anchor(tool, o))
                     for o in scene.obstacles]
        moved = scene.with_obstacles(obstacles)
        if simulated_user.clearance(new_tool[[0, -1]], moved) < END_CLEARANCE:
            continue  # an obstacle on the start or goal makes no task
        out.append(Variation(moved, new_mean, new_variance,
                             f'ends {"+" if first > 0 else "-"}{"+" if last > 0 else "-"}'))
    return out


def coactive_step(weights, phi_feedback, phi_adapted, base_alpha, obstacle_alpha,
                  rule='paper', eta=0.25):
    """Return the weights after one Algorithm 1 step, before the projection onto C.

    Parameters
    ----------
    weights : RewardWeights
        Current weights ``w``.
    phi_feedback, phi_adapted : RewardWeights
        Features ``phi(ybar)`` and ``phi(y)`` (same obstacle kinds as ``weights``).
    base_alpha : float
        Learning rate of ``w_D``, ``w_C``, ``w_B`` and ``w_S`` (the manipulated object's key).
    obstacle_alpha : dict
        Obstacle kind -> learning rate of that kind's ``w_O``.
    rule : {'paper', 'normalized'}
        The paper's step, or the per-feature normalised step of the module docstring.
    eta : float
        Largest step of the normalised rule, as a fraction of each weight's box width.

    Returns
    -------
    RewardWeights
        ``w + alpha * step`` per part (not yet projected; may lie outside C).
    """
    if rule not in STEP_RULES:
        raise ValueError(f'unknown learning rule {rule!r}; choose one of {STEP_RULES}')
    kinds = _kinds_of(weights)
    if _kinds_of(phi_feedback) != kinds or _kinds_of(phi_adapted) != kinds:
        raise ValueError(f'features and weights name different obstacle kinds: weights '
                         f'{kinds}, features {_kinds_of(phi_feedback)} and '
                         f'{_kinds_of(phi_adapted)}')
    if set(obstacle_alpha) != set(kinds):
        raise ValueError(f'need one learning rate per obstacle kind {kinds}, got '
                         f'{sorted(obstacle_alpha)}')
    w = weights.vector(kinds)
    good = phi_feedback.vector(kinds)
    bad = phi_adapted.vector(kinds)
    alpha = _alpha_vector(weights, kinds, base_alpha, obstacle_alpha)
    step = good - bad
    if rule == 'normalized':
        width = weights.upper_bounds(kinds) - weights.lower_bounds(kinds)
        scale = eta * width
        step = scale * np.tanh(step / scale)
    return type(weights).from_vector(w + alpha * step, kinds)


def component_names(kinds):
    """Return the names of the components of ``RewardWeights.vector(kinds)``.

    Parameters
    ----------
    kinds : sequence of str
        Obstacle kinds, in the vector's order.

    Returns
    -------
    list of str
        ``w_D[s0]`` ... ``w_D[w2]``, ``w_C``, ``w_O[kind].distance`` ... ``.dev_z`` per kind,
        ``w_B``, ``w_S``.
    """
    names = [f'w_D[{joint}]' for joint in JOINT_NAMES] + ['w_C']
    names += [f'w_O[{kind}].{part}' for kind in kinds for part in OBSTACLE_NAMES]
    return names + ['w_B', 'w_S']


def _alpha_vector(weights, kinds, base_alpha, obstacle_alpha):
    """Return the per-component learning rate laid out like ``weights.vector(kinds)``."""
    marker = _layout(weights, kinds)
    alpha = np.full(marker.shape, float(base_alpha))
    for index, kind in enumerate(kinds):
        alpha[marker == index + 1] = float(obstacle_alpha[kind])
    return alpha


def _layout(weights, kinds):
    """Return, per component of ``vector(kinds)``, 0 (base weight) or 1 + obstacle index."""
    zero = weights.from_vector(np.zeros_like(weights.vector(kinds)), kinds)
    marks = {kind: np.full(rewards.OBSTACLE_FEATURES, index + 1.0)
             for index, kind in enumerate(kinds)}
    tagged = dataclasses.replace(zero, obstacle=marks)
    return np.rint(tagged.vector(kinds)).astype(int)


def _kinds_of(weights):
    """Return the sorted obstacle kinds a RewardWeights holds."""
    return tuple(sorted(weights.obstacle))


def _trajectory(values, name):
    """Return ``values`` as a finite float (N, d) array with N >= 2, or raise ValueError."""
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} is not a numeric array: {error}') from None
    if array.ndim != 2 or array.shape[0] < 2 or array.shape[1] < 1:
        raise ValueError(f'{name} must have shape (N >= 2, d), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} contains NaN or infinite values')
    return array


def _phase(times, n_samples):
    """Return sample phases in [0, 1] from optional sample times."""
    if times is None:
        return np.linspace(0.0, 1.0, n_samples)
    stamps = np.array(times, dtype=float).reshape(-1)
    if stamps.shape != (n_samples,):
        raise ValueError(f'feedback has {n_samples} samples but {stamps.size} times')
    if not np.all(np.isfinite(stamps)) or np.any(np.diff(stamps) <= 0):
        raise ValueError('feedback times must be finite and strictly increasing')
    return (stamps - stamps[0]) / (stamps[-1] - stamps[0])


# --------------------------------------------------------------------------- the learner
@dataclasses.dataclass(frozen=True)
class UpdateReport:
    """What one co-active update did (JSON-able through :meth:`to_dict`).

    Attributes
    ----------
    manipulated : str
        Kind of the manipulated object (key of the base weights).
    obstacle_kinds : tuple of str
        Obstacle kinds of the scene (keys of the obstacle weights that were updated).
    iteration : dict
        Feedback iteration used per key, counted from 1: ``{'base': i, 'obstacles': {kind:
        i}}`` (``'base'``: w_D, w_C, w_B, w_S of the manipulated object).
    alpha : dict
        Learning rate ``1/sqrt(iteration)`` per key, laid out like ``iteration``.
    feature_difference : RewardWeights
        ``phi(ybar) - phi(y)`` in the weights' layout.
    error : float
        Learning error ``(1/T) sum ||ybar - y||^2`` of this feedback (rad^2).
    old_weights, new_weights : RewardWeights
        Weights before and after (projected onto C).
    clipped : int
        Number of weight components the projection onto C changed.
    rule : str
        Learning rule used.
    error_after : float or None
        e of the feedback against the trajectory adapted under ``new_weights`` (the robot's
        next move; rad^2); None for the plain rules, which do not re-adapt.
    step : dict
        The accepted step: one length per co-active direction ``{'all': c, 'obstacles': c,
        'w_D': c, 'w_D shape': c, 'w_C': c, 'w_B, w_S': c}`` in units of the paper's step
        ``alpha (phi(ybar) - phi(y))`` (or its centred w_D part), plus one per compass
        direction that was kept (e.g. ``'w_D[e1]+'``, in units of ``COMPASS_SHARE`` of the
        weight's box width); the kept weights are ``Proj_C(w + sum c_g d_g)``. All 0 when the
        check kept the old weights. The plain rules report ``{'all': 1.0}``.
    accepted : bool
        Whether the weights changed (False: no trial came closer to the feedback).
    adaptations : int
        Adaptations the update ran (0 for the plain rules).
    reused : int
        Trials and checks answered by the learner's memo of earlier adaptations of the same
        inputs instead of adapting again (:class:`AdaptationMemo`); ``adaptations + reused``
        is the number of trials and checks.
    trials : tuple of dict
        Every trial of the checked update: ``direction``, ``length``, ``error`` (None when its
        adaptation failed), ``tool_error`` (criterion ``'tool'``; None when not computed) and
        the adaptation ``status``.
    criterion : str or None
        How the checked rule ranked its trials (``'tool'`` or ``'error'``); None for the plain
        rules.
    tool_error, tool_error_after : float or None
        :func:`tool_path_error` (m^2) of the feedback against the robot's trajectory and
        against the kept weights' adaptation (criterion ``'tool'``; None otherwise).
    manner : dict or None
        The checked rule's manner check: ``feedback`` (per obstacle, how the feedback passes
        it: ``'above'``, ``'around'`` or None, :func:`path_manners`), ``before`` and ``after``
        (the manner rank of the robot's trajectory and of the kept weights: 0 the feedback's
        manner, also in the moved situations; 1 only where they stand; 2 not), ``checks``
        (adaptations spent on moved situations, included in ``adaptations``), ``situations``
        (the moved situations' labels: obstacles moved sideways, ends moved) and
        ``failed_before`` / ``failed_after`` (how many of them the robot's / the kept weights
        failed: adaptation failed or other manner); None for the plain rules or when the
        feedback passes no obstacle in a manner. Each trial has ``manner_rank`` and
        ``moved_failures`` (None where its e ruled it out; a lower bound where its checks
        stopped early).
    """

    manipulated: str
    obstacle_kinds: tuple
    iteration: dict
    alpha: dict
    feature_difference: object
    error: float
    old_weights: object
    new_weights: object
    clipped: int
    rule: str
    error_after: object = None
    step: dict = dataclasses.field(default_factory=lambda: {'all': 1.0})
    accepted: bool = True
    adaptations: int = 0
    reused: int = 0
    trials: tuple = ()
    criterion: object = None
    tool_error: object = None
    tool_error_after: object = None
    manner: object = None

    @property
    def error_before(self):
        """Return e of the feedback against the trajectory the robot ran (= ``error``)."""
        return self.error

    def to_dict(self):
        """Return the report as plain JSON-able types."""
        return {
            'manipulated': self.manipulated,
            'obstacle_kinds': list(self.obstacle_kinds),
            'iteration': to_plain(self.iteration),
            'alpha': to_plain(self.alpha),
            'feature_difference': self.feature_difference.to_dict(),
            'error': self.error,
            'old_weights': self.old_weights.to_dict(),
            'new_weights': self.new_weights.to_dict(),
            'clipped': self.clipped,
            'rule': self.rule,
            'error_before': self.error,
            'error_after': self.error_after,
            'step': to_plain(self.step),
            'accepted': self.accepted,
            'adaptations': self.adaptations,
            'reused': self.reused,
            'trials': to_plain(list(self.trials)),
            'criterion': self.criterion,
            'tool_error': self.tool_error,
            'tool_error_after': self.tool_error_after,
            'manner': to_plain(self.manner),
        }


class CoactiveLearner:
    """Algorithm 1 of the paper on top of a :class:`WeightStore`, checked by default.

    Parameters
    ----------
    store : WeightStore
        Where the weights, their iteration counts and the history live.
    rule : {'checked', 'paper', 'normalized'}
        ``'checked'`` (default): the paper's co-active directions, each trial re-adapted and
        kept only if it brings the robot's next move closer to the feedback (by
        ``criterion``) and never further from it in e (module docstring). ``'paper'``: the
        paper's update as printed; ``'normalized'``: the per-feature normalised step.
    endpoint_tolerance : float
        Feedback whose first or last configuration is further than this (rad, max over joints)
        from the adapted trajectory's is rejected.
    eta : float
        Largest step of the normalised rule as a fraction of the box width (in (0, 1]).
    adapter : callable, optional
        ``adapter(y_D, var_D, scene, weights, kin, config)`` returning an AdaptationResult (its
        ``success``, ``status``, ``trajectory`` and ``total_time`` are used) or a (T, 7)
        trajectory; the checked rule's re-adaptation. :func:`coadapt_ros.adaptation.adapt` by
        default. Its answers are remembered (``memo``).
    config : AdaptationConfig, optional
        Settings of the re-adaptation (the robot's adaptation settings: use the same ones);
        ``update(..., adapt_config=)`` overrides it for one call.
    budget : int
        Most trials (adaptations) one checked update may spend (>= 1); the moved-scene checks
        come on top (at most two per trial).
    criterion : {'both', 'tool', 'error'}
        How the checked rule ranks trials whose e is not above the robot's (module
        docstring): by the tool-path distance to the time-aligned feedback and e, each
        relative to the robot's (default), by the tool-path distance alone, or by e.
    compass : bool
        Whether the checked rule spends the last ``COMPASS_RESERVE`` adaptations of each
        update on compass directions (one weight moved at a time; module docstring). Off by
        default.
    keep_manner : bool
        Whether the checked rule ranks trials first by whether they pass the obstacles the way
        the feedback does (:func:`path_manners`), also with the obstacles moved.
    jitter : float
        Sideways move of the obstacles for that check, as a share of ``d_k`` (0: no moved
        scenes), in [0, 1].
    manner_sign : bool
        Whether the upward deviation weight may not move against the feedback's manner.
    hold_manner : bool
        Whether, once the robot passes the obstacles the feedback's way, the deviation weights
        may only lengthen along their direction.
    across : bool
        Whether the deviation weights' step leaves out its part along the transfer.
    imitation : {'held', 'never', 'always'}
        When the checked rule may move w_D: once the robot passes the obstacles the
        feedback's way (default; its trials are checked on the moved situations like every
        other), never, or always.
    manner_slack : float
        A trial that passes the obstacles the way the feedback does, where the robot's
        trajectory does not, may be this share of the robot's e further from the feedback
        (>= 0; 0: never further); every other trial is never further.
    ends : float
        How far (m) the checked rule moves the start and goal for its moved-end checks
        (:func:`moved_ends`; 0: none).
    imitation_model : callable, optional
        ``imitation_model(start, goal) -> (y_D, var_D)``, the robot's imitation, for the
        moved-end checks; without it they blend the ends' joint changes into ``y_D``.
    check_fallback : bool
        Whether the adaptations of the moved-situation checks may use the whole-trajectory
        fallback (``AdaptationConfig.whole_fallback``). Off by default: weights pass a check
        where the receding-horizon MPC itself adapts them (a check the MPC fails counts as
        failed), so a failing check costs one MPC run, not an MPC run and a fallback (the
        adaptation of the training situation, which the robot runs, keeps the fallback).
    memo : int
        How many re-adaptations the checked rule remembers (:class:`AdaptationMemo`; 0: none).
        The adaptation is deterministic, so a trial or check whose inputs (imitation, scene,
        weights, settings, kinematics) equal an earlier one's takes that result instead of
        adapting again: the kept weights checked again at the next update, a projection onto
        C that gives weights already tried, the same feedback given again. The search and its
        outcome do not change, only what they cost; an ``adapter`` must therefore answer by
        its inputs alone (set 0 for one that does not).
    """

    #: Search directions of the checked rule, in the order criterion 'error' tries them.
    DIRECTIONS = ('all', 'obstacles', 'w_D', 'w_D shape', 'w_C', 'w_B, w_S')
    #: Order of the directions per criterion: 'tool' tries the obstacle blocks, where a
    #: person's manner lives, before the whole step moves the imitation weights.
    ORDER = {'tool': ('obstacles', 'all', 'w_D shape', 'w_D', 'w_C', 'w_B, w_S'),
             'error': DIRECTIONS}
    ORDER['both'] = ORDER['tool']

    def __init__(self, store, rule='checked', endpoint_tolerance=0.05, eta=0.25, adapter=None,
                 config=None, budget=10, criterion='both', compass=False, keep_manner=True,
                 jitter=JITTER, manner_sign=True, hold_manner=True, across=True,
                 imitation='held', ends=END_SHIFT, imitation_model=None,
                 manner_slack=MANNER_SLACK, check_fallback=False, memo=MEMO_SIZE):
        if rule not in LEARNING_RULES:
            raise ValueError(f'unknown learning rule {rule!r}; choose one of {LEARNING_RULES}')
        if criterion not in CRITERIA:
            raise ValueError(f'unknown criterion {criterion!r}; choose one of {CRITERIA}')
        if isinstance(store, (str, os.PathLike)):
            raise ValueError(f'store must be a WeightStore, got the path {str(store)!r} '
                             '(pass WeightStore(path))')
        endpoint_tolerance = finite_float(endpoint_tolerance, 'endpoint_tolerance')
        eta, jitter = finite_float(eta, 'eta'), finite_float(jitter, 'jitter')
        ends = finite_float(ends, 'ends')
        manner_slack = finite_float(manner_slack, 'manner_slack')
        if endpoint_tolerance < 0:
            raise ValueError(f'endpoint_tolerance must be >= 0, got {endpoint_tolerance!r}')
        if not 0.0 < eta <= 1.0:
            raise ValueError(f'eta must be in (0, 1], got {eta!r}')
        if not _is_count(budget) or budget < 1:
            raise ValueError(f'budget must be an integer >= 1, got {budget!r}')
        if not _is_count(memo) or memo < 0:
            raise ValueError(f'memo must be an integer >= 0, got {memo!r}')
        self.store = store
        self.rule = rule
        self.endpoint_tolerance, self.eta = endpoint_tolerance, eta   # floats already
        self.adapter = adapter
        self.config = config
        self.budget = int(budget)
        self.criterion = criterion
        self.compass = bool(compass)
        self.keep_manner = bool(keep_manner)
        self.manner_sign = bool(manner_sign)
        self.hold_manner = bool(hold_manner)
        self.across = bool(across)
        if imitation not in IMITATION_STEPS:
            raise ValueError(f'unknown imitation {imitation!r}; choose one of '
                             f'{IMITATION_STEPS}')
        self.imitation = imitation
        if not 0.0 <= jitter <= 1.0:
            raise ValueError(f'jitter must be in [0, 1] (a share of d_k), got {jitter!r}')
        self.jitter = jitter
        if ends < 0:
            raise ValueError(f'ends must be a finite number >= 0 (m), got {ends!r}')
        self.ends = ends
        if not 0.0 <= manner_slack < 1.0:
            raise ValueError(f'manner_slack must be in [0, 1), got {manner_slack!r}')
        self.manner_slack = manner_slack
        self.imitation_model = _check_imitation_model(imitation_model)
        self.check_fallback = bool(check_fallback)
        self.memo = AdaptationMemo(int(memo))

    def weights_for(self, scene):
        """Return the current weights for ``scene`` (its manipulated and obstacle kinds)."""
        return self.store.weights_for(scene.manipulated, scene.obstacle_kinds())

    def learning_error(self, feedback, adapted):
        """Return :func:`learning_error` of ``feedback`` against ``adapted``."""
        return learning_error(feedback, adapted)

    def update(self, adapted, feedback, y_D, var_D, scene, kin, feedback_times=None,
               adapt_config=None, imitation_model=None):
        """Update the scene's weights from one feedback trajectory and persist them.

        Parameters
        ----------
        adapted : array_like, shape (T, 7)
            Trajectory ``y`` the robot ran (adapted under the current weights).
        feedback : array_like, shape (N, 7)
            The user's better trajectory ``ybar``, any length or timing; resampled to T.
        y_D, var_D : array_like, shape (T, 7)
            Imitation mean and variance the adaptation used.
        scene : Scene
            Obstacles, table and manipulated object of this context ``x_c``.
        kin : ArmKinematics
            Kinematics used by the features.
        feedback_times : array_like, shape (N,), optional
            Sample times of ``feedback``.
        adapt_config : AdaptationConfig, optional
            Re-adaptation settings of this call (the checked rule); the learner's by default.
        imitation_model : callable, optional
            ``imitation_model(start, goal) -> (y_D, var_D)`` of this call's moved-end checks
            (the checked rule), each shaped as ``y_D``; the learner's by default.

        Returns
        -------
        new_weights : RewardWeights
            The projected weights, also saved in the store.
        report : UpdateReport
            Feature difference, learning rates, the learning error before and after, the
            accepted step, the adaptations it cost and the clipping count.
        """
        y = _trajectory(adapted, 'adapted trajectory')
        rewards.check_models(scene, kin)
        ybar = prepare_feedback(feedback, y, feedback_times, self.endpoint_tolerance)
        kinds = tuple(sorted(scene.obstacle_kinds()))
        old = self.store.weights_for(scene.manipulated, kinds)
        iteration = {'base': self.store.iterations(scene.manipulated) + 1,
                     'obstacles': {kind: self.store.iterations(scene.manipulated, kind) + 1
                                   for kind in kinds}}
        alpha = {'base': learning_rate(iteration['base']),
                 'obstacles': {kind: learning_rate(i)
                               for kind, i in iteration['obstacles'].items()}}
        phi_good = rewards.features(ybar, y_D, var_D, scene, kin)
        phi_bad = rewards.features(y, y_D, var_D, scene, kin)
        difference = type(old).from_vector(phi_good.vector(kinds) - phi_bad.vector(kinds),
                                           kinds)
        error = learning_error(ybar, y)
        if self.rule in STEP_RULES:
            raw = coactive_step(old, phi_good, phi_bad, alpha['base'], alpha['obstacles'],
                                self.rule, self.eta)
            new = raw.project()
            clipped = int(np.count_nonzero(raw.vector(kinds) != new.vector(kinds)))
            report = UpdateReport(scene.manipulated, kinds, iteration, alpha, difference,
                                  error, old, new, clipped, self.rule)
        else:
            _check_imitation_model(imitation_model)
            search = _CheckedSearch(self, old, kinds, ybar, y_D, var_D, scene, kin,
                                    adapt_config if adapt_config is not None else self.config,
                                    iteration['base'], imitation_model)
            step = coactive_step(old, phi_good, phi_bad, alpha['base'], alpha['obstacles'])
            new, clipped, lengths, after = search.run(step.vector(kinds) - old.vector(kinds),
                                                      error, y)
            report = UpdateReport(scene.manipulated, kinds, iteration, alpha, difference,
                                  error, old, new, clipped, self.rule, error_after=after,
                                  step=lengths, accepted=new != old,
                                  adaptations=search.used + search.checks - search.reused,
                                  reused=search.reused,
                                  trials=tuple(search.trials),
                                  criterion=self.criterion, tool_error=search.tool_before,
                                  tool_error_after=search.tool_after,
                                  manner=search.manner_report())
        self.store.record_update(scene.manipulated, new, report.to_dict())
        return new, report


def _check_imitation_model(model):
    """Return ``model`` (None or a callable), or raise ValueError naming what it must be."""
    if model is not None and not callable(model):
        raise ValueError('imitation_model must be callable (start, goal) -> (y_D, var_D)')
    return model


def _ran_out_of_time(result, config):
    """Return whether a failed adaptation ``result`` used up its ``config``'s time limit.

    :func:`~coadapt_ros.adaptation.adapt` reports a receding-horizon failure whose
    whole-trajectory fallback ran out of time with the MPC's own status: the time it took
    tells (a second try on a less busy machine may succeed).
    """
    if getattr(result, 'status', None) == 'time_limit':
        return True
    total = getattr(result, 'total_time', None)
    if total is None:
        return False
    limit = getattr(config, 'time_limit', None)
    if limit is None:
        from coadapt_ros.adaptation import AdaptationConfig   # late: only the checked rule
        limit = AdaptationConfig().time_limit
    return float(total) >= float(limit)


class AdaptationMemo:
    """The checked rule's memory of re-adaptations, keyed by everything that decides them.

    :func:`coadapt_ros.adaptation.adapt` is deterministic for equal inputs, so a trial or
    check whose imitation, scene, weights, settings and kinematics equal an earlier one's
    takes its result. The key is a BLAKE2b digest of the pickled inputs (equal values that
    pickle differently only miss), and each entry holds the kinematics object it was adapted
    with, which must be the very one asked for. Results cut short by the time limit are not
    kept (status ``'time_limit'``, which the learner also gives a failure that took the whole
    limit, e.g. an MPC failure whose fallback ran out): a second try may finish. The oldest
    entries go first beyond ``capacity``.

    Parameters
    ----------
    capacity : int
        Entries kept (0: nothing is remembered).
    """

    def __init__(self, capacity):
        self.capacity = int(capacity)
        self._entries = OrderedDict()   # digest -> (kin, status, trajectory)

    def __len__(self):
        return len(self._entries)

    @staticmethod
    def key(y_D, var_D, scene, weights, kinds, config):
        """Return the digest (bytes) of one adaptation's inputs (the kinematics aside).

        None if they cannot be pickled (e.g. a scene subclass holding a callable): such an
        adaptation is not remembered.
        """
        inputs = (np.asarray(y_D, dtype=float), np.asarray(var_D, dtype=float), scene,
                  weights.vector(kinds), tuple(kinds), config)
        try:
            data = pickle.dumps(inputs, protocol=4)
        except (pickle.PicklingError, TypeError, AttributeError):
            return None
        return hashlib.blake2b(data, digest_size=32).digest()

    def get(self, key, kin):
        """Return ``(status, trajectory copy)`` remembered for ``key`` and ``kin``, or None."""
        entry = self._entries.get(key)
        if entry is None or entry[0] is not kin:
            return None
        self._entries.move_to_end(key)
        return entry[1], None if entry[2] is None else entry[2].copy()

    def put(self, key, kin, status, trajectory):
        """Remember one adaptation's ``(status, trajectory or None)`` (not a timed-out one)."""
        if self.capacity == 0 or status == 'time_limit':
            return
        kept = None if trajectory is None else np.array(trajectory, dtype=float)
        self._entries[key] = (kin, status, kept)
        self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)


class _CheckedSearch:
    """The checked rule's validated pattern search along co-active directions (one update)."""

    GROW, CUT, SMALLEST = 2.0, 0.25, 0.05
    #: A compass direction is cut once at most (lengths 1 and 0.25 of COMPASS_SHARE).
    COMPASS_SMALLEST = 0.25
    #: Adaptations of each update kept for the compass directions.
    COMPASS_RESERVE = 2
    #: Adaptations of each update kept for a second try along the obstacle blocks, spent only
    #: when no trial yet passes the obstacles the way the feedback does.
    MANNER_RESERVE = 2

    def __init__(self, learner, old, kinds, ybar, y_D, var_D, scene, kin, config, iteration=1,
                 imitation_model=None):
        self.learner, self.old, self.kinds = learner, old, kinds
        self.iteration = int(iteration)
        self.ybar, self.y_D, self.var_D, self.scene, self.kin = ybar, y_D, var_D, scene, kin
        self.config = config
        self.low, self.high = old.lower_bounds(kinds), old.upper_bounds(kinds)
        self.used = 0
        self.trials = []
        self.tool_before = self.tool_after = None
        self.error_limit = np.inf
        feedback_path = kin.fk(ybar) if learner.keep_manner else None
        self.manner = (path_manners(feedback_path, scene) if learner.keep_manner
                       else None)
        if self.manner is not None and not any(self.manner):
            self.manner = None  # the feedback passes no obstacle in a manner: nothing to keep
        self.variations = ()
        self.check_config = config   # the moved situations' adaptation settings
        if self.manner is not None:
            from coadapt_ros import adaptation  # late: only the checked rule adapts
            if not learner.check_fallback:
                self.check_config = dataclasses.replace(
                    config or adaptation.AdaptationConfig(), whole_fallback=False)
            variations = []
            if learner.jitter > 0:
                variations += [Variation(moved, y_D, var_D, f'obstacles {side}')
                               for moved, side in zip(moved_scenes(
                                   scene, feedback_path, self.manner, learner.jitter), '+-')]
            if learner.ends > 0:
                variations += moved_ends(
                    y_D, var_D, scene, kin, learner.ends,
                    imitation_model if imitation_model is not None else learner.imitation_model)
            self.variations = tuple(
                v for v in variations
                if not adaptation.endpoint_problems(v.y_D, v.scene, kin, config))
        self.checks = 0
        self.failed = [0] * len(self.variations)   # failed checks per situation so far
        self.reused = 0   # trials and checks answered by the learner's memo
        self.failures_before = self.failures_after = None
        self.rank_before = self.rank_after = None

    def masks(self):
        """Return direction name -> boolean mask over ``vector(kinds)``."""
        layout = _layout(self.old, self.kinds)
        index = np.arange(layout.size)
        base = layout == 0
        return {'all': np.ones(layout.size, bool), 'w_D': index < rewards.N_JOINTS,
                'obstacles': layout > 0, 'w_C': index == rewards.N_JOINTS,
                'w_B, w_S': base & (index > rewards.N_JOINTS)}

    def score(self, trajectory, error):
        """Return (score, tool error or None) of a trial: lower scores are better."""
        if self.learner.criterion == 'error':
            return error, None
        tool = tool_path_error(self.ybar, trajectory, self.kin)
        if self.learner.criterion == 'tool':
            return tool, tool
        # 'both': each distance relative to the robot's own (set by run before any trial)
        return (tool / max(self.tool_scale, 1e-12) + error / max(self.error_limit, 1e-12),
                tool)

    def same_manner(self, trajectory, scene=None):
        """Return whether a trajectory passes every obstacle the way the feedback does."""
        if self.manner is None:
            return True
        found = path_manners(self.kin.fk(trajectory), scene or self.scene)
        return all(want is None or got == want for want, got in zip(self.manner, found))

    def manner_report(self):
        """Return the manner part of the update's report (None without a manner)."""
        if self.manner is None:
            return None
        return {'feedback': list(self.manner), 'before': self.rank_before,
                'after': self.rank_after, 'checks': self.checks,
                'situations': [v.label for v in self.variations],
                'failed_before': self.failures_before, 'failed_after': self.failures_after}

    def deviation_slices(self):
        """Return per obstacle kind the slice of its dev_x, dev_y, dev_z in the weight vector."""
        start = rewards.N_JOINTS + 1
        return [slice(start + rewards.OBSTACLE_FEATURES * index + 1,
                      start + rewards.OBSTACLE_FEATURES * (index + 1))
                for index in range(len(self.kinds))]

    def manner_signs(self):
        """Return per weight +1 / -1 where the feedback's manner rules out lowering / raising it.

        The upward deviation weight ``dev_z`` of an obstacle kind that the feedback passes
        above may not fall, and that of a kind it passes around may not rise: a person who
        carried the object around never showed it to go higher over that object (a lift on
        the way, which ``phi(ybar) - phi(y)`` also sees, is no preference for passing over
        it), and one who went above never showed it to stay lower. 0 elsewhere (free).
        """
        signs = np.zeros(self.low.size)
        if self.manner is None or not self.learner.manner_sign:
            return signs
        shown = {}
        for obstacle, manner in zip(self.scene.obstacles, self.manner):
            if manner is not None:
                shown.setdefault(obstacle.kind, set()).add(manner)
        for kind, dev in zip(self.kinds, self.deviation_slices()):
            if len(shown.get(kind, ())) == 1:
                signs[dev.stop - 1] = 1.0 if shown[kind] == {'above'} else -1.0   # dev_z
        return signs

    def across_transfer(self, step):
        """Return ``step`` without the part of its deviation weights along the transfer.

        The deviation of the tool from the imitation along the straight transfer (start to
        goal, horizontal) near an obstacle is the person's lead or lag at that moment, not
        how they passed the object: around it is a deviation across the transfer, above it
        one upwards. That part of ``phi(ybar) - phi(y)``, large for a person's uneven pace,
        is left out of the obstacle weights' step.
        """
        ends = np.asarray(self.kin.fk(self.ybar[[0, -1]]), dtype=float)
        along = np.r_[ends[1, :2] - ends[0, :2], 0.0]
        if np.linalg.norm(along) < 1e-9:
            return step
        along /= np.linalg.norm(along)
        step = step.copy()
        for dev in self.deviation_slices():
            step[dev] = step[dev] - (step[dev] @ along) * along
        return step

    def held_deviation(self, step):
        """Return ``step`` whose deviation weights only scale up the current ones, per kind.

        Used when the robot already passes the obstacles the way the feedback does: a
        correction in the same manner may make that manner more decided (a longer deviation
        weight vector, the same direction), not turn it (its timing and posture, which
        ``phi(ybar) - phi(y)`` also sees, would otherwise rotate the deviation weights towards
        another manner on the next situation).
        """
        step = step.copy()
        old = self.old.vector(self.kinds)
        for dev in self.deviation_slices():
            norm = np.linalg.norm(old[dev])
            if norm == 0.0:
                continue  # no manner in the weights yet: the step may set one
            unit = old[dev] / norm
            step[dev] = max(0.0, float(step[dev] @ unit)) * unit
        return step

    def manner_key(self, trajectory, weights, value, beat=None):
        """Return the sort key ``(rank, failures, value)`` of a trial: lower is better.

        Rank 0: the trajectory passes the obstacles the way the feedback does and so do the
        weights' adaptations of every :attr:`variations` situation (the obstacles moved
        sideways, :func:`moved_scenes`; the start and goal moved, :func:`moved_ends`): the
        manner is the object's, not one placement's, and the weights still adapt elsewhere
        (an adaptation that fails there, unverified or infeasible, counts against them).
        Rank 1: only where the obstacles stand; ``failures`` counts the situations that
        failed, so weights that fail fewer rank first. Rank 2: not even there. The
        variations' adaptations are counted in :attr:`checks` (not in the budget); with
        ``beat``, they stop once the key can no longer come below it (the key returned is
        then a lower bound, not below ``beat``).
        """
        if not self.same_manner(trajectory):
            return (2, 0, value)
        failures = 0
        # the situations that failed most often so far first (ties in their order): a trial
        # that fails one is cut sooner; a full count, and so every decision, is the same
        for index in sorted(range(len(self.variations)), key=lambda i: -self.failed[i]):
            if beat is not None and (min(failures, 1), failures, value) >= beat:
                break  # it cannot come below beat any more
            self.checks += 1
            variation = self.variations[index]
            _, moved = self.adapt(weights, variation)
            if moved is None or not self.same_manner(moved, variation.scene):
                failures += 1
                self.failed[index] += 1
        return (min(failures, 1), failures, value)

    def compass(self, step):
        """Return the compass directions (name -> vector), in the order this update tries them.

        One per weight and sign, ``COMPASS_SHARE`` of its box width long, the sign of the
        paper's step first; the weight to start from moves on by one with each feedback of the
        key, so that successive updates on the same correction try every weight in turn.
        """
        names = component_names(self.kinds)
        width = self.high - self.low
        count = len(names)
        first = (self.iteration - 1) % count
        out = {}
        for offset in range(count):
            j = (first + offset) % count
            sign = 1.0 if step[j] >= 0 else -1.0
            for signed in (sign, -sign):
                vector = np.zeros(count)
                vector[j] = signed * COMPASS_SHARE * width[j]
                out[f'{names[j]}{"+" if signed > 0 else "-"}'] = vector
        return out

    def directions(self, step):
        """Return direction name -> search direction (vector over ``vector(kinds)``).

        The parts of the paper's step ``step`` on the feature groups, and ``'w_D shape'``:
        its w_D part less the part's mean, which raises the imitation weights of the joints
        where the feedback kept closer to the imitation than on average and lowers the others
        (the person's other posture says which joints may leave the imitation, not how
        strongly the whole imitation weighs against the other rewards).
        """
        masks = self.masks()
        out = {name: step * mask for name, mask in masks.items()}
        joints = masks['w_D']
        shape = np.zeros_like(step)
        shape[joints] = step[joints] - np.mean(step[joints])
        out['w_D shape'] = shape
        return out

    def evaluate(self, lengths, directions, direction, beat=None):
        """Adapt under ``Proj_C(w + sum c_g s_g)``; return (key or None, vector, raw, e, tool).

        The key (:meth:`manner_key`, its checks cut short once it cannot come below ``beat``)
        is None when the adaptation failed or its e is above the robot's.
        """
        raw = self.old.vector(self.kinds).copy()
        for name, length in lengths.items():
            raw = raw + length * directions[name]
        vector = np.clip(raw, self.low, self.high)
        weights = rewards.RewardWeights.from_vector(vector, self.kinds)
        self.used += 1
        status, trajectory = self.adapt(weights)
        error = None if trajectory is None else learning_error(self.ybar, trajectory)
        score = tool = rank = failures = None
        if error is not None and (error <= self.error_limit or (
                error <= self.error_limit * (1.0 + self.learner.manner_slack)
                and self.rank_before == 2 and self.same_manner(trajectory))):
            score, tool = self.score(trajectory, error)
            score = self.manner_key(trajectory, weights, score, beat)
            rank, failures = score[:2]
        self.trials.append({'direction': direction, 'length': lengths[direction],
                            'error': error, 'tool_error': tool, 'status': status,
                            'manner_rank': rank, 'moved_failures': failures})
        return score, vector, raw, error, tool

    def adapt(self, weights, variation=None):
        """Return (status, trajectory or None when the adaptation failed).

        ``variation`` (a :class:`Variation`): adapt its situation instead of the training one.
        An adaptation of the same inputs as an earlier one is taken from the learner's
        :class:`AdaptationMemo` (counted in :attr:`reused`).
        """
        if variation is None:
            scene, y_D, var_D, config = self.scene, self.y_D, self.var_D, self.config
        else:
            scene, y_D, var_D = variation.scene, variation.y_D, variation.var_D
            config = self.check_config
        memo = self.learner.memo
        key = memo.key(y_D, var_D, scene, weights, self.kinds, config) if memo.capacity \
            else None
        remembered = None if key is None else memo.get(key, self.kin)
        if remembered is not None:
            self.reused += 1
            return remembered
        status, trajectory = self._adapt(weights, scene, y_D, var_D, config)
        if key is not None:
            memo.put(key, self.kin, status, trajectory)
        return status, trajectory

    def _adapt(self, weights, scene, y_D, var_D, config):
        """Run the learner's adapter; return (status, trajectory or None when it failed)."""
        adapter = self.learner.adapter
        if adapter is None:
            from coadapt_ros import adaptation  # late: only the checked rule adapts
            result = adaptation.adapt(y_D, var_D, scene, weights, self.kin, config)
        else:
            result = adapter(y_D, var_D, scene, weights, self.kin, config)
        if hasattr(result, 'trajectory'):
            status = str(getattr(result, 'status', 'done'))
            if not getattr(result, 'success', True):
                if _ran_out_of_time(result, config):
                    status = 'time_limit'   # e.g. the MPC failed, then its fallback ran out
                return status, None
            result = result.trajectory
        trajectory = np.asarray(result, dtype=float)
        if trajectory.shape != self.ybar.shape or not np.all(np.isfinite(trajectory)):
            return 'bad trajectory', None
        return 'done', trajectory

    def search_directions(self, step, robot):
        """Return (direction name -> vector, the order to try them) for the paper's ``step``.

        The step's upward deviation weights are first kept from moving against the
        feedback's manner (:meth:`manner_signs`) and, when the robot's trajectory ``robot``
        already passes the obstacles the feedback's way, its deviation weights from turning
        (:meth:`held_deviation`); the co-active directions (:meth:`directions`) and the
        compass directions that respect the same signs follow from it.
        """
        if self.learner.across:
            step = self.across_transfer(step)
        signs = self.manner_signs()
        step = np.where(signs * step < 0, 0.0, step)
        held = self.manner is None or self.same_manner(robot)
        if self.learner.hold_manner and self.manner is not None and held:
            step = self.held_deviation(step)
        if self.learner.imitation == 'never' or (self.learner.imitation == 'held'
                                                 and not held):
            step = np.where(self.masks()['w_D'], 0.0, step)
        directions = self.directions(step)
        order = list(CoactiveLearner.ORDER[self.learner.criterion])
        if self.learner.compass:
            compass = {name: vector for name, vector in self.compass(step).items()
                       if not np.any(signs * vector < 0)}
            directions.update(compass)
            order += list(compass)
        return directions, order

    def run(self, step, error, robot):
        """Search; return (weights, clipped count, lengths, error after or None).

        ``error`` is e of the robot's trajectory ``robot`` (T, 7): no kept trial exceeds it.
        """
        directions, order = self.search_directions(step, robot)
        lengths = {name: 0.0 for name in CoactiveLearner.DIRECTIONS}
        self.error_limit = error
        self.tool_scale = 1.0
        if self.learner.criterion != 'error':
            self.tool_scale = tool_path_error(self.ybar, robot, self.kin)
        score, self.tool_before = self.score(robot, error)
        score = self.manner_key(robot, self.old, score)
        self.rank_before = self.rank_after = score[0]
        self.failures_before = self.failures_after = score[1]
        self.tool_after = self.tool_before
        best = (score, self.old.vector(self.kinds), None, error, self.tool_before)
        budget = self.learner.budget
        retry = min(self.MANNER_RESERVE, budget - 1) if self.manner is not None else 0
        reserve = min(self.COMPASS_RESERVE, budget - 1 - retry) if self.learner.compass else 0
        order.append('obstacles again')
        for direction in order:
            if direction == 'obstacles again':
                if best[0][0] == 0:
                    continue  # the manner is kept already: no second try
                limit = budget
                direction = 'obstacles'
            else:
                limit = budget - retry - (reserve if direction in lengths else 0)
            if self.used >= limit:
                continue
            if not np.any(directions[direction]):
                continue
            smallest = self.SMALLEST if direction in lengths else self.COMPASS_SMALLEST
            lengths.setdefault(direction, 0.0)
            length = 1.0
            improved = False
            while self.used < limit and length >= smallest:
                trial = dict(lengths, **{direction: lengths[direction] + length})
                result = self.evaluate(trial, directions, direction, best[0])
                if result[0] is not None and result[0] < best[0]:
                    best, lengths, improved = result, trial, True
                    length *= self.GROW  # it helped: go further the same way
                elif improved:
                    break
                else:
                    length *= self.CUT
        lengths = {name: length for name, length in lengths.items()
                   if name in CoactiveLearner.DIRECTIONS or length}
        if best[2] is None:
            return self.old, 0, {name: 0.0 for name in lengths}, None if not self.used \
                else float(error)
        new = rewards.RewardWeights.from_vector(best[1], self.kinds)
        self.rank_after, self.failures_after = best[0][:2]
        clipped = int(np.count_nonzero(best[2] != best[1]))
        if self.learner.criterion != 'error':
            self.tool_after = float(best[4])
        return new, clipped, lengths, float(best[3])


# --------------------------------------------------------------------------- the store
class WeightStore:
    """Reward weights per object, kept in a human-readable YAML file with a history.

    Parameters
    ----------
    path : str or Path
        The YAML file. Loaded and validated if it exists (a broken file raises ValueError and
        is left untouched); created on the first update otherwise.
    history_path : str or Path, optional
        JSON-lines file that gets one line per update, reset, rollback and recovery (time,
        key, old and new weights, error, alpha, and the change: ``changes`` maps each entry
        that changed to its new value, None when removed; a reset starts from nothing).
        Replaying the lines gives the state after any of them (rollback). Defaults to
        ``path`` with the suffix ``.history.jsonl``.
    initial : RewardWeights, optional
        Weights of keys never updated; ``RewardWeights.initial()`` (the paper's) by default.
        They must lie inside the box C (ValueError otherwise), as every update does.

    Notes
    -----
    Every write goes to a temporary file in the same directory, is fsynced and renamed over
    the file (``os.replace``), then the directory is fsynced; the previous version is kept as
    ``<path>.bak``. The file ends with ``complete: true`` so that a file truncated at a line
    boundary is detected. The weights file is written before the history line; if a crash
    comes between the two, the next start finds that the history does not replay to the file
    and appends a ``recovered`` line with the difference, so the two agree again. A line cut
    short by a crash mid-append is left out of :meth:`history` (:meth:`torn_lines` names it)
    and named in that ``recovered`` line; the next line starts on a line of its own. Names are
    bounded (:data:`MAX_NAME_LENGTH`, :data:`MAX_OBJECTS`, :data:`MAX_OBSTACLE_KINDS`).
    """

    def __init__(self, path, history_path=None, initial=None):
        self.path = check_weights_path(path)
        self.history_path = (Path(history_path) if history_path is not None
                             else self.path.with_suffix('.history.jsonl'))
        self.backup_path = self.path.with_name(self.path.name + '.bak')
        if initial is not None and not isinstance(initial, rewards.RewardWeights):
            raise ValueError(f'initial must be RewardWeights, got {type(initial).__name__}')
        self.initial = initial if initial is not None else rewards.RewardWeights.initial()
        # every weight the store gives out lies in C: the initial ones too
        _check_in_box(self.initial, tuple(sorted(self.initial.obstacle)), 'initial')
        self._objects = {}
        if self.path.exists():
            self._objects = _parse_store(self.path.read_bytes(), str(self.path), self.initial)
            self._reconcile()

    def _reconcile(self):
        """Append a ``recovered`` history line if the history does not replay to the file.

        Also when a line was torn by a crash mid-append (:meth:`torn_lines`) and no
        ``recovered`` line names it yet: the entry says which lines were left out.
        """
        try:
            entries, torn = self._read_history()
            replayed = _replay(entries, len(entries))
        except ValueError:
            return  # an unreadable history is reported by history() to whoever reads it
        noted = {n for entry in entries if isinstance(entry.get('torn_lines'), list)
                 for n in entry['torn_lines']}
        torn = [number for number in torn if number not in noted]
        changes = _changes(replayed, self._objects)
        if not (changes or torn or (not entries and self._objects)):
            return
        event = {'event': 'recovered', 'time': _now(), 'changes': changes,
                 'reason': 'the weights file differs from the history (a crash between the '
                           'weights write and the history append?): the file is kept and the '
                           'difference recorded'}
        if torn:
            event['torn_lines'] = torn
            event['reason'] = (f'history line(s) {", ".join(map(str, torn))} cut short by a '
                               'crash while appended (left out of the history); the weights '
                               'file is kept and the difference recorded')
        _append_line(self.history_path, json.dumps(event, sort_keys=True))

    # ---- reading
    def iterations(self, manipulated, obstacle_kind=None):
        """Return how many feedbacks a key has had (0 if never updated).

        Parameters
        ----------
        manipulated : str
            Manipulated object kind (the base weights' key).
        obstacle_kind : str, optional
            With it, the (manipulated, obstacle kind) key of the obstacle weights.
        """
        entry = self._objects.get(_name(manipulated, 'manipulated kind'))
        if entry is None:
            return 0
        if obstacle_kind is None:
            return entry['iterations']
        obstacle = entry['obstacles'].get(_name(obstacle_kind, 'obstacle kind'))
        return 0 if obstacle is None else obstacle['iterations']

    def weights_for(self, manipulated, obstacle_kinds):
        """Return the RewardWeights to adapt with for one context.

        Parameters
        ----------
        manipulated : str
            Manipulated object kind.
        obstacle_kinds : iterable of str
            Obstacle kinds in the scene.

        Returns
        -------
        RewardWeights
            Learned weights of the keys that have some, the initial weights otherwise.
        """
        return _weights_of(self._objects, self.initial, manipulated, obstacle_kinds)

    def table(self):
        """Return the whole store as a JSON-able dict (the ``reward/weights`` topic's body)."""
        return {
            'format': STORE_FORMAT,
            'version': STORE_VERSION,
            'initial': self.initial.to_dict(),
            'objects': to_plain(self._objects),
        }

    def history(self):
        """Return the history entries (list of dicts), oldest first.

        A line cut short by a crash while it was appended (:meth:`torn_lines`) is left out:
        the weights file is whole, and the ``recovered`` entry of the next start records the
        difference (see the class notes).

        Raises
        ------
        ValueError
            If a line of the history file is not a JSON object (naming the line).
        """
        return self._read_history()[0]

    def torn_lines(self):
        """Return the numbers (1-based) of history lines cut short by a crash mid-append.

        A torn line opens a JSON object that never closes; :meth:`history` leaves it out.
        """
        return self._read_history()[1]

    def _read_history(self):
        """Return (entries, numbers of torn lines) of the history file."""
        if not self.history_path.exists():
            return [], []
        try:
            text = self.history_path.read_text(encoding='utf-8')
        except UnicodeDecodeError as error:
            raise ValueError(f'{self.history_path}: not a UTF-8 JSON-lines history ({error})'
                             ) from None
        entries, torn = [], []
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as error:
                if line.lstrip().startswith('{') and not line.rstrip().endswith('}'):
                    torn.append(number)   # a crash mid-append: _append_line starts anew
                    continue
                raise ValueError(f'{self.history_path}:{number}: not a JSON line ({error})'
                                 ) from None
            if not isinstance(entry, dict) or ('state' not in entry
                                               and 'changes' not in entry):
                raise ValueError(f'{self.history_path}:{number}: not a history entry')
            entries.append(entry)
        return entries, torn

    # ---- writing
    def record_update(self, manipulated, new_weights, report):
        """Store the projected weights of one update and count it for each of its keys.

        Parameters
        ----------
        manipulated : str
            Manipulated object kind.
        new_weights : RewardWeights
            Weights after the update; its obstacle kinds are the keys counted.
        report : dict
            JSON-able details appended to the history (error, alpha, feature difference...).
        """
        name = check_context_name(_name(manipulated, 'manipulated kind'), 'manipulated kind')
        if not isinstance(new_weights, rewards.RewardWeights):
            raise ValueError(f'new_weights must be RewardWeights, got '
                             f'{type(new_weights).__name__}')
        if not isinstance(report, dict):
            raise ValueError(f'report must be a dict, got {type(report).__name__}')
        kinds = _kinds_of(new_weights)
        for kind in kinds:
            check_context_name(kind, 'obstacle kind')
        _check_in_box(new_weights, kinds, f'update of {name!r}')
        if name not in self._objects and len(self._objects) >= MAX_OBJECTS:
            raise ValueError(f'the store holds {len(self._objects)} manipulated kinds already '
                             f'(MAX_OBJECTS); {name!r} is not added')
        known = set((self._objects.get(name) or {}).get('obstacles', {}))
        if len(known | set(kinds)) > MAX_OBSTACLE_KINDS:
            raise ValueError(f'{name!r} would have more than {MAX_OBSTACLE_KINDS} obstacle '
                             'kinds (MAX_OBSTACLE_KINDS)')
        old = self.weights_for(name, kinds)
        objects = _copy(self._objects)
        entry = objects.setdefault(name, {'iterations': 0, 'obstacles': {}})
        entry['iterations'] += 1
        for field in _BASE_FIELDS:
            entry[field] = to_plain(getattr(new_weights, field))
        for kind in kinds:
            obstacle = entry['obstacles'].setdefault(kind, {'iterations': 0})
            obstacle['iterations'] += 1
            obstacle['weights'] = to_plain(new_weights.obstacle[kind])
        self._commit(objects, {'event': 'update', 'key': {'manipulated': name,
                                                          'obstacles': list(kinds)},
                               'old_weights': old.to_dict(), 'new_weights':
                               new_weights.to_dict(),
                               'error': report.get('error'), 'alpha': report.get('alpha'),
                               'report': report})

    def reset(self):
        """Forget every learned weight and count (the previous file stays in the backup)."""
        self._commit({}, {'event': 'reset'})

    def rollback(self, index):
        """Restore the state recorded right after history entry ``index``.

        Parameters
        ----------
        index : int
            Position in :meth:`history` (negative counts from the end, like a list).

        Returns
        -------
        dict
            The restored table (see :meth:`table`).
        """
        if not _is_count(index):
            raise ValueError(f'a history index must be an integer, got {index!r}')
        index = int(index)
        entries = self.history()
        if not -len(entries) <= index < len(entries):
            raise ValueError(f'no history entry {index}: the history has {len(entries)}')
        target = entries[index]
        state = _replay(entries, index % len(entries) + 1)
        objects = _validate_objects(state, f'history entry {index}', self.initial)
        self._commit(objects, {'event': 'rollback', 'to_entry': index % len(entries),
                               'to_time': target.get('time')})
        return self.table()

    def _commit(self, objects, event):
        """Write ``objects`` atomically, keep the old file, then append ``event`` to history."""
        text = _render(objects)
        _parse_store(text.encode(), 'the new state', self.initial)  # never write a bad file
        before = {} if event['event'] == 'reset' else self._objects  # a reset replays from {}
        event = dict(event, time=_now(), changes=_changes(before, objects))
        try:   # the history line is made before anything is written: it cannot fail after
            json.dumps(event)
        except (TypeError, ValueError) as error:
            raise ValueError(f'the history entry is not JSON-able ({error}); nothing was '
                             'written') from None
        # strict JSON (a NaN or inf in a report is null), readable by any JSON-lines tool
        line = json.dumps(to_plain(event, strict=True), sort_keys=True, allow_nan=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            atomic_write_bytes(self.backup_path, self.path.read_bytes())
        atomic_write_bytes(self.path, text.encode())
        self._objects = objects
        _append_line(self.history_path, line)


def _changes(before, after):
    """Return the entries of ``after`` that differ from ``before`` (removed ones as None)."""
    before, after = to_plain(before), to_plain(after)
    changes = {name: entry for name, entry in after.items() if before.get(name) != entry}
    changes.update({name: None for name in before if name not in after})
    return changes


def _replay(entries, count):
    """Return the store state after the first ``count`` history entries.

    Lines of the older format carry the whole ``state``; newer ones the ``changes`` (and a
    reset starts from nothing).
    """
    state = {}
    for entry in entries[:count]:
        if 'state' in entry:
            state = _copy(entry['state'] or {})
            continue
        if entry.get('event') == 'reset':
            state = {}
        changes = entry.get('changes') or {}
        if not isinstance(changes, dict):
            raise ValueError('a history entry\'s "changes" must be a mapping')
        for name, value in changes.items():
            if value is None:
                state.pop(name, None)
            else:
                state[name] = value
    return state


def weights_from_table(table, manipulated, obstacle_kinds, where='reward/weights'):
    """Return the weights to adapt with from a published table (:meth:`WeightStore.table`).

    The table is validated as the store validates its file (format, version, shapes, the
    box C), then read as :meth:`WeightStore.weights_for` reads the store.

    Parameters
    ----------
    table : dict or None
        The decoded ``reward/weights`` JSON; None (nothing received yet) gives the paper's
        initial weights.
    manipulated : str
        Manipulated object kind.
    obstacle_kinds : iterable of str
        Obstacle kinds in the scene.
    where : str
        Named in error messages.

    Returns
    -------
    RewardWeights

    Raises
    ------
    ValueError
        If the table is not a valid weight table (naming the problem).
    """
    if table is None:
        return rewards.RewardWeights.initial(obstacle_kinds)
    if not isinstance(table, dict) or table.get('format') != STORE_FORMAT:
        raise ValueError(f'{where}: not a weight table (expected "format": "{STORE_FORMAT}")')
    if table.get('version') != STORE_VERSION:
        raise ValueError(f'{where}: unsupported store version {table.get("version")!r}')
    initial = (rewards.RewardWeights.from_dict(table['initial']) if 'initial' in table
               else rewards.RewardWeights.initial())
    objects = _validate_objects(table.get('objects'), where, initial)
    return _weights_of(objects, initial, manipulated, obstacle_kinds)


def _weights_of(objects, initial, manipulated, obstacle_kinds):
    """Return the weights of one context from a validated objects mapping."""
    if isinstance(obstacle_kinds, str) or not hasattr(obstacle_kinds, '__iter__'):
        raise ValueError(f'obstacle_kinds must be a sequence of kinds, got {obstacle_kinds!r}')
    kinds = tuple(sorted({_name(k, 'obstacle kind') for k in obstacle_kinds}))
    base = initial.for_kinds(kinds)
    entry = objects.get(_name(manipulated, 'manipulated kind'), {})
    learned = entry.get('obstacles', {})
    obstacle = {kind: (np.array(learned[kind]['weights']) if kind in learned
                       else base.obstacle[kind]) for kind in kinds}
    fields = {name: entry[name] for name in _BASE_FIELDS if name in entry}
    return dataclasses.replace(base, obstacle=obstacle, **fields)


def check_weights_path(path):
    """Return ``path`` as a Path after checking it can name a weights file (ValueError)."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f'weights file must be a path, got {path!r}')
    path = Path(path).expanduser()
    if not path.name or path.name in ('.', '..'):
        raise ValueError(f'weights file {str(path)!r} has no file name')
    if path.suffix.lower() not in ('.yaml', '.yml'):
        raise ValueError(f'weights file {str(path)!r} must end in .yaml or .yml')
    if path.is_dir():
        raise ValueError(f'weights file {str(path)!r} is a directory')
    for folder in path.parents:  # the nearest existing folder must be a folder
        if folder.exists():
            if not folder.is_dir():
                raise ValueError(f'weights file {str(path)!r}: {str(folder)!r} is not a folder')
            break
    return path


def _render(objects):
    """Return the YAML text of a store state."""
    header = ('# Reward weights learned by coadapt_ros (co-active learning, one entry per\n'
              '# manipulated object; obstacle weights per obstacle kind: [distance, dev_x,\n'
              '# dev_y, dev_z]). Written atomically; hand edits must stay inside the box C\n'
              '# and keep the final "complete: true" line.\n')
    body = {'format': STORE_FORMAT, 'version': STORE_VERSION, 'updated': _now(),
            'objects': to_plain(objects), 'complete': True}
    return header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=99)


def _parse_store(data, where, initial):
    """Parse and validate store bytes; return the objects mapping or raise ValueError."""
    try:
        document = yaml.safe_load(data.decode('utf-8'))
    except (UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f'{where}: not a readable YAML weight store ({error}); fix it, '
                         f'restore the backup or pass another path (it was not modified)'
                         ) from None
    if not isinstance(document, dict) or document.get('format') != STORE_FORMAT:
        raise ValueError(f'{where}: not a coadapt_ros weight store (no "format: '
                         f'{STORE_FORMAT}"); it was not modified')
    if document.get('version') != STORE_VERSION:
        raise ValueError(f'{where}: unsupported store version {document.get("version")!r}')
    if document.get('complete') is not True:
        raise ValueError(f'{where}: the file is truncated (no final "complete: true"); '
                         f'restore {Path(where).name}.bak or fix it (it was not modified)')
    return _validate_objects(document.get('objects'), where, initial)


def _validate_objects(objects, where, initial):
    """Check the objects mapping of a store (shapes, finiteness, the box); return a copy."""
    if objects is None:
        return {}
    if not isinstance(objects, dict):
        raise ValueError(f'{where}: "objects" must be a mapping, got {type(objects).__name__}')
    checked = {}
    for name, entry in objects.items():
        label = f'{where}: object {name!r}'
        check_context_name(name, f'{where}: object name')   # as update() stores them
        if not isinstance(entry, dict):
            raise ValueError(f'{label} must be a mapping')
        missing = [k for k in ('iterations', 'obstacles') + _BASE_FIELDS if k not in entry]
        if missing:
            raise ValueError(f'{label} lacks {missing}')
        obstacles = entry['obstacles'] or {}
        if not isinstance(obstacles, dict):
            raise ValueError(f'{label}: "obstacles" must be a mapping')
        for kind in obstacles:
            if not isinstance(kind, str) or not kind:
                raise ValueError(f'{label} obstacle {kind!r}: obstacle kinds must be '
                                 'non-empty strings')
            check_context_name(kind, f'{label}: obstacle kind')
        clean = {'iterations': _count(entry['iterations'], label), 'obstacles': {}}
        template = initial.for_kinds(tuple(sorted(obstacles)))
        for field in _BASE_FIELDS:
            clean[field] = _numbers(entry[field], np.shape(getattr(template, field)),
                                    f'{label} {field}')
        for kind, obstacle in obstacles.items():
            olabel = f'{label} obstacle {kind!r}'
            if not isinstance(obstacle, dict) or 'weights' not in obstacle:
                raise ValueError(f'{olabel} needs "iterations" and "weights"')
            clean['obstacles'][str(kind)] = {
                'iterations': _count(obstacle.get('iterations'), olabel),
                'weights': _numbers(obstacle['weights'], (4,), f'{olabel} weights')}
        weights = dataclasses.replace(
            template, obstacle={k: np.array(v['weights']) for k, v in clean['obstacles'].items()},
            **{f: clean[f] for f in _BASE_FIELDS})
        _check_in_box(weights, tuple(sorted(obstacles)), label)
        checked[str(name)] = clean
    return checked


def _check_in_box(weights, kinds, label):
    """Raise ValueError if ``weights`` lie outside the box C (naming the components)."""
    vector = weights.vector(kinds)
    low, high = weights.lower_bounds(kinds), weights.upper_bounds(kinds)
    outside = np.flatnonzero((vector < low - _BOX_TOLERANCE) | (vector > high + _BOX_TOLERANCE))
    if outside.size:
        details = ', '.join(f'component {i} = {vector[i]:g} not in [{low[i]:g}, {high[i]:g}]'
                            for i in outside[:5])
        raise ValueError(f'{label}: weights outside the box C ({details})')


def _numbers(values, shape, label):
    """Return finite float numbers of the given shape as plain Python (float or list)."""
    if any(isinstance(v, (bool, np.bool_)) for v in np.ravel(np.array(values, dtype=object))):
        raise ValueError(f'{label} must be numbers, got a boolean in {values!r}')
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{label} must be numbers, got {values!r}') from None
    if array.shape != tuple(shape):
        raise ValueError(f'{label} must have shape {tuple(shape)}, got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{label} contains NaN or infinite values')
    return array.tolist()


def _is_count(value):
    """Return whether ``value`` is an integer (an integral float counts, a bool does not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    return bool(np.isfinite(value)) and int(value) == value


def _count(value, label):
    """Return a non-negative integer iteration count or raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f'{label}: "iterations" must be an integer >= 0, got {value!r}')
    return value


def _name(value, what):
    """Return a non-empty string key."""
    if not isinstance(value, str) or not value:
        raise ValueError(f'{what} must be a non-empty string, got {value!r}')
    return value


def _copy(objects):
    """Return a deep copy of a plain store state."""
    return json.loads(json.dumps(to_plain(objects)))


def _now():
    """Return the current UTC time as an ISO 8601 string."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='milliseconds')


def _append_line(path, line):
    """Append one line durably; a torn last line (crash mid-append) stays a line of its own."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'ab+') as stream:
        stream.seek(0, os.SEEK_END)
        prefix = b''
        if stream.tell() > 0:
            stream.seek(-1, os.SEEK_END)
            if stream.read(1) != b'\n':
                prefix = b'\n'
        stream.write(prefix + line.encode() + b'\n')
        stream.flush()
        os.fsync(stream.fileno())
    fsync_dir(path.parent)
