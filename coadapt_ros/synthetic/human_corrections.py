"""Corrections like a person's: kinesthetic recordings drawn through waypoints, not from a model.

The simulated user (:mod:`coadapt_ros.synthetic.simulated_user`) answers with a blend of the
robot's own
trajectory and the adaptation under hidden weights: its corrections come from the reward model
the robot optimises and lie a short step from the robot's trajectory. A person's correction
does neither. This module makes corrections the way a person records one on Baxter in zero-G
mode, without the reward model:

* **Path.** The person moves the tool from the start to the goal through a few waypoints chosen
  by the preferred manner: *around* an obstacle (beside its safety sphere, on one side of the
  transfer, at about the centre's height) or *above* it (over its centre), lifting off the
  table after the start and lowering before the goal. The waypoints are joined by a
  shape-preserving (PCHIP) curve in arc length, which does not overshoot them; the curve is
  pushed outwards until the recorded tool path clears every obstacle's zone by ``clearance``.
* **Posture.** The person holds the arm in a posture of their own: the joints come from IK
  (the tool held as the robot holds it) seeded from, and pulled towards, the robot's
  configuration plus a smooth posture offset that is largest mid-movement: ``posture`` (an
  elbow swing of 0.4-0.9 rad at s0, e0 and w0, s0 and w0 one way and e0 the other, and a
  0.15-0.4 rad wrist roll at w2 by default, :func:`person_posture`) times
  ``b(s) + (1 - b(s)) ((1 - s) start + s release)``, ``b = sin^2(pi s)`` over the path's
  progress s. Where they take the arm (``start``, 0.3-0.6 of it) and release it
  (``release``, 0.3-0.6) the offset is smaller, so the recording starts and ends a few tenths
  of a radian from the robot's start and goal in joint space although the tool is where the
  robot's is. The same person holds the same posture for the same task in every situation
  (pass the same ``posture``). These follow real kinesthetic recordings on Baxter (offsets up
  to ~0.9 rad mid-movement, 0.74 rad from the start over s0, e0, w0, 0.47 from the goal).
* **Timing.** A rest at the start and at the end, one or two hesitations on the way, an
  uneven speed (a smooth random speed profile) and a lead or lag against an even pace give a
  recording of a person's length, 20-30 s at 100 Hz. Where the IK tracking would move a joint
  faster than the arm's velocity limits or accelerate it beyond what a person does, the
  person slows down there (:func:`within_limits`): the recording passes ``feedback_node``'s
  check of a person's correction.
* **Preparation**: the recording is resampled (by time) to the robot's T samples and its ends
  are eased onto the robot's start and goal (:func:`prepare`).

Against the robot's trajectory such a correction gives an error ``e`` of order 1 rad^2, like a
real one recorded on Baxter (e(0) ~ 1.2 rad^2), not the ~0.07 rad^2 of the simulated user.
"""

import dataclasses

import numpy as np
from scipy.interpolate import PchipInterpolator

from coadapt_ros.synthetic import simulated_user
from coadapt_ros.learning.feedback import ease_ends, HUMAN_ACCELERATION_LIMIT, learning_error
from coadapt_ros.util.resampling import interpolate, resample
from coadapt_ros.scene import Scene
from coadapt_ros.util.validation import (finite_float, finite_rows, finite_vector,
                                         is_integer_at_least)

#: Recording rate of Baxter's joint recorder (Hz).
RATE = 100.0
#: The person's posture difference, per unit: the elbow swung about the shoulder-wrist line
#: (s0 and w0 one way, e0 the other keeps the tool where it is), scaled by a random amount in
#: :data:`POSTURE_RANGE` (rad, mid-movement) of random sign.
POSTURE_PATTERN = (1.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0)
POSTURE_RANGE = (0.4, 0.9)
#: Range (rad, random sign) of the person's wrist roll (w2 about the tool axis; the real
#: recording differs from the imitation by 0.28 rad RMS at w2).
ROLL_RANGE = (0.15, 0.4)
#: Range of the person's lead or lag against an even pace (:func:`progress_profile`). The real
#: recording's tool path lies 0.14 m from the imitation's on average and 0.43 m at most
#: (clearing the bowl by 1 cm, so most of that is timing); an even pace gives 0.09 and 0.17 m.
SKEW_RANGE = (1.5, 3.0)
#: Largest joint change (rad) between consecutive IK samples of the path before the posture
#: pull is dropped for plain tracking from the previous sample.
MAX_JUMP = 0.2
#: Largest joint difference (rad) of the recording's last sample from the posture the person
#: releases the arm in (the one nearest to the goal plus their offset that puts the tool at
#: the goal's tool point); beyond it the IK tracking drifted into another branch of the arm
#: (elbow stretched, wrist bent) and the path is drawn again with a wider gap (if no gap
#: avoids the drift, the first collision-free drawing is kept).
BRANCH_GAP = 0.3
#: Pulls (share of the way per IK round) towards the person's posture, tried in turn until
#: the IK sample stays within :data:`MAX_JUMP` of the one before.
PULL_GAINS = (0.3, 0.1, 0.03)
PULL_ROUNDS = 3
#: Smallest cosine between the person's tool axis and the robot's at the same phase: the
#: person holds the object as the robot does (an IK solution that tilts it more is not taken).
MIN_UPRIGHT = float(np.cos(np.radians(10.0)))
#: Tool axis the person keeps (the carried object upright): the gripper pointing down.
TOOL_AXIS = (0.0, 0.0, -1.0)
#: Share of the arm's velocity limits and of ``HUMAN_ACCELERATION_LIMIT`` a recording keeps
#: below: where the IK tracking would move a joint faster, the person slows down.
LIMIT_SHARE = 0.9
#: Samples (at the recording rate) over which a person eases into and out of a slow-down.
SLOW_DOWN_SAMPLES = 41
#: Largest factor by which the rest of the movement speeds up to make up for a slow-down
#: (beyond it the recording grows longer).
MOST_SPEED_UP = 1.25


@dataclasses.dataclass(frozen=True)
class HumanCorrection:
    """One generated kinesthetic correction.

    Attributes
    ----------
    times : numpy.ndarray, shape (N,)
        Sample times (s) from 0, at :data:`RATE`.
    joints : numpy.ndarray, shape (N, 7)
        The recording: joint angles (rad) at ``times``.
    prepared : numpy.ndarray, shape (T, 7)
        The recording resampled to the robot's T samples with its ends eased onto the robot's
        start and goal (what the learner is given).
    tool_path : numpy.ndarray, shape (N, 3)
        Tool points of the recording (m).
    waypoints : numpy.ndarray, shape (W, 3)
        The tool waypoints the path was drawn through (m).
    manner : str
        ``'around'`` or ``'above'``.
    rests : tuple of (float, float)
        Start and stop times (s) of the rests and hesitations.
    clearance : float
        Smallest distance (m) of the recorded tool path to an obstacle's safety sphere.
    """

    times: np.ndarray
    joints: np.ndarray
    prepared: np.ndarray
    tool_path: np.ndarray
    waypoints: np.ndarray
    manner: str
    rests: tuple
    clearance: float

    @property
    def duration(self):
        """Return the recording's length (s)."""
        return float(self.times[-1] - self.times[0])


def prepare(joints, times, start, goal, n_steps):
    """Resample a recording to ``n_steps`` samples by time and ease its ends onto the robot's.

    Parameters
    ----------
    joints : array_like, shape (N, 7)
        The recording.
    times : array_like, shape (N,)
        Its strictly increasing sample times.
    start, goal : array_like, shape (7,)
        The robot's start and goal: the recording's ends are moved onto them smoothly
        (:func:`coadapt_ros.learning.ease_ends`), not by a jump at the first and last sample.
    n_steps : int
        Samples T of the robot's trajectory.

    Returns
    -------
    numpy.ndarray, shape (n_steps, 7)
    """
    out = resample(finite_rows(joints, 7, 'recording', min_rows=2), n_steps, times)
    return ease_ends(out, finite_vector(start, out.shape[1], 'start'),
                     finite_vector(goal, out.shape[1], 'goal'))


#: Joints of a posture change (the elbow swung about the shoulder-wrist line): the issue's
#: real recording is 0.74 rad from the robot's start over these.
POSTURE_JOINTS = (0, 2, 4)


def correction_statistics(joints, times, y_D, scene, kin):
    """Return how a recorded correction differs from the imitation (duration, offsets, RMS, error).

    Parameters
    ----------
    joints : array_like, shape (N, 7)
        The recording (rad), as recorded: its own start, goal and timing.
    times : array_like, shape (N,)
        Its strictly increasing sample times (s).
    y_D : array_like, shape (T, 7)
        The imitation of the scene's task; its ends are the robot's start and goal.
    scene : Scene
    kin : ArmKinematics

    Returns
    -------
    dict
        ``duration`` (s) and ``rate`` (Hz) of the recording; ``start_offset`` and
        ``goal_offset``: its first and last samples from the robot's start and goal, norm over
        s0, e0, w0 (rad, :data:`POSTURE_JOINTS`); then of the correction :func:`prepare` d to
        T samples with the robot's ends: ``rms`` (7,) per joint and ``error`` e (rad^2)
        against the imitation, ``tool_mean`` and ``tool_max`` (m), the distance of its tool
        path from the imitation's at equal times; ``clearance`` (m): the recording's own tool
        path's closest approach to a safety sphere (negative: inside).
    """
    y_D = finite_rows(y_D, 7, 'y_D')
    recording = finite_rows(joints, 7, 'the recording')
    times = np.asarray(times, dtype=float)
    if times.shape != (len(recording),):
        raise ValueError(f'times must have one entry per sample ({len(recording)}), got '
                         f'shape {times.shape}')
    prepared = prepare(recording, times, y_D[0], y_D[-1], len(y_D))
    posture = list(POSTURE_JOINTS)
    tool, tool_D = kin.fk(prepared), kin.fk(y_D)
    gap = np.linalg.norm(tool - tool_D, axis=1)
    duration = float(times[-1] - times[0])
    return {
        'duration': duration,
        'rate': (len(times) - 1) / duration if duration > 0 else float('nan'),
        'start_offset': float(np.linalg.norm((recording[0] - y_D[0])[posture])),
        'goal_offset': float(np.linalg.norm((recording[-1] - y_D[-1])[posture])),
        'rms': np.sqrt(np.mean((prepared - y_D) ** 2, axis=0)),
        'error': learning_error(prepared, y_D),
        'tool_mean': float(gap.mean()),
        'tool_max': float(gap.max()),
        'clearance': simulated_user.clearance(kin.fk(recording), scene),
    }


def waypoints(tool_start, tool_goal, obstacle, manner, clearance=0.03, lift=0.08, side=None):
    """Return the tool waypoints a person would draw around or above one obstacle.

    Parameters
    ----------
    tool_start, tool_goal : array_like, shape (3,)
        Tool points at the start and the goal (m).
    obstacle : Obstacle
        The sphere ``{O_k, d_k}`` to avoid.
    manner : {'around', 'above'}
        Pass beside the sphere (at the centre's height) or over its centre.
    clearance : float
        Gap (m) kept outside the sphere at the passing waypoint.
    lift : float
        Height (m) the tool is lifted after the start and before the goal.
    side : array_like, shape (2,), optional
        Horizontal direction to pass an obstacle ``'around'``; default: perpendicular to the
        transfer, towards the robot (-x), where the arm has room.

    Returns
    -------
    numpy.ndarray, shape (7, 3)
        Start, lifted start, approach, pass, depart, lifted goal, goal.
    """
    if manner not in simulated_user.MANNERS:
        raise ValueError(f'unknown manner {manner!r}; choose one of {simulated_user.MANNERS}')
    p0 = np.asarray(tool_start, dtype=float)
    p1 = np.asarray(tool_goal, dtype=float)
    centre, radius = obstacle.center, obstacle.radius
    along = p1[:2] - p0[:2]
    length = max(np.linalg.norm(along), 1e-9)
    along = along / length
    if side is None:
        side = np.array([-along[1], along[0]])
        side = side if side[0] <= 0 else -side
    side = np.asarray(side, dtype=float)
    side = side / np.linalg.norm(side)
    reach = radius + clearance
    # where the obstacle lies along the transfer, and how far before and after it the tool
    # approaches and departs (less when the obstacle stands near the start or the goal)
    share = float(np.clip((centre[:2] - p0[:2]) @ along / length, 0.0, 1.0))
    before = min(radius, 0.6 * share * length)
    after = min(radius, 0.6 * (1.0 - share) * length)
    if manner == 'around':
        height = max(centre[2], min(p0[2], p1[2]) + 0.5 * lift)
        beside = centre[:2] + side * reach
        pass_point = np.r_[beside, height]
        approach = np.r_[centre[:2] - along * before + 0.8 * side * reach, height]
        depart = np.r_[centre[:2] + along * after + 0.8 * side * reach, height]
        up = np.r_[0.0, 0.0, lift]
    else:
        top = centre[2] + reach
        pass_point = np.r_[centre[:2], top]
        approach = np.r_[centre[:2] - along * before, top]
        depart = np.r_[centre[:2] + along * after, top]
        up = np.r_[0.0, 0.0, max(lift, 0.8 * (top - min(p0[2], p1[2])))]
    lifted_start = p0 + up + 0.25 * np.r_[(approach - p0)[:2], 0.0]
    lifted_goal = p1 + up + 0.25 * np.r_[(depart - p1)[:2], 0.0]
    return np.array([p0, lifted_start, approach, pass_point, depart, lifted_goal, p1])


def draw_path(points, n_samples):
    """Return ``n_samples`` points of the PCHIP curve through ``points`` by arc length.

    Parameters
    ----------
    points : array_like, shape (W, 3)
        Waypoints, consecutive ones distinct.
    n_samples : int
        Output samples.

    Returns
    -------
    numpy.ndarray, shape (n_samples, 3)
    """
    points = np.asarray(points, dtype=float)
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    curve = PchipInterpolator(chord / chord[-1], points, axis=0)
    return curve(np.linspace(0.0, 1.0, n_samples))


def progress_profile(rng, duration_range=(20.0, 40.0), rest_range=(1.0, 3.0),
                     hesitations=(1, 2), rate=RATE, skew_range=SKEW_RANGE):
    """Return a person's progress along a path, sampled at ``rate``.

    Parameters
    ----------
    rng : numpy.random.Generator
    duration_range : (float, float)
        Range (s) of the whole recording's length.
    rest_range : (float, float)
        Range (s) of the rests at the start and the end.
    hesitations : (int, int)
        Smallest and largest number of pauses on the way.
    rate : float
        Samples per second.
    skew_range : (float, float)
        Range of the power ``g >= 1`` of the person's lead or lag (random which): the progress
        ``p`` becomes ``p ** g`` (late: slow to get going) or ``1 - (1 - p) ** g`` (early).

    Returns
    -------
    times : numpy.ndarray, shape (N,)
        Sample times (s) from 0.
    progress : numpy.ndarray, shape (N,)
        Non-decreasing, 0 during the first rest, 1 during the last.
    rests : tuple of (float, float)
        Rests and hesitations (start, stop) in seconds.
    """
    low, _ = _range(duration_range, 'duration_range')
    if not low > 0.0:
        raise ValueError(f'duration_range must be positive (s), got {duration_range!r}')
    if not finite_float(rate, 'rate') > 0.0:
        raise ValueError(f'rate must be a positive number of samples per second, got {rate!r}')
    _range(rest_range, 'rest_range')
    duration = rng.uniform(*duration_range)
    times = np.arange(int(round(duration * rate)) + 1) / rate
    first, last = rng.uniform(*rest_range, size=2)
    moving = (times > first) & (times < duration - last)
    # a smooth, uneven speed: a bell over the movement times random slow waves
    phase = np.clip((times - first) / (duration - first - last), 0.0, 1.0)
    speed = np.sin(np.pi * phase)
    for harmonic in (2, 3, 5):
        wave = np.sin(2 * np.pi * harmonic * phase + rng.uniform(0, 2 * np.pi))
        speed *= 1.0 + rng.uniform(0.15, 0.4) * wave
    rests = [(0.0, float(first))]
    count = rng.integers(hesitations[0], hesitations[1] + 1)
    for centre in np.sort(rng.uniform(0.25, 0.75, size=count)):
        length = rng.uniform(0.5, 2.0)
        middle = first + centre * (duration - first - last)
        pause = np.abs(times - middle) < length / 2
        ramp = np.clip((np.abs(times - middle) - length / 2) / 0.4, 0.0, 1.0)
        speed *= ramp  # slows into the pause and speeds up after it
        rests.append((float(times[pause][0]), float(times[pause][-1])))
    rests.append((float(duration - last), float(duration)))
    speed = np.where(moving, np.maximum(speed, 0.0), 0.0)
    progress = np.cumsum(speed)
    progress /= progress[-1]
    power = rng.uniform(*skew_range)
    progress = progress ** power if rng.random() < 0.5 else 1.0 - (1.0 - progress) ** power
    return times, progress, tuple(rests)


def other_posture(kin, configuration, offset, tool_axis=TOOL_AXIS, rounds=40):
    """Return a configuration with the same tool point reached from another arm posture.

    The configuration nearest to ``configuration + offset`` among those that put the tool at
    ``configuration``'s tool point, pointing along ``tool_axis``: alternately a step towards
    the posture and IK back onto the tool point (``rounds`` times).

    Parameters
    ----------
    kin : ArmKinematics
    configuration : array_like, shape (7,)
    offset : array_like, shape (7,)
        The person's posture difference (rad).
    tool_axis : array_like, shape (3,)

    Returns
    -------
    numpy.ndarray, shape (7,)
    """
    configuration = np.array(finite_vector(configuration, 7, 'configuration'))
    rest = kin.clip(configuration + finite_vector(offset, 7, 'posture offset'))
    return _toward(kin, kin.fk(configuration), configuration, rest, tool_axis, rounds)


def _toward(kin, target, q, rest, tool_axis, rounds, gain=0.5):
    """Return IK solutions for ``target`` moved ``rounds`` times towards ``rest``."""
    for _ in range(rounds):
        q, _ = kin.inverse(target, q + gain * (rest - q), tool_axis=tool_axis, rest_gain=0.0)
    return q


def person_posture(rng=None):
    """Return a person's posture offset (7,) (rad): an elbow swing and a wrist roll.

    :data:`POSTURE_PATTERN` times an amount in :data:`POSTURE_RANGE` of random sign, plus a
    wrist roll (w2) in :data:`ROLL_RANGE` of random sign. Draw it once per person and task and
    pass it to every :func:`human_correction` of theirs: a person repeats their posture.
    """
    rng = np.random.default_rng(rng)
    drawn = rng.choice((-1.0, 1.0)) * rng.uniform(*POSTURE_RANGE) * np.array(POSTURE_PATTERN)
    drawn[6] += rng.choice((-1.0, 1.0)) * rng.uniform(*ROLL_RANGE)
    return drawn


def human_correction(reference, scene, kin, manner, rng=None, kinds=None, clearance=0.02,
                     posture=None, start_range=(0.3, 0.6), release_range=(0.3, 0.6),
                     berth_range=(0.0, 0.02), lift_range=(0.02, 0.06),
                     duration_range=(20.0, 30.0),
                     ik_samples=120, rate=RATE):
    """Return a correction recorded the way a person would, for the robot's ``reference``.

    Parameters
    ----------
    reference : array_like, shape (T, 7)
        The robot's trajectory being corrected (its start, goal and T are used).
    scene : Scene
        Obstacles and table.
    kin : ArmKinematics
    manner : {'around', 'above'}
        How the person avoids the obstacles of ``kinds``.
    rng : numpy.random.Generator or int, optional
        Randomness (posture, side heights, timing); a seed is accepted.
    kinds : iterable of str, optional
        Obstacle kinds the manner is about (all by default); the obstacle nearest to the
        straight transfer is the one the waypoints go around or above.
    clearance : float
        Gap (m) the waypoints keep from the obstacle's safety sphere; the whole recorded tool
        path keeps a third of it from every sphere (or half the start's or goal's own gap,
        if smaller), and stays 2 cm above the table.
    posture : array_like, shape (7,), optional
        Posture offset (rad) of the person's arm mid-movement; drawn from ``rng`` by
        :func:`person_posture` by default.
    start_range : (float, float)
        Range of the share of the posture offset where the person takes the arm.
    release_range : (float, float)
        Range of the share of the offset left where they release the arm at the goal.
    berth_range : (float, float)
        Range (m) of the extra gap the person leaves beyond ``clearance`` at the pass (the
        real recording's tool path clears the bowl's zone by 1 cm).
    lift_range : (float, float)
        Range (m) of the lift off the table after the start and before the goal.
    duration_range : (float, float)
        Range (s) of the recording's length.
    ik_samples : int
        Points of the path solved by IK (the recording interpolates between them).
    rate : float
        Recording rate (Hz).

    Returns
    -------
    HumanCorrection

    Raises
    ------
    ValueError
        If the scene has no obstacle of ``kinds`` or no collision-free path is found.
    """
    try:
        rng = np.random.default_rng(rng)
    except (TypeError, ValueError):
        raise ValueError(f'rng must be a numpy Generator, a seed or None, got {rng!r}') from None
    y = finite_rows(reference, 7, 'reference', min_rows=2)
    if not isinstance(scene, Scene):
        raise ValueError(f'scene must be a Scene, got {type(scene).__name__}')
    if not callable(getattr(kin, 'fk', None)):
        raise ValueError(f'kin must be an ArmKinematics, got {type(kin).__name__}')
    if isinstance(kinds, str):
        raise ValueError(f'kinds must be a sequence of obstacle kinds, got the single string '
                         f'{kinds!r}')
    if manner not in simulated_user.MANNERS:
        raise ValueError(f'unknown manner {manner!r}; choose one of {simulated_user.MANNERS}')
    if not finite_float(clearance, 'clearance') > 0.0:
        raise ValueError(f'clearance must be a positive gap (m), got {clearance!r}')
    if posture is not None:
        posture = finite_vector(posture, 7, 'posture')
    for name, pair in (('start_range', start_range), ('release_range', release_range),
                       ('berth_range', berth_range), ('lift_range', lift_range)):
        if _range(pair, name)[0] < 0.0:
            raise ValueError(f'{name} must not be negative, got {pair!r}')
    if not is_integer_at_least(ik_samples, 2):
        raise ValueError(f'ik_samples must be an integer >= 2, got {ik_samples!r}')
    chosen = [o for o in scene.obstacles if kinds is None or o.kind in set(kinds)]
    if not chosen:
        raise ValueError(f'the scene has no obstacle of kinds {kinds} to correct around')
    ends = kin.fk(y[[0, -1]])
    mid = 0.5 * (ends[0] + ends[1])
    target = min(chosen, key=lambda o: np.linalg.norm(o.center[:2] - mid[:2]))
    drawn = person_posture(rng)
    posture = drawn if posture is None else posture  # drawn anyway: the same rest follows
    posture = np.asarray(posture, dtype=float)
    shares = (rng.uniform(*start_range), rng.uniform(*release_range))
    first_posture = other_posture(kin, y[0], shares[0] * posture, kin.pose(y[0])[:3, 2])
    last_posture = other_posture(kin, y[-1], shares[1] * posture, kin.pose(y[-1])[:3, 2])
    times, progress, rests = progress_profile(rng, duration_range, rate=rate)
    # the start or goal itself may stand close to a sphere: ask for what it allows
    required = min(clearance / 3, 0.5 * simulated_user.clearance(ends, scene))
    berth = rng.uniform(*berth_range)  # a person gives the object a wide berth
    lift = rng.uniform(*lift_range)
    gap = clearance
    drawn_clear = None
    for _ in range(8):
        points = waypoints(ends[0], ends[1], target, manner, gap + berth, lift=lift)
        fine = draw_path(points, ik_samples)
        joints = _track(kin, fine, y, posture, shares, first_posture)
        recording = _interpolate(joints, progress)
        tool = kin.fk(recording)
        margin = simulated_user.clearance(tool, scene)
        above_table = np.min(tool[:, 2]) >= scene.table.surface_height + 0.02
        # the arm ends in the posture the person releases it in, not in another IK branch
        released = np.max(np.abs(joints[-1] - last_posture)) <= BRANCH_GAP
        if margin >= required and above_table:
            drawn_clear = drawn_clear or (recording, tool, points, margin)
            if released:
                break
        gap += clearance
    else:
        if drawn_clear is None:
            raise ValueError(f'no collision-free correction {manner} the {target.kind} found')
        recording, tool, points, margin = drawn_clear  # the first clear one, drifted or not
    times, recording, rests = within_limits(kin, times, recording, rests)
    tool = kin.fk(recording)
    prepared = prepare(recording, times, y[0], y[-1], len(y))
    return HumanCorrection(times, recording, prepared, tool, points, manner, rests,
                           float(margin))


def within_limits(kin, times, joints, rests=(), rounds=12):
    """Return a recording re-timed so no joint moves faster than a person's arm can.

    Where a segment's speed exceeds :data:`LIMIT_SHARE` of the arm's velocity limit, or a
    sample's acceleration that share of ``HUMAN_ACCELERATION_LIMIT``, the pace there slows by
    the excess, eased over :data:`SLOW_DOWN_SAMPLES`; the rest of the movement (not the rests)
    speeds up evenly, by at most :data:`MOST_SPEED_UP`, so the recording keeps its length
    where it can. The path is the same; a recording within the limits is returned as it is.

    Parameters
    ----------
    kin : ArmKinematics
        Provides ``velocity_limits`` (7,) (rad/s).
    times : numpy.ndarray, shape (N,)
        Evenly spaced sample times (s).
    joints : numpy.ndarray, shape (N, 7)
    rests : sequence of (float, float)
        Rest intervals (s), moved with the re-timing.
    rounds : int
        Most re-timings (each removes most of the excess left).

    Returns
    -------
    times : numpy.ndarray, shape (M,)
        Sample times at the same spacing (M >= N).
    joints : numpy.ndarray, shape (M, 7)
    rests : tuple of (float, float)
    """
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d
    times = np.asarray(times, dtype=float)
    step = float(times[1] - times[0])
    out_times, warped = times, times   # the recording's time at each output sample
    out = np.asarray(joints, dtype=float)
    for _ in range(rounds):
        velocity = np.diff(out, axis=0) / step
        speed = np.max(np.abs(velocity) / kin.velocity_limits, axis=1)
        acceleration = np.abs(np.diff(velocity, axis=0)) / step
        change = np.max(acceleration, axis=1) / HUMAN_ACCELERATION_LIMIT
        excess = np.maximum(speed, np.maximum(np.r_[change, 0.0], np.r_[0.0, change]))
        if np.max(excess) <= LIMIT_SHARE:
            break
        slow = maximum_filter1d(np.maximum(excess / LIMIT_SHARE, 1.0), SLOW_DOWN_SAMPLES)
        slow = np.maximum(gaussian_filter1d(slow, SLOW_DOWN_SAMPLES / 7), 1.0)
        # time per output segment; the moving ones give back what the slow-down takes
        spent = step * slow
        moving = speed > 0.0
        left = out_times[-1] - out_times[0] - spent[~moving].sum()
        spent[moving] *= max(left / spent[moving].sum(), 1.0 / MOST_SPEED_UP)
        spent = out_times[0] + np.r_[0.0, np.cumsum(spent)]
        samples = int(np.ceil((spent[-1] - out_times[0]) / step - 1e-9)) + 1
        out_times = out_times[0] + step * np.arange(samples)
        warped = np.interp(out_times, spent, warped)
        out = interpolate(warped, times, joints)
    moved = tuple((float(np.interp(begin, warped, out_times)),
                   float(np.interp(end, warped, out_times))) for begin, end in rests)
    return out_times, out, moved


def _range(pair, name):
    """Return a ``(low, high)`` pair of finite floats with low <= high, or raise ValueError."""
    try:
        low, high = pair
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a pair (low, high), got {pair!r}') from None
    low, high = finite_float(low, f'{name} low'), finite_float(high, f'{name} high')
    if low > high:
        raise ValueError(f'{name} must be (low, high) with low <= high, got {pair!r}')
    return low, high


def _track(kin, path, reference, posture, shares, first):
    """Return IK solutions (M, 7) along a tool path, each seeded from the one before.

    Each is pulled towards the reference's configuration at the same phase plus the person's
    posture offset times ``b + (1 - b) ((1 - s) start + s release)``, ``b = sin^2(pi s)`` at
    the path's progress s, ``shares = (start, release)``: whole mid-movement.
    """
    start, release = shares
    solutions = np.empty((len(path), 7))
    phases = np.linspace(0.0, 1.0, len(reference))
    axes = kin.pose(reference)[:, :3, 2]  # the person keeps the tool as the robot holds it
    along = np.arange(len(path)) / max(len(path) - 1, 1)
    robots, tool_axes = interpolate(along, phases, reference), interpolate(along, phases, axes)
    q = first
    for index, point in enumerate(path):
        share, robot = along[index], robots[index]
        bump = np.sin(np.pi * share) ** 2
        offset = posture * (bump + (1.0 - bump) * ((1.0 - share) * start + share * release))
        axis = tool_axes[index] / np.linalg.norm(tool_axes[index])
        rest = kin.clip(robot + offset)

        def smooth(candidate):  # a person's arm never flips posture between samples,
            upright = kin.pose(candidate)[:3, 2] @ axis >= MIN_UPRIGHT  # nor tilts the tool
            return upright and np.max(np.abs(candidate - q)) <= MAX_JUMP
        for gain in PULL_GAINS:
            moved = _toward(kin, point, q, rest, axis, PULL_ROUNDS, gain=gain)
            if smooth(moved):
                break
        else:
            for tool_axis in (axis, None):
                moved, _ = kin.inverse(point, q, tool_axis=tool_axis, rest_gain=0.0)
                if np.max(np.abs(moved - q)) <= MAX_JUMP:
                    break
        q = moved
        solutions[index] = q
    return solutions


def _interpolate(joints, progress):
    """Return the joints (N, 7) at path ``progress`` (N,) from solutions at even progress."""
    grid = np.linspace(0.0, 1.0, len(joints))
    return interpolate(progress, grid, joints)
