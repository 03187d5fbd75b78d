"""Generate kinesthetic-like demonstrations of table-top transfers with Baxter's left arm.

No robot is at hand, so this stands in for a person guiding the arm in zero-G mode: the tool
starts just above the table on the left (x 0.6-0.9 m, y 0.4-0.65 m), is lifted 0.05-0.25 m
mid-way and set down near y = 0. Each recording is 5.8-13.2 s long at 100 Hz, and looks like a
person's rather than a planner's:

- long and variable rests at both ends (0.4-3 s), during which the hand settles slightly
  (a few mrad of slow drift, plus encoder noise) instead of standing perfectly still;
- slow ramps in and out of the rest: the arm first creeps (at 4-20 % of the full pace, for
  up to a quarter of the movement), then speeds up, and creeps again before it stops, so where
  a speed threshold cuts the rest shifts the phase of the whole demo;
- uneven speed (a slow random modulation of the pace) and 0-2 hesitations mid-way, where the
  person nearly stops and goes on;
- variation across demos of the end points, the lift height and where it peaks, a sideways bow,
  a slow wobble of the hand, the wrist roll and the arm posture
  (elbow and wrist) that the inverse kinematics starts from.

The tool path is turned into joints by sequential inverse kinematics on
:class:`~coadapt_ros.kinematics.ArmKinematics`, each solve warm-started at the previous one so
the joint path is continuous, with the gripper pointing down (tilted outwards only where the
arm cannot reach the table with it pointing straight down), then low-passed over 30 ms.
Demonstrations that come within 0.05 rad of a joint limit, exceed 60 % of a velocity limit,
jump between IK branches or accelerate a joint by more than 3 rad/s^2 are redrawn.

Command line: ``coadapt-generate-demos --output DIR [--count N] [--seed S]
[--storage mcap|sqlite3] [--csv]``; the CSVs are in the layout of Baxter's joint recorder with
the endpoint pose columns (``time,left_pos_x,...,left_ori_w,left_s0,...,right_gripper``).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from coadapt_ros.demonstrations import write_baxter_csv, write_joint_state_bag
from coadapt_ros.util.resampling import minimum_jerk

TABLE_Z = -0.1                   # table surface in the base frame (urdf/table.urdf)
START_X, START_Y = (0.6, 0.9), (0.4, 0.65)
GOAL_X, GOAL_Y = (0.6, 0.9), (-0.05, 0.1)
CLEARANCE = (0.02, 0.06)         # tool height above the table at both ends (m)
LIFT = (0.05, 0.25)              # extra height mid-way (m)
DURATION = (5.8, 13.2)           # whole recording (s), as in real table-top transfers
MOVING = (4.0, 9.5)              # of which the arm moves (s)
REST = 0.4                       # at least this long at rest at each end (s)
REST_END_MAX = 3.0               # at most this long at rest at each end (s)
CREEP = (0.04, 0.2)              # pace of the creep in and out of rest, share of the full pace
CREEP_SHARE = (0.0, 0.25)        # share of the movement spent creeping, at each end
RAMP = (0.1, 0.25)               # share of the movement over which the pace then rises / falls
END_SLOPE = (0.6, 1.0)           # path progress per unit pace at the ends, share of the mean
SETTLE = 0.001                   # rad/s: std of the drift of the hand at rest, per second
RATE = 100.0                     # Baxter's joint recorder (Hz)
ENCODER_NOISE = 5e-5             # rad, standard deviation of the recorded joint angles
LIMIT_MARGIN = 0.05              # rad kept from every position limit
SPEED_FRACTION = 0.6             # of each joint's velocity limit
MAX_ACCELERATION = 3.0           # rad/s^2 on every joint of the smoothed path
SMOOTHING_SAMPLES = 3.0          # standard deviation of the low-pass (samples)
DOWN = np.array([0.0, 0.0, -1.0])
#: Posture a person typically starts from: elbow up and out, gripper pointing down.
SEED_POSTURE = np.array([-0.4, -0.5, -0.1, 1.3, 0.1, 0.8, 0.0])


def _draw_parameters(rng):
    """Draw one demonstration's end points, shape, timing and pace."""
    duration = rng.uniform(*DURATION)
    moving = rng.uniform(MOVING[0], min(MOVING[1], duration - 2.0 * REST))
    spare = duration - moving - 2.0 * REST
    share = rng.beta(1.5, 1.5)                   # how the spare rest splits between the ends
    rest_start = REST + min(share * spare, REST_END_MAX - REST)
    rest_end = REST + min((1.0 - share) * spare, REST_END_MAX - REST)
    n_hesitations = int(rng.choice([0, 1, 1, 2]))
    return dict(
        start=np.array([rng.uniform(*START_X), rng.uniform(*START_Y),
                        TABLE_Z + rng.uniform(*CLEARANCE)]),
        goal=np.array([rng.uniform(*GOAL_X), rng.uniform(*GOAL_Y),
                       TABLE_Z + rng.uniform(*CLEARANCE)]),
        lift=rng.uniform(*LIFT),
        peak=rng.uniform(0.4, 0.6),              # phase of the highest point
        bow=rng.normal(0.0, 0.03),               # sideways bow of the path (m)
        end_slope=rng.uniform(*END_SLOPE),       # how much of the path a creep covers
        wobble=rng.normal(0.0, 0.004, size=(2, 3)),
        twist=rng.normal(0.0, 0.15),             # wrist roll about the gripper axis (rad)
        wobble_phase=rng.uniform(0.0, 2.0 * np.pi, size=(2, 3)),
        ramp_in=rng.uniform(*RAMP), ramp_out=rng.uniform(*RAMP),
        creep_in=rng.uniform(*CREEP), creep_out=rng.uniform(*CREEP),
        creep_in_share=rng.uniform(*CREEP_SHARE), creep_out_share=rng.uniform(*CREEP_SHARE),
        pace=rng.normal(0.0, 0.2, size=3),       # slow modulation of the pace (log scale)
        pace_phase=rng.uniform(0.0, 2.0 * np.pi, size=3),
        hesitations=[(rng.uniform(0.25, 0.75), rng.uniform(0.5, 0.95),
                      rng.uniform(0.02, 0.05)) for _ in range(n_hesitations)],
        settle=rng.normal(0.0, SETTLE, size=(2, 7)) * np.array([[rest_start], [rest_end]]),
        rest_start=rest_start, rest_end=rest_end, moving=moving,
        posture=SEED_POSTURE + rng.normal(0.0, [0.1, 0.05, 0.2, 0.05, 0.2, 0.05, 0.1]))


def pace_profile(params, n_samples):
    """Return the progress 0 -> 1 along the path over the moving part, sampled evenly in time.

    The pace (progress per unit time) starts with a creep (a slow pace, ``creep_in`` of the
    full one, for ``creep_in_share`` of the movement), rises to the full pace over
    ``ramp_in``, and mirrors that at the end; it is modulated by a slow random factor and dips
    at each hesitation; the progress is its normalised integral. The creeps are what a fixed
    rest threshold keeps for some recordings and cuts for others.

    Parameters
    ----------
    params : dict
        As drawn by :func:`_draw_parameters`.
    n_samples : int
        Samples over the moving part.

    Returns
    -------
    ndarray, shape (n_samples,)
        Non-decreasing, 0 at the first sample and 1 at the last.
    """
    tau = np.linspace(0.0, 1.0, n_samples)
    onset = 0.02                                      # share of the movement to reach a creep

    def end(t, creep, share, ramp):
        return creep * minimum_jerk(t / onset) + (1.0 - creep) * minimum_jerk((t - share) / ramp)

    pace = (end(tau, params['creep_in'], params['creep_in_share'], params['ramp_in']) *
            end(1.0 - tau, params['creep_out'], params['creep_out_share'], params['ramp_out']))
    modulation = sum(a * np.sin((k + 1) * np.pi * tau + phi) for k, (a, phi) in
                     enumerate(zip(params['pace'], params['pace_phase'])))
    pace = pace * np.exp(modulation)
    for centre, depth, width in params['hesitations']:
        pace = pace * (1.0 - depth * np.exp(-0.5 * ((tau - centre) / width) ** 2))
    progress = np.concatenate([[0.0], np.cumsum(0.5 * (pace[1:] + pace[:-1]))])
    return progress / progress[-1]


def tool_path(params, progress):
    """Return the tool points along the path at the given progress values.

    Parameters
    ----------
    params : dict
        As drawn by :func:`_draw_parameters`.
    progress : ndarray, shape (N,)
        Progress 0 -> 1 along the path (see :func:`pace_profile`).

    Returns
    -------
    points : ndarray, shape (N, 3)
    across : ndarray, shape (N,)
        Sideways progress 0 -> 1 (used to blend the tool axis and the wrist roll); its slope
        is ``end_slope`` of the mean at both ends, so the creeps of the pace move the tool.
    """
    u = np.asarray(progress, dtype=float)
    start, goal = params['start'], params['goal']
    across = u - (1.0 - params['end_slope']) * np.sin(2.0 * np.pi * u) / (2.0 * np.pi)
    points = start + np.outer(across, goal - start)
    direction = (goal - start)[:2] / np.linalg.norm((goal - start)[:2])
    sideways = np.array([-direction[1], direction[0], 0.0])
    envelope = np.sin(np.pi * u)                      # zero at both ends: ends stay put
    points += np.outer(params['bow'] * envelope, sideways)
    warp = u ** (np.log(0.5) / np.log(params['peak']))  # peak of the hump at u = peak
    points[:, 2] += params['lift'] * np.sin(np.pi * warp) ** 2
    for k in range(2):                                # a slow wobble of the hand
        wave = np.sin((k + 2) * np.pi * u[:, None] + params['wobble_phase'][k])
        points += (envelope ** 2)[:, None] * params['wobble'][k] * wave
    return points, across


def _reachable_axis(kin, target, q_seed):
    """Tool axis to request at ``target``: straight down if reachable, else tilted outwards."""
    q, ok = kin.inverse(target, q_seed, tool_axis=DOWN, max_iter=100)
    z_tool = kin.pose(q)[:3, 2]
    if ok and z_tool @ DOWN > 0.999:
        return DOWN.copy(), q
    # the compromise axis IK found is feasible; tilt a little further to stay clear of it
    tilt = np.arccos(np.clip(z_tool @ DOWN, -1.0, 1.0)) * 1.15 + 0.02
    outward = z_tool[:2] / max(np.linalg.norm(z_tool[:2]), 1e-9)
    axis = np.array([np.sin(tilt) * outward[0], np.sin(tilt) * outward[1], -np.cos(tilt)])
    q, ok = kin.inverse(target, q, tool_axis=axis, max_iter=100)
    return axis, q


def _joint_path(kin, points, progress, posture):
    """Sequential IK along ``points`` (N, 3); return (N, 7) joints or None on failure."""
    axis_start, q = _reachable_axis(kin, points[0], posture)
    axis_goal, _ = _reachable_axis(kin, points[-1], q)
    path = np.empty((len(points), kin.n_joints))
    for i, (point, blend) in enumerate(zip(points, progress)):
        axis = (1.0 - blend) * axis_start + blend * axis_goal
        axis /= np.linalg.norm(axis)
        q, ok = kin.inverse(point, q, tool_axis=axis, max_iter=60)
        # a solve that gave up the axis switches branch: reject rather than kink
        if not ok or kin.pose(q)[:3, 2] @ axis < 0.995:
            return None
        path[i] = q
    return path


def _smooth(joints):
    """Low-pass a joint path (N, 7) so IK's stop-at-tolerance steps do not show as jitter.

    A Gaussian of 3 samples (30 ms at 100 Hz) moves the tool by well under a millimetre; the
    ends are padded with their own values, i.e. with the rest postures.
    """
    from scipy.ndimage import gaussian_filter1d
    return gaussian_filter1d(joints, SMOOTHING_SAMPLES, axis=0, mode='nearest')


def _acceptable(kin, raw, smooth, rate):
    """Whether a joint path keeps clear of the limits, is slow enough and has no jumps."""
    if np.any(smooth < kin.lower + LIMIT_MARGIN) or np.any(smooth > kin.upper - LIMIT_MARGIN):
        return False
    # an IK branch switch is a jump between consecutive raw solutions
    raw_speed = np.abs(np.diff(raw, axis=0)) * rate
    if np.any(raw_speed > SPEED_FRACTION * kin.velocity_limits):
        return False
    accel = np.abs(np.diff(smooth, 2, axis=0)) * rate ** 2
    return bool(np.all(accel < MAX_ACCELERATION))


def generate_demonstration(kin, rng, rate=RATE, max_attempts=50):
    """Generate one demonstration.

    Parameters
    ----------
    kin : ArmKinematics
        Baxter's left arm.
    rng : numpy.random.Generator
    rate : float
        Sampling rate (Hz).
    max_attempts : int
        Redraws allowed when a drawn movement is rejected.

    Returns
    -------
    times : ndarray, shape (N,)
        Seconds from the start of the recording.
    positions : ndarray, shape (N, 7)
        Recorded joint angles (rad), with encoder noise, at rest at both ends.
    """
    for _ in range(max_attempts):
        params = _draw_parameters(rng)
        n_moving = int(round(params['moving'] * rate))
        points, across = tool_path(params, pace_profile(params, n_moving))
        raw = _joint_path(kin, points, across, params['posture'])
        if raw is None:
            continue
        # a slow wrist twist about the gripper axis, which leaves the tool point in place
        raw[:, 6] += params['twist'] * across
        joints = _smooth(raw)
        if not _acceptable(kin, raw, joints, rate):
            continue
        n_start = int(round(params['rest_start'] * rate))
        n_end = int(round(params['rest_end'] * rate))
        # the hand settles while at rest: a slow drift that ends (starts) at the movement
        settle_in = 1.0 - minimum_jerk(np.arange(n_start) / n_start)
        settle_out = minimum_jerk(np.arange(1, n_end + 1) / n_end)
        positions = np.vstack([joints[0] + np.outer(settle_in, params['settle'][0]), joints,
                               joints[-1] + np.outer(settle_out, params['settle'][1])])
        positions = positions + rng.normal(0.0, ENCODER_NOISE, positions.shape)
        times = np.arange(positions.shape[0]) / rate
        return times, positions
    raise RuntimeError(f'no acceptable demonstration in {max_attempts} attempts')


def generate_demonstrations(count, seed=0, kin=None, rate=RATE):
    """Generate ``count`` demonstrations reproducibly from ``seed``.

    Parameters
    ----------
    count : int
        Number of demonstrations (>= 1).
    seed : int
        Seed of the random generator.
    kin : ArmKinematics, optional
        Default ``ArmKinematics.baxter_left()``.
    rate : float
        Sampling rate (Hz).

    Returns
    -------
    list of (times (N_i,), positions (N_i, 7))
    """
    if int(count) != count or count < 1:
        raise ValueError(f'count must be a positive integer, got {count!r}')
    if kin is None:
        from coadapt_ros.kinematics import ArmKinematics
        kin = ArmKinematics.baxter_left()
    rng = np.random.default_rng(seed)
    return [generate_demonstration(kin, rng, rate) for _ in range(int(count))]


def _endpoint_poses(kin, positions):
    """Tool poses (N, 7): position and quaternion (x, y, z, w), as Baxter's recorder writes."""
    from scipy.spatial.transform import Rotation
    poses = kin.pose(positions)
    return np.hstack([poses[:, :3, 3], Rotation.from_matrix(poses[:, :3, :3]).as_quat()])


def write_demonstrations(demos, output, storage='mcap', csv=False, joint_names=None,
                         start_time=1.7e9):
    """Write demonstrations as ``demo_NNN`` rosbag2 folders (and CSVs) under ``output``.

    Parameters
    ----------
    demos : list of (times, positions)
    output : str or Path
        Folder to fill (created if missing); existing ``demo_NNN`` entries are refused.
    storage : {'mcap', 'sqlite3'}
    csv : bool
        Also write ``demo_NNN.csv`` in the Baxter joint-recorder layout, with the endpoint pose
        columns of the left tool (from the kinematics).
    joint_names : sequence of str, optional
        Default Baxter's left arm joints.
    start_time : float
        Wall-clock time of the first recording (s since the epoch); one per minute after.

    Returns
    -------
    list of Path
        The written bag folders.
    """
    from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
    names = BAXTER_LEFT_JOINTS if joint_names is None else tuple(joint_names)
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    written = []
    kin = None
    if csv:
        from coadapt_ros.kinematics import ArmKinematics
        kin = ArmKinematics.baxter_left()
    for i, (times, positions) in enumerate(demos):
        bag = output / f'demo_{i:03d}'
        write_joint_state_bag(bag, times, positions, names, storage=storage,
                              start_time=start_time + 60.0 * i)
        if csv:
            write_baxter_csv(output / f'demo_{i:03d}.csv', times, positions, names,
                             endpoint=_endpoint_poses(kin, positions))
        written.append(bag)
    return written


def main(argv=None):
    """Run the ``coadapt-generate-demos`` command."""
    parser = argparse.ArgumentParser(
        prog='coadapt-generate-demos',
        description='Generate table-top transfer demonstrations of the left arm as rosbag2 '
                    'recordings of /joint_states.')
    parser.add_argument('--output', required=True, type=Path, help='folder to write into')
    parser.add_argument('--count', type=int, default=30, help='number of demonstrations')
    parser.add_argument('--seed', type=int, default=0, help='random seed')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--csv', action='store_true',
                        help="also write Baxter joint-recorder CSV files")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error('--count must be at least 1')
    demos = generate_demonstrations(args.count, args.seed)
    try:
        bags = write_demonstrations(demos, args.output, args.storage, args.csv)
    except ValueError as err:
        parser.exit(2, f'coadapt-generate-demos: error: {err}\n')
    print(f'wrote {len(bags)} demonstrations to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
