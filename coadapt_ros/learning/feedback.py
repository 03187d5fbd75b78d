"""Feedback preparation: a person's correction brought onto the robot's trajectory's samples.

A correction arrives with its own length and timing (a person takes 20-30 s where the robot
takes 6-13 s, with rests and hesitations) and, recorded kinesthetically, its own start and
goal a few tenths of a radian from the robot's. The learner needs it on the robot's T samples:

* :func:`prepare_feedback` resamples it by time (:func:`coadapt_ros.util.resampling.resample`) and
  checks its ends against the robot's (:func:`check_endpoints`);
* :func:`ease_ends` moves its ends onto the robot's start and goal smoothly (minimum jerk over
  a share of the phase) instead of a jump at the first and last sample;
* :func:`align_feedback` retimes it by the progress along its tool path
  (:func:`tool_progress`), so that the person's pace does not enter the features.
"""

import numpy as np

from coadapt_ros.util.resampling import interpolate, minimum_jerk, resample
from coadapt_ros.util.validation import finite_float

#: Weight of the joint-space path length in :func:`tool_progress` (keeps the progress strictly
#: increasing where the arm moves but the tool does not, e.g. a posture change at rest).
PROGRESS_JOINT_SHARE = 1e-3
#: Feedback within this many rad of the adapted trajectory at every sample is that trajectory
#: sent back (a person's recording differs by its sensor noise, ~1e-3 rad): refused.
SAME_AS_ADAPTED = 1e-6
#: Share of the phase over which :func:`ease_ends` moves each end onto the robot's.
EASE_SHARE = 0.15
#: Largest joint acceleration (rad/s^2) of a person's correction, from second differences at
#: the recording rate: what feedback_node accepts by default and the generator's person keeps.
HUMAN_ACCELERATION_LIMIT = 50.0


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
    ybar = as_trajectory(feedback, 'feedback')
    y = as_trajectory(adapted, 'adapted trajectory')
    if ybar.shape != y.shape:
        raise ValueError(f'feedback has shape {ybar.shape} but the adapted trajectory has '
                         f'{y.shape}; resample the feedback first (prepare_feedback)')
    return float(np.mean(np.sum((ybar - y) ** 2, axis=1)))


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
    ybar = as_trajectory(feedback, 'feedback')
    y = as_trajectory(adapted, 'adapted trajectory')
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
        Strictly increasing sample times of the feedback (any unit and origin); evenly
        spaced if omitted.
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
    ybar = resample(as_trajectory(feedback, 'feedback'), len(adapted), times)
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
    q = as_trajectory(trajectory, 'trajectory')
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
    ybar = as_trajectory(feedback, 'feedback')
    y = as_trajectory(reference, 'reference trajectory')
    if ybar.shape[1] != y.shape[1]:
        raise ValueError(f'feedback has {ybar.shape[1]} joints, the reference {y.shape[1]}')
    own, target = tool_progress(ybar, kin), tool_progress(y, kin)
    return interpolate(target, own, ybar)


def ease_ends(feedback, start, goal, share=EASE_SHARE):
    """Return ``feedback`` with its ends moved smoothly onto ``start`` and ``goal``.

    The offset ``start - feedback[0]`` is added in full at the first sample and faded out by a
    minimum-jerk blend over the first ``share`` of the samples; likewise the goal's over the
    last ``share``. A person's recording that starts a few tenths of a radian from the robot's
    start thus joins it without a jump, and keeps its own posture in between.

    Parameters
    ----------
    feedback : array_like, shape (T, d)
    start, goal : array_like, shape (d,)
    share : float
        In (0, 0.5].

    Returns
    -------
    numpy.ndarray, shape (T, d)
    """
    ybar = as_trajectory(feedback, 'feedback')
    share = finite_float(share, 'share')
    if not 0.0 < share <= 0.5:
        raise ValueError(f'share must be in (0, 0.5], got {share!r}')
    phase = np.linspace(0.0, 1.0, len(ybar))
    fade_in = 1.0 - minimum_jerk(phase / share)            # 1 at the start, 0 after share
    fade_out = minimum_jerk((phase - 1.0 + share) / share)  # 0 until 1 - share, 1 at the end
    start_gap = np.asarray(start, dtype=float) - ybar[0]
    goal_gap = np.asarray(goal, dtype=float) - ybar[-1]
    return ybar + fade_in[:, None] * start_gap + fade_out[:, None] * goal_gap


def as_trajectory(values, name):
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
