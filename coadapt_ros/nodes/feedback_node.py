"""Feedback node: checks a user's corrected trajectory and hands it on at the model's length.

Topics and services (relative names)
------------------------------------
- in ``feedback/trajectory`` (trajectory_msgs/JointTrajectory, reliable): a correction of any
  length and timing; the 7 joints in any order (no others). Times must increase strictly, or
  all be zero (then the points count as evenly spaced over ``duration``). The header is not
  read: joint positions need no frame, and the times are ``time_from_start``.
- in ``joint_states`` (sensor_msgs/JointState): recorded between ``feedback/start`` and
  ``feedback/stop`` (std_srvs/Trigger), the kinesthetic way of giving feedback; the rest at both
  ends is trimmed. A capture that is rejected is kept, not lost: ``feedback/stop`` called again
  checks it again (with the parameters as they are then, e.g. after changing the one its
  reason names); ``feedback/start`` discards it and records anew.
- out ``feedback/accepted`` (JointTrajectory, reliable, volatile so a restarted learner never
  learns the same correction twice): ``n_steps`` points evenly spaced in time.
- out ``feedback/status`` (std_msgs/String JSON): ``accepted``, ``rejected``, ``recording``.
  ``accepted`` says who heard it: ``readers``, the nodes subscribed to ``feedback/accepted``,
  and ``learners``, those of them that are not bag recorders (:data:`RECORDERS`), with a
  ``warning`` when there is none: the feedback is then recorded at most, not learned.

A feedback trajectory has at most ``max_points`` points (one hour at 100 Hz by default; checked
before any point is read).

A correction must be one a person could have given: within the joint limits, no segment faster
than the velocity limits (times as given, ``velocity_margin``), no acceleration over
``acceleration_limit``, and the tool point never below the table surface
(``table_tolerance``). Anything else is rejected with the reason,
before it reaches the learner: one absurd feedback must not wipe the learned preferences.
"""

import sys
import threading

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from coadapt_ros.demonstrations import trim_rest
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.learning.feedback import HUMAN_ACCELERATION_LIMIT
from coadapt_ros.nodes import conversions, parameters, runtime
from coadapt_ros.nodes.contract_node import ContractNode
from coadapt_ros.util.resampling import resample
from coadapt_ros.scene import Table


#: Node names of recorders: subscribers of feedback/accepted that record it but learn nothing.
RECORDERS = ('bag_recorder', 'rosbag2_recorder')

#: Shortest time base (s) of an acceleration estimate: a 100 Hz recorder's period.
MIN_ACCELERATION_BASE = 0.01


def check_humanly_possible(kin, times, positions, *, velocity_margin=1.01,
                           acceleration_limit=HUMAN_ACCELERATION_LIMIT, table_height=-0.1,
                           table_tolerance=0.005):
    """Raise ValueError naming why a correction cannot have come from a person.

    Parameters
    ----------
    kin : ArmKinematics
    times : ndarray, shape (N,)
        Strictly increasing (s).
    positions : ndarray, shape (N, 7)
    velocity_margin : float
        Segment speeds up to this multiple of the velocity limits are accepted.
    acceleration_limit : float
        Largest joint acceleration (rad/s^2), from second differences of the samples as given
        (each over at least :data:`MIN_ACCELERATION_BASE` s, so stamp jitter does not count).
    table_height : float
        Height of the table surface in the base frame (m).
    table_tolerance : float
        How far (m) the tool point may appear below the surface (sensor noise).
    """
    steps = np.diff(times)
    speed = np.abs(np.diff(positions, axis=0)) / steps[:, None] / kin.velocity_limits
    segment, joint = np.unravel_index(int(np.argmax(speed)), speed.shape)
    if speed[segment, joint] > velocity_margin:
        raise ValueError(f'segment {segment} ({times[segment]:.3f}-{times[segment + 1]:.3f} s) '
                         f'moves {kin.joint_names[joint]} at {speed[segment, joint]:.1f}x its '
                         'velocity limit: not a correction a person could give')
    if len(times) > 2:
        velocity = np.diff(positions, axis=0) / steps[:, None]
        middle = np.maximum(0.5 * (times[2:] - times[:-2]), MIN_ACCELERATION_BASE)
        acceleration = np.abs(np.diff(velocity, axis=0)) / middle[:, None]
        point, joint = np.unravel_index(int(np.argmax(acceleration)), acceleration.shape)
        if acceleration[point, joint] > acceleration_limit:
            raise ValueError(f'point {point + 1} ({times[point + 1] - times[0]:.3f} s after '
                             f'the first) accelerates {kin.joint_names[joint]} at '
                             f'{acceleration[point, joint]:.1f} rad/s^2 (acceleration_limit '
                             f'{acceleration_limit}): not a correction a person could give')
    low = kin.fk(positions)[:, 2]
    if np.min(low) < table_height - table_tolerance:
        point = int(np.argmin(low))
        raise ValueError(f'point {point} ({times[point] - times[0]:.3f} s after the first) '
                         f'puts the tool {table_height - low[point]:.3f} m below the table '
                         'surface: the arm cannot have been there')


def check_limits(kin, positions, tolerance):
    """Raise ValueError naming the first point and joints outside ``kin``'s limits.

    Parameters
    ----------
    kin : ArmKinematics
    positions : ndarray, shape (N, 7)
    tolerance : float
        Allowed excess (rad) over each limit.
    """
    outside = (positions < kin.lower - tolerance) | (positions > kin.upper + tolerance)
    if np.any(outside):
        point = int(np.argmax(outside.any(axis=1)))
        joints = [kin.joint_names[j] for j in np.flatnonzero(outside[point])]
        raise ValueError(f'point {point} is outside the joint limits at {", ".join(joints)}')


class _Capture:
    """joint_states samples recorded between feedback/start and feedback/stop (bounded)."""

    def __init__(self, max_samples):
        self.samples = []        # (time, positions (7,))
        self.max_samples = int(max_samples)
        self.invalid = 0
        self.dropped = 0

    def add(self, stamp, q):
        """Keep one sample; return False (and count it) once the capture is full."""
        if len(self.samples) >= self.max_samples:
            self.dropped += 1
            return self.dropped > 1  # False only the first time: one report
        self.samples.append((stamp, q))
        return True

    def add_invalid(self):
        """Count an unusable message; return True for the first one."""
        self.invalid += 1
        return self.invalid == 1

    def notes(self):
        """Return what was ignored, for the stop service's answer."""
        return dict(samples=len(self.samples), invalid_ignored=self.invalid,
                    dropped_when_full=self.dropped)


class FeedbackNode(ContractNode):
    """Validate, trim and resample user feedback; publish it on ``feedback/accepted``."""

    def __init__(self, **kwargs):
        super().__init__('feedback_node', **kwargs)
        self._declare_parameters()
        self._kin = ArmKinematics.baxter_left()
        self._table_height = Table().surface_height
        self._lock = threading.Lock()
        self._capture = None     # the _Capture between feedback/start and feedback/stop
        self._rejected = None    # the last capture feedback/stop rejected, until the next start
        self._accepted_pub = self.publisher(JointTrajectory, 'feedback/accepted')
        self._status_pub = self.publisher(String, 'feedback/status')
        self.subscription(JointTrajectory, 'feedback/trajectory', self._on_trajectory)
        self.subscription(JointState, 'joint_states', self._on_joint_state)
        self.create_service(Trigger, 'feedback/start', self._on_start)
        self.create_service(Trigger, 'feedback/stop', self._on_stop)
        self.get_logger().info('ready: waiting for feedback/trajectory or feedback/start')
        self.health.ready('waiting for feedback/trajectory or feedback/start')

    def _declare_parameters(self):
        # all read with get_parameter where they are used: a change applies from the next use
        declare = parameters.declare
        declare(self, 'n_steps', 200,
                'points T of an accepted feedback trajectory (the ProMP length)',
                value_range=(2, 10000), at_use=True)
        declare(self, 'duration', 10.0, 'duration (s) given to feedback whose times are all zero',
                value_range=(0.01, 3600.0), at_use=True)
        declare(self, 'limit_tolerance', 1e-3, 'allowed excess over the joint limits (rad)',
                value_range=(0.0, 0.5), at_use=True)
        declare(self, 'rest_speed', 0.02,
                'joint speed (rad/s) under which the ends of a capture count as rest and are '
                'trimmed', value_range=(0.0, 10.0), at_use=True)
        declare(self, 'max_capture_samples', 60000,
                'most joint_states samples one capture keeps (10 min at 100 Hz)',
                value_range=(10, 10_000_000), at_use=True)
        declare(self, 'max_points', 360000,
                'most points of a feedback/trajectory (1 h at 100 Hz); more are rejected',
                value_range=(2, 10_000_000), at_use=True)
        declare(self, 'velocity_margin', 1.01,
                'segment speeds up to this multiple of the velocity limits are accepted',
                value_range=(0.1, 2.0), at_use=True)
        declare(self, 'acceleration_limit', HUMAN_ACCELERATION_LIMIT,
                'largest joint acceleration (rad/s^2) of a correction',
                value_range=(0.1, 1000.0), at_use=True)
        declare(self, 'table_tolerance', 0.005,
                'how far (m) the tool may appear below the table surface', value_range=(0.0, 0.1),
                at_use=True)

    # ------------------------------------------------------------------ feedback trajectory
    def _on_trajectory(self, msg):
        try:
            times, positions = self._parse(msg)
            self._accept(times, positions, 'feedback/trajectory')
        except ValueError as error:
            self._reject(f'feedback/trajectory: {error}')

    def _parse(self, msg):
        names = self._kin.joint_names
        times, positions = conversions.trajectory_from_msg(
            msg, names, min_points=2, increasing_time=False,
            max_points=self.get_parameter('max_points').value)
        if np.all(times == 0.0):  # untimed: evenly spaced over the nominal duration
            times = np.linspace(0.0, self.get_parameter('duration').value, len(times))
        else:
            conversions.trajectory_from_msg(msg, names, increasing_time=True)  # explains why
        return times, positions

    def _accept(self, times, positions, source):
        check_limits(self._kin, positions, self.get_parameter('limit_tolerance').value)
        param = self.get_parameter
        check_humanly_possible(self._kin, times, positions,
                               velocity_margin=param('velocity_margin').value,
                               acceleration_limit=param('acceleration_limit').value,
                               table_height=self._table_height,
                               table_tolerance=param('table_tolerance').value)
        n_steps = self.get_parameter('n_steps').value
        times, positions = np.linspace(times[0], times[-1], n_steps), resample(
            positions, n_steps, times)
        positions = self._kin.clip(positions)  # within tolerance: snap onto the limits
        self._accepted_pub.publish(conversions.trajectory_msg(
            positions, self._kin.joint_names, times=times - times[0], frame_id='base',
            stamp=self.get_clock().now().to_msg()))
        # volatile: a learner not (yet) matched never gets it; say so, so the user can resend
        readers, learners = self._readers()
        report = dict(status='accepted', source=source, points=int(positions.shape[0]),
                      duration=float(times[-1] - times[0]), learners=learners,
                      readers=readers)
        if not learners:
            heard = (f'only {", ".join(readers)} (a recorder) heard it' if readers else
                     'it went to no one')
            report['warning'] = ('no learner subscribed to feedback/accepted (is learning_node '
                                 f'running and discovered?): {heard}; this feedback is not '
                                 'learned')
            self.get_logger().warning(report['warning'])
        self._status_pub.publish(conversions.json_msg(report))
        self.get_logger().info(f'accepted feedback from {source}')
        self.get_logger().debug(f'feedback from {source}: resampled to {report["points"]} '
                                f'points over {report["duration"]:.3f} s')
        self.health.ok(f'accepted feedback from {source}')
        return report

    def _readers(self):
        """Return the subscribers of feedback/accepted (node names) and how many learn.

        The matched count bounds the learners: a subscriber the graph shows but the
        publisher has not matched yet does not get this message.
        """
        matched = self._accepted_pub.get_subscription_count()
        infos = self.get_subscriptions_info_by_topic(self._accepted_pub.topic_name)
        readers = sorted('/'.join((info.node_namespace.rstrip('/'), info.node_name))
                         for info in infos)
        learners = [info for info in infos if info.node_name not in RECORDERS]
        return readers, min(matched, len(learners))

    # ------------------------------------------------------------------ kinesthetic capture
    def _on_joint_state(self, msg):
        capture = self._capture
        if capture is None:
            return
        if not all(name in msg.name for name in self._kin.joint_names):
            return  # e.g. separate gripper or head states on the same topic: not ours
        try:
            q = conversions.joint_state_positions(msg, self._kin.joint_names)
        except ValueError as error:
            if capture.add_invalid():  # say it once per capture, not at 100 Hz
                self._reject(f'joint_states: {error} (ignored while capturing)')
            return
        stamp = conversions.duration_to_seconds(msg.header.stamp)
        if stamp == 0.0:  # unstamped: the time it arrived
            stamp = self.get_clock().now().nanoseconds * 1e-9
        if not capture.add(stamp, q):
            self._reject('capture is full (max_capture_samples); later joint_states are '
                         'dropped until feedback/stop')

    def _on_start(self, request, response):
        with self._lock:
            previous, rejected = self._capture, self._rejected
            self._capture = _Capture(self.get_parameter('max_capture_samples').value)
            self._rejected = None
        response.success = True
        response.message = 'recording joint_states'
        if previous is not None:
            response.message += (f' (restarted: the {len(previous.samples)} samples recorded '
                                 'since the last feedback/start are discarded)')
        elif rejected is not None:
            response.message += (f' (the rejected capture of {len(rejected.samples)} samples '
                                 'is discarded)')
        self._status_pub.publish(conversions.status_msg('recording'))
        return response

    def _on_stop(self, request, response):
        with self._lock:
            capture, self._capture = self._capture, None
            again = capture is None and self._rejected is not None
            if again:   # no new capture: check the rejected one again
                capture = self._rejected
            self._rejected = None
        source = 'kinesthetic capture' + (' (checked again)' if again else '')
        try:
            if capture is None:
                raise ValueError('not recording: call feedback/start first')
            report = self._accept(*self._captured(capture.samples), source)
            report.update(capture.notes())
            response.success, response.message = True, conversions.to_json(report)
        except ValueError as error:
            reason = f'capture: {error}'
            if capture is not None and capture.samples:
                with self._lock:
                    if self._capture is None:   # no feedback/start meanwhile
                        self._rejected = capture
                reason += ('; the capture is kept: call feedback/stop again to check it again '
                           '(e.g. after changing the parameter named), feedback/start to '
                           'discard it')
            response.success = False
            response.message = conversions.to_json(self._reject(reason))
        return response

    def _captured(self, samples):
        """Return times and positions of a capture with the rest at both ends trimmed."""
        if len(samples) < 2:
            raise ValueError(f'only {len(samples)} joint_states samples were recorded')
        times = np.array([s[0] for s in samples])
        positions = np.array([s[1] for s in samples])
        order = np.argsort(times, kind='stable')
        times, positions = times[order], positions[order]
        keep = np.concatenate([[True], np.diff(times) > 0.0])  # drop repeated stamps
        times, positions = times[keep], positions[keep]
        if len(times) < 2:
            raise ValueError('the recorded joint_states all have the same stamp')
        times, positions = trim_rest(times, positions,
                                     speed_threshold=self.get_parameter('rest_speed').value)
        if len(times) < 2:
            raise ValueError('the arm did not move during the capture')
        return times, positions

    def on_input_problem(self, reason):
        """Report a publisher of an input that cannot be matched on feedback/status."""
        self._status_pub.publish(conversions.status_msg('error', reason=reason))

    # ------------------------------------------------------------------ output
    def _reject(self, reason):
        report = dict(status='rejected', reason=reason)
        self._status_pub.publish(conversions.json_msg(report))
        self.get_logger().warning(reason)
        self.health.note(reason)
        return report


def main(args=None):
    """Run the feedback node until Ctrl-C; return the exit status."""
    return runtime.run_node(FeedbackNode, args)


if __name__ == '__main__':
    sys.exit(main())
