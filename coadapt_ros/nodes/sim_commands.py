"""sim_node's command checking: when a trajectory starts, and whether the arm may follow it.

Like a trajectory controller with limits, every command is checked before anything moves: the
position and velocity limits at its points, along its segments and on the cubic between
points with velocities, the approach from the arm's state (``start_mode=move``) against the
safety zones, and its ``header.stamp`` against sim_node's clock (:func:`start_delay`).
"""

import numpy as np

from coadapt_ros.kinematics import approach_time, BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions as cv
from coadapt_ros.nodes.pybullet_sim import TrajectoryPlan
from coadapt_ros.scene import Table
from trajectory_msgs.msg import JointTrajectory

JOINT_NAMES = list(BAXTER_LEFT_JOINTS)
#: Shortest start_mode=move approach (s): a joint-space line (or cubic) at constant speed.
APPROACH_MIN_DURATION = 0.5
#: Above this many seconds a clock reads like system (Unix) time, below like simulated time
#: counted from 0 (1e8 s is 1973).
SYSTEM_TIME_FLOOR = 1e8


def joint_name(index):
    """Return the name of joint ``index`` (None for None)."""
    return None if index is None else JOINT_NAMES[index]


def stamp_nanoseconds(stamp):
    """Return a builtin_interfaces/Time as integer nanoseconds (negative seconds allowed)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _clock_hint(stamp, now):
    """Return a sentence when ``stamp`` and ``now`` (s) look like two different clocks.

    A time above :data:`SYSTEM_TIME_FLOOR` looks like system (Unix) time, one below it like
    simulated time counted from 0; one of each means the clocks differ.
    """
    if now <= 0.0:
        return (" sim_node's clock reads 0: it runs with use_sim_time and no /clock has come "
                'yet')
    if (stamp > SYSTEM_TIME_FLOOR) == (now > SYSTEM_TIME_FLOOR):
        return ''
    kinds = ('simulated time', 'system time')
    return (f' The clocks differ: the stamp looks like {kinds[stamp > SYSTEM_TIME_FLOOR]} and '
            f"sim_node's clock like {kinds[now > SYSTEM_TIME_FLOOR]} (use_sim_time set on one "
            'side only?).')


def start_delay(stamp, now, late_tolerance, max_start_delay):
    """Return how long after ``now`` a trajectory stamped ``stamp`` starts (s), or raise.

    Parameters
    ----------
    stamp : int
        Its ``header.stamp`` in nanoseconds; 0 means "start on receipt".
    now : int
        sim_node's ROS clock in nanoseconds.
    late_tolerance : float
        A stamp at most this (s) in the past starts now, with its times as given.
    max_start_delay : float
        The furthest ahead (s) a stamp may be.

    Returns
    -------
    float
        0.0 to start now (a zero stamp, or one late by at most ``late_tolerance``), else the
        delay (s) until the stamp.

    Raises
    ------
    ValueError
        If the stamp is more than ``late_tolerance`` in the past (starting mid-way would move
        along something other than what was verified from its start) or more than
        ``max_start_delay`` ahead (almost certainly a clock mix-up); the reason says by how
        much, whether the clocks look different, and that a zero stamp starts on receipt.
    """
    if stamp == 0:
        return 0.0
    delay = (stamp - now) * 1e-9
    hint = _clock_hint(stamp * 1e-9, now * 1e-9)
    times = f"header.stamp {stamp * 1e-9:.3f} s, sim_node's clock {now * 1e-9:.3f} s"
    if delay < -late_tolerance:
        raise ValueError(
            f'the trajectory is {-delay:.3f} s late ({times}; late_tolerance '
            f'{late_tolerance:g} s): a late command moves nothing; stamp it 0 to start on '
            f'receipt.{hint}')
    if delay > max_start_delay:
        raise ValueError(
            f'the trajectory starts {delay:.3f} s ahead ({times}), more than max_start_delay '
            f'{max_start_delay:g} s: almost certainly a clock mix-up; stamp it 0 to start on '
            f'receipt.{hint}')
    return max(delay, 0.0)


class CommandChecks:
    """SimNode's checks of a command against the arm's limits, state and scene (a mixin)."""

    def _velocities(self, msg):
        """Return the points' velocities (T, 7) ordered by name if every point has them."""
        if not msg.points or any(len(p.velocities) == 0 for p in msg.points):
            return None
        shadow = JointTrajectory(joint_names=msg.joint_names)
        for point in msg.points:
            shadow.points.append(type(point)(positions=point.velocities,
                                             time_from_start=point.time_from_start))
        return cv.trajectory_from_msg(shadow, JOINT_NAMES)[1]

    def _plan(self, times, positions, velocities, current=None):
        """Check a command from the arm's state; return its plan, approach and teleport.

        Parameters
        ----------
        times : ndarray, shape (N,)
        positions : ndarray, shape (N, 7)
        velocities : ndarray, shape (N, 7) or None
        current : ndarray, shape (7,), optional
            The arm's state it starts from (default: where the arm is now).

        Returns
        -------
        plan : TrajectoryPlan
        approach : float
            Duration (s) of the start_mode=move approach in front of it (0: none).
        teleport : ndarray, shape (7,) or None
            Where start_mode=teleport puts the arm when it starts (None: no teleport). Nothing
            is moved here.

        Raises
        ------
        ValueError
            If the command is refused (the reason).
        """
        current = self.sim.positions() if current is None else np.asarray(current)
        approach = 0.0
        teleport = None
        if times[0] == 0.0 and np.max(np.abs(positions[0] - current)) > self.start_tolerance:
            if self.start_mode == 'reject':
                raise ValueError('the first point (at 0 s) is '
                                 f'{np.max(np.abs(positions[0] - current)):.3f} rad away '
                                 'from the arm; publish sim/set_joints first or give it a '
                                 'time > 0')
            if self.start_mode == 'teleport':
                teleport = current = positions[0]
            else:
                approach = approach_time(current, positions[0], self.sim.velocity_limits,
                                         self.approach_speed, APPROACH_MIN_DURATION)
        if times[0] == 0.0 and approach == 0.0 and teleport is None:
            # within start_tolerance of the arm: the plan starts where the arm is (a jump to
            # the first point in one physics step would be an unchecked, unbounded speed)
            positions = np.vstack([current, positions[1:]])
        if times[0] > 0.0 or approach > 0.0:
            times = np.concatenate([[0.0], times + approach])
            positions = np.vstack([current, positions])
            if velocities is not None:
                velocities = np.vstack([np.zeros(len(JOINT_NAMES)), velocities])
        self._check_speeds(times, positions, velocities)
        plan = TrajectoryPlan(times, positions, velocities)
        if velocities is not None:
            self._check_between(plan)
        if approach > 0.0:  # as followed: a line, or a cubic into a first-point velocity
            self._check_approach(plan.positions_at(np.linspace(0.0, approach, 200)))
        return plan, approach, teleport

    def _over_speed(self, speed):
        """Return (row, joint) of the largest ``speed`` (rad/s, (R, J)) over its limit, or None.

        The limit is the URDF velocity limit plus ``velocity_tolerance``.
        """
        ratio = np.abs(speed) / (self.sim.velocity_limits * (1.0 + self.velocity_tolerance))
        row, joint = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        return (row, joint) if ratio[row, joint] > 1.0 else None

    def _check_speeds(self, times, positions, velocities):
        """Raise ValueError if a segment or a point velocity exceeds the velocity limits."""
        if len(times) > 1:
            speed = np.abs(np.diff(positions, axis=0)) / np.diff(times)[:, None]
            worst = self._over_speed(speed)
            if worst is not None:
                segment, joint = worst
                raise ValueError(
                    f'segment {segment} ({times[segment]:.3f}-{times[segment + 1]:.3f} s, '
                    'counting the start from the current state) moves '
                    f'{JOINT_NAMES[joint]} at {speed[segment, joint]:.3f} '
                    f'rad/s, over its limit {self.sim.velocity_limits[joint]:.3f} rad/s')
        worst = None if velocities is None else self._over_speed(velocities)
        if worst is not None:
            point, joint = worst
            raise ValueError(f'point {point} asks {JOINT_NAMES[joint]} for '
                             f'{velocities[point, joint]:.3f} rad/s, over its limit '
                             f'{self.sim.velocity_limits[joint]:.3f} rad/s')

    def _check_between(self, plan):
        """Raise ValueError if the cubic between the points leaves the limits.

        With point velocities the arm follows a cubic through them, which can overshoot the
        points (beyond the position limits) and move faster than the points' velocities and
        the segments' means (beyond the velocity limits); its exact extremes are checked.
        """
        low, high, speed = plan.extremes()
        below = low < self.sim.lower - self.limit_tolerance
        above = high > self.sim.upper + self.limit_tolerance
        if np.any(below | above):
            segment, joint = np.argwhere(below | above)[0]
            value = low[segment, joint] if below[segment, joint] else high[segment, joint]
            raise ValueError(
                f'between points {segment} and {segment + 1} (counting the start from the '
                'current state), the cubic through the given velocities takes '
                f'{JOINT_NAMES[joint]} to {value:.4f} rad, outside '
                f'[{self.sim.lower[joint]:.4f}, {self.sim.upper[joint]:.4f}]')
        worst = self._over_speed(speed)
        if worst is not None:
            segment, joint = worst
            raise ValueError(
                f'between points {segment} and {segment + 1} (counting the start from the '
                'current state), the cubic through the given velocities moves '
                f'{JOINT_NAMES[joint]} at up to {speed[segment, joint]:.3f} rad/s, over its '
                f'limit {self.sim.velocity_limits[joint]:.3f} rad/s')

    def _check_approach(self, rows):
        """Raise ValueError if the approach ``rows`` (N, 7) takes the tool into a zone.

        The rows are the plan from the arm to the first point as it is followed: the
        joint-space line, or, with point velocities, the cubic into the first point's.
        """
        tool = self.kin.fk(rows)
        for key, obstacle in zip(self.tracker.keys, self.tracker.obstacles):
            gap = np.linalg.norm(tool - obstacle.center, axis=1) - obstacle.radius
            if np.min(gap) < -self.zone_tolerance:
                raise ValueError(
                    'start_mode=move: the approach from the arm to the first point (at 0 s) would '
                    f'take the tool point {-np.min(gap):.3f} m into {key[0]}/{key[1]}\'s zone; '
                    'start the trajectory where the arm is')
        low = float(np.min(tool[:, 2]))
        if low < Table().surface_height:
            raise ValueError('start_mode=move: the approach from the arm to the first point would '
                             f'take the tool point below the table surface (z = {low:.3f} m)')
