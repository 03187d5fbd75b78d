"""sim_node: a PyBullet stand-in for Baxter's left arm.

Topics (relative names, remappable):

- publishes ``joint_states`` (sensor_msgs/JointState, left_s0..left_w2, ``publish_rate`` Hz),
  ``sim/contacts`` (std_msgs/String JSON: a contact begins or ends during an execution, with
  ``collision`` and ``zone_intrusion`` flags), ``sim/execution`` (std_msgs/String JSON: the
  report of each trajectory: ``status`` one of succeeded, collided, goal_not_reached,
  preempted, rejected, and before those ``scheduled`` for one that waits for its
  ``header.stamp``; ``success``, ``collided``, ``contacts`` (every contact pair),
  ``collisions`` (those that count), ``zone_intrusions`` (those inside a safety zone),
  ``final_error``, ``max_tracking_error``, ``min_tool_clearance``, ``start_stamp``,
  ``started_at``, ...), ``sim/status``
  (std_msgs/String JSON: rejected obstacles or joint resets) and, with ``publish_clock``,
  ``/clock`` (simulated time; run the other nodes with ``use_sim_time`` to follow it);
- subscribes ``arm/joint_trajectory`` (trajectory_msgs/JointTrajectory, joints by name,
  ``time_from_start`` and ``header.stamp`` honoured, see below; a new one preempts the
  current),
  ``scene/obstacles`` (visualization_msgs/MarkerArray, latched) and ``sim/set_joints``
  (sensor_msgs/JointState: teleport the arm there at rest, aborting any execution);
- services ``sim/snapshot`` (std_srvs/Trigger: render a PNG with the TinyRenderer into
  ``snapshot_dir``, the answer's message is its path) and ``sim/reset`` (std_srvs/Trigger: arm
  back to ``start_positions``).

Like a trajectory controller with limits, every command is checked before anything moves and
refused (a ``rejected`` report on ``sim/execution`` with the reason, also on ``sim/status``)
when a point is outside the position limits or a segment (including one from the current
state, see below) or a given point velocity is faster than the URDF velocity limits (plus
``velocity_tolerance``), or when, with point velocities, the cubic the arm follows between
the points leaves the position or velocity limits (it can overshoot its points and peak at
1.5 times a segment's mean speed: its exact extremes are checked). A trajectory whose first
point has ``time_from_start`` > 0 starts from the current state (as joint_trajectory_controller
does); so does one whose first point, at 0 s, is within ``start_tolerance`` of it (the arm's
state replaces that point: no jump). If its first point is at 0 s but further away,
``start_mode`` decides:
``reject`` (default) refuses it, ``move`` first moves there at a fraction of the velocity
limits along a joint-space line (a cubic into the first point's velocity if it has one) that
is checked first, as it is followed (refused if the tool point would enter a safety zone or go
below the table surface), ``teleport`` puts the arm there (a simulator convenience, e.g. for
the demo).

``header.stamp`` says when to start, in sim_node's own ROS clock (``get_clock().now()``:
system time, or /clock under ``use_sim_time``), as joint_trajectory_controller reads it, made
strict for a stand-in of a real arm: it moves only along what was checked, from its start.

- Zero: start on receipt (what the scripted user sends; adaptation_node stamps its commands
  ``command_lead`` ahead, so that a replayed one is late).
- In the past by at most ``late_tolerance`` (0.25 s: transport and a loaded executor, while a
  stale or replayed command is seconds late): start now, times as given. Later than that:
  ``rejected`` with how late it is (joint_trajectory_controller only refuses one that ends in
  the past and starts it mid-way; that would move along something other than what was
  verified from its start). A stamp more than ``max_start_delay`` (30 s) ahead is
  ``rejected`` as a clock mix-up. Either reason says when the stamp and the clock look like
  different clocks (system time against simulated time near 0: ``use_sim_time`` set on one
  side only) and that a zero stamp starts on receipt.
- In the future: checked at once, every check above, against where the arm will be at the
  stamp (where it is at rest; where the running execution's plan puts it then), and reported
  ``scheduled`` (with ``start_stamp``, ``delay``); nothing moves meanwhile and the current
  execution goes on. At the first control period at or after the stamp it is checked again
  from the arm's measured state (and the scene and parameters then); it then preempts the
  current execution (``preempted by a new trajectory (N, scheduled at ...)``) and starts, or
  is ``rejected`` ("at its start time ...") and the current one goes on. Unlike
  joint_trajectory_controller, which moves from the arm's state at receipt to the first point
  over the wait, nothing moves before the stamp.
- One command waits at a time: the newest valid one wins. A new command (any stamp),
  ``sim/set_joints``, ``sim/reset`` or a shutdown replaces the pending one, which is reported
  ``preempted`` ("preempted before its start by ..."); a rejected command changes nothing.
  Each report's ``start_stamp`` (s, 0 for "now") and ``started_at`` (sim_node's clock when it
  started, null if it never did) say when.

What counts as a collision is what the planner promises. Each object is a body (its own
sphere, ``body_radius``, carried in the marker's ``text`` as ``body_radius=<m>``) inside the
paper's safety zone ``{O_k, d_k}`` (a safety distance between the tool point and the centre;
the markers' ``scale.x`` is ``2 d_k``). An execution is ``collided`` when any link touches an
object's body (closer than ``contact_margin``; ``body_links_collide``, default true), when
the TOOL POINT (left_gripper + ``tool_offset``, the point of
``ArmKinematics.baxter_left(tool_offset).fk``) comes closer than ``d_k - zone_tolerance`` to a
centre, or when any link touches the table (closer than ``table_contact_margin``). Links
entering a safety zone but not the body are zone intrusions: published on ``sim/contacts``
and listed in the report, but not collisions unless ``zone_links_collide`` is true (the
strict rule: every link kept out of every zone). The tool point and every link are checked
after every physics step (``physics_rate``): the contacts are those of the motion executed.

The arm follows what it is sent as Baxter's joint trajectory action does: at every physics
step the plan at its own time (``time_from_start``; linear between the points, or a cubic
Hermite spline when every point has velocities) is commanded with its velocity as
feed-forward, with motors ``force_scale`` times the URDF effort limits (100: stiff enough to
follow the plan's corners). Each report says how closely: ``max_tracking_error`` (rad, the
largest joint error over the physics steps), ``max_tool_deviation`` and
``max_link_deviation`` (m, the tool point and the arm's collision spheres,
``ArmKinematics.collision_spheres``, from where the plan puts them) and ``max_effort_ratio``
(the largest motor torque over the URDF effort limit: above 1, a real Baxter could not follow
the command as sent; at a corner of a piecewise-linear command it is an impulse of one
physics step).
"""

from datetime import datetime, timezone
import os
from pathlib import Path

from builtin_interfaces.msg import Time
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.nodes import conversions as cv
from coadapt_ros.nodes import parameters
from coadapt_ros.nodes.diagnostics import Health
from coadapt_ros.nodes.pybullet_sim import ArmSimulator, merge_contacts, write_png
from coadapt_ros.nodes.parameters import declare
from coadapt_ros.nodes.qos import CLOCK, JOINT_STATES, STATUS, TRAJECTORY
from coadapt_ros.nodes.runtime import run_node
from coadapt_ros.nodes.sim_commands import CommandChecks, JOINT_NAMES, stamp_nanoseconds, \
    start_delay
from coadapt_ros.nodes.sim_reports import Execution, ExecutionReports
from coadapt_ros.nodes.state_input import StateSubscription
from coadapt_ros.util.resources import urdf_path
import numpy as np
from rclpy.clock import Clock as SteadyClock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

#: A neutral pose above the table, inside every joint range.
DEFAULT_START = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
START_MODES = ('reject', 'move', 'teleport')
#: Default motor force limit (x the URDF effort limits): stiff enough to follow what is sent.
FORCE_SCALE = 100.0


def default_snapshot_dir():
    """Return ``$ROS_HOME/coadapt_ros/snapshots`` (``~/.ros`` when ROS_HOME is unset)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return os.path.join(ros_home, 'coadapt_ros', 'snapshots')


def _check_snapshot_dir(value):
    """Refuse a snapshot_dir that names an existing file."""
    if value and Path(value).expanduser().exists() and not Path(value).expanduser().is_dir():
        raise ValueError(f'must be a folder; {value} is a file')


class SimNode(CommandChecks, ExecutionReports, Node):
    """Simulate the left arm: publish joint states, execute trajectories, report contacts.

    Parameters
    ----------
    **kwargs
        Passed to ``rclpy.node.Node`` (e.g. ``context``, ``parameter_overrides``).
    """

    def __init__(self, **kwargs):
        super().__init__('sim_node', **kwargs)
        self._declare_parameters()
        self.sim = ArmSimulator(self.arm_urdf, self.table_urdf, JOINT_NAMES, gui=self.gui,
                                time_step=self.dt / self.substeps,
                                position_gain=self.position_gain,
                                force_scale=self.force_scale, tool_offset=self.tool_offset)
        try:
            self._checked_start(self.start_positions)  # now against the arm's joint limits
        except ValueError:
            self.sim.close()
            raise
        self.sim.reset_joints(self.start_positions)
        self.tracker = cv.ObstacleTracker(self.obstacle_frames, self.max_obstacle_radius,
                                          self.max_obstacles)
        self.kin = ArmKinematics.baxter_left(tool_offset=tuple(self.tool_offset))
        self.sim_time = 0.0
        self.execution = None
        self.pending = None  # the Execution waiting for its header.stamp
        self.executions = 0
        self.snapshots = 0
        self._make_interfaces()
        self.health = Health(self)
        self.health.ready('idle')
        self.get_logger().info(
            f'sim_node ready: {"GUI" if self.gui else "DIRECT"}, {self.rate:g} Hz, '
            f'real-time factor {self.real_time_factor:g}')

    # ---------------------------------------------------------------- set-up

    def _declare_parameters(self):
        """Declare every parameter (defaults as in config/sim_node.yaml)."""
        self.gui = declare(self, 'gui', False, 'Open a PyBullet window (default headless).',
                           read_only=True)
        self.rate = declare(self, 'publish_rate', 100.0, 'joint_states rate and control '
                            'rate (Hz, wall clock).', value_range=(1.0, 1000.0), read_only=True)
        self.real_time_factor = declare(
            self, 'real_time_factor', 1.0, 'Simulated seconds per wall-clock second.',
            value_range=(0.01, 100.0), read_only=True)
        physics_rate = declare(self, 'physics_rate', 400.0, 'Physics steps per simulated '
                               'second (rounded so a control period holds whole steps).',
                               value_range=(50.0, 10000.0), read_only=True)
        self.position_gain = declare(self, 'position_gain', 0.3, 'PyBullet position-control '
                                     'gain.', value_range=(0.001, 10.0), read_only=True)
        self.force_scale = declare(self, 'force_scale', FORCE_SCALE, 'Motor force limit as a '
                                   'multiple of the URDF effort limits (the report\'s '
                                   'max_effort_ratio says what the motion needed).',
                                   value_range=(0.1, 1000.0), read_only=True)
        self.arm_urdf = str(urdf_path(declare(
            self, 'arm_urdf', '', 'Arm URDF: empty (the package\'s urdf/baxter_left_arm.urdf),'
            ' a file name under share/coadapt_ros/urdf, or a path.', read_only=True),
            'baxter_left_arm.urdf', 'arm_urdf'))
        self.table_urdf = str(urdf_path(declare(
            self, 'table_urdf', '', 'Table URDF: empty (the package\'s urdf/table.urdf), a '
            'file name under share/coadapt_ros/urdf, or a path.', read_only=True),
            'table.urdf', 'table_urdf'))
        # Run-time changes: each dynamic parameter is checked and applied by _set (an
        # attribute) or by its own on_change; the rest are read-only.
        start = declare(self, 'start_positions', list(DEFAULT_START), 'Initial joint '
                        'positions left_s0..left_w2 (rad), also used by sim/reset.',
                        check=self._checked_start,
                        on_change=lambda v: setattr(self, 'start_positions',
                                                    self._checked_start(v)))
        self.start_positions = self._checked_start(start)
        self.start_mode = declare(self, 'start_mode', 'reject', 'When a trajectory starts at '
                                  '0 s away from the arm: reject, move (along a checked line) '
                                  'or teleport.',
                                  constraints='one of ' + ', '.join(START_MODES),
                                  check=parameters.one_of(START_MODES),
                                  on_change=self._set('start_mode'))
        self.start_tolerance = declare(self, 'start_tolerance', 0.01, 'Largest joint '
                                       'difference (rad) treated as already at the start.',
                                       value_range=(0.0, 1.0),
                                       on_change=self._set('start_tolerance'))
        self.approach_speed = declare(self, 'approach_speed', 0.3, 'Fraction of the velocity '
                                      'limits used by a start_mode=move approach.',
                                      value_range=(0.01, 1.0),
                                      on_change=self._set('approach_speed'))
        self.velocity_tolerance = declare(self, 'velocity_tolerance', 0.01, 'Fraction by which '
                                          'a command may exceed the velocity limits before it '
                                          'is refused.', value_range=(0.0, 0.05),
                                          on_change=self._set('velocity_tolerance'))
        self.max_obstacles = declare(self, 'max_obstacles', cv.MAX_OBSTACLES, 'Most obstacles '
                                     'a scene may hold; larger scenes are rejected.',
                                     value_range=(1, 1000), read_only=True)
        self.goal_tolerance = declare(self, 'goal_tolerance', 0.02, 'Largest final joint '
                                      'error (rad) of a successful execution.',
                                      value_range=(0.0, 1.0),
                                      on_change=self._set('goal_tolerance'))
        self.settle_time = declare(self, 'settle_time', 0.3, 'Simulated time (s) held at the '
                                   'final point before the report.', value_range=(0.0, 10.0),
                                   on_change=self._set('settle_time'))
        self.max_points = declare(self, 'max_points', 100000, 'Most points a trajectory may '
                                  'have (1000 s at 100 Hz); a longer one is rejected before its '
                                  'points are read (parsing 100 000 takes ~0.5 s of the '
                                  'control loop).', value_range=(2, 10_000_000),
                                  on_change=self._set('max_points'))
        self.late_tolerance = declare(self, 'late_tolerance', 0.25, 'A trajectory whose '
                                      'header.stamp is more than this (s, sim_node\'s clock) '
                                      'in the past is rejected; within it, it starts now.',
                                      value_range=(0.0, 10.0),
                                      on_change=self._set('late_tolerance'))
        self.max_start_delay = declare(self, 'max_start_delay', 30.0, 'A trajectory whose '
                                       'header.stamp is more than this (s) ahead of sim_node\'s '
                                       'clock is rejected (a clock mix-up).',
                                       value_range=(0.0, 3600.0),
                                       on_change=self._set('max_start_delay'))
        self.tool_offset = declare(self, 'tool_offset', [0.0, 0.0, 0.0], 'Tool point in the '
                                   'left_gripper frame (m), 3 numbers (as config/robot.yaml).',
                                   read_only=True)
        self.zone_tolerance = declare(self, 'zone_tolerance', 0.001, 'The tool point collides '
                                      'when closer than d_k minus this (m) to an obstacle '
                                      'centre.', value_range=(0.0, 0.1), read_only=True)
        self.zone_links_collide = declare(self, 'zone_links_collide', False, 'Count any link '
                                          'inside a safety zone as a collision (strict), not '
                                          'only the tool point.', read_only=True)
        self.body_links_collide = declare(self, 'body_links_collide', True, 'Count any link '
                                          "touching an object's body as a collision.",
                                          read_only=True)
        self.contact_margin = declare(self, 'contact_margin', 0.0, 'Report arm links closer '
                                      'than this (m) to a safety-zone or body sphere.',
                                      value_range=(0.0, 0.5),
                                      on_change=self._set('contact_margin'))
        self.table_margin = declare(self, 'table_contact_margin', 0.002, 'Report arm links '
                                    'closer than this (m) to the (solid) table.',
                                    value_range=(0.0, 0.5), on_change=self._set('table_margin'))
        self.limit_tolerance = declare(self, 'limit_tolerance', 0.001, 'Tolerance (rad) on '
                                       'the joint limits of trajectory points.',
                                       value_range=(0.0, 0.1),
                                       on_change=self._set('limit_tolerance'))
        self.obstacle_frames = declare(self, 'obstacle_frames', ['base', ''], 'Accepted '
                                       'header.frame_id of obstacle markers.',
                                       read_only=True)
        self.max_obstacle_radius = declare(self, 'max_obstacle_radius', cv.MAX_OBSTACLE_RADIUS,
                                           'Largest obstacle radius accepted (m).',
                                           value_range=(0.001, cv.MAX_OBSTACLE_RADIUS),
                                           read_only=True)
        self.trail_points = declare(self, 'trail_points', 40, 'Tool-path spheres shown after '
                                    'an execution (0: none).', value_range=(0, 500),
                                    on_change=self._set('trail_points'))
        self.publish_clock = declare(self, 'publish_clock', False, 'Publish the simulated '
                                     'time on /clock.', read_only=True)
        self.snapshot_dir = declare(self, 'snapshot_dir', '', 'Folder for sim/snapshot PNGs '
                                    '(empty: $ROS_HOME/coadapt_ros/snapshots).',
                                    check=_check_snapshot_dir,
                                    on_change=lambda v: setattr(
                                        self, 'snapshot_dir', v or default_snapshot_dir())) or (
            default_snapshot_dir())
        self.snapshot_size = declare(self, 'snapshot_size', [640, 480], 'Snapshot width and '
                                     'height (pixels, 16..4096).',
                                     check=parameters.finite_vector(2, 16, 4096),
                                     on_change=self._set('snapshot_size'))
        self.camera = {}
        self.camera['target'] = declare(
            self, 'camera_target', [0.65, 0.3, -0.1], 'Point the snapshot camera looks at (m, '
            'base frame).', check=parameters.finite_vector(3),
            on_change=lambda v: self.camera.update(target=v))
        for key, default, text, value_range in (
                ('distance', 1.9, 'Camera distance (m).', (0.1, 20.0)),
                ('yaw', 60.0, 'Camera yaw (deg).', (-360.0, 360.0)),
                ('pitch', -35.0, 'Camera pitch (deg).', (-89.0, 89.0))):
            self.camera[key] = declare(self, f'camera_{key}', default, text,
                                       value_range=value_range,
                                       on_change=lambda v, k=key: self.camera.update({k: v}))
        self.dt = self.real_time_factor / self.rate
        self.substeps = max(1, int(round(self.dt * physics_rate)))

    def _set(self, attribute):
        """Return an on_change callback that stores a parameter's new value in ``attribute``."""
        return lambda value: setattr(self, attribute, value)

    def _checked_start(self, start):
        """Return ``start_positions`` as an array (7,), or raise ValueError.

        Within the arm's joint limits too, once the arm is loaded (``__init__`` checks the
        start-up value then).
        """
        start = np.array(start, dtype=float)
        if start.shape != (len(JOINT_NAMES),) or not np.all(np.isfinite(start)):
            raise ValueError(f'start_positions needs {len(JOINT_NAMES)} finite values, got '
                             f'{start.tolist()}')
        if getattr(self, 'sim', None) is not None:
            outside = (start < self.sim.lower) | (start > self.sim.upper)
            if np.any(outside):
                joint = int(np.argmax(outside))
                raise ValueError(f'start_positions: {JOINT_NAMES[joint]} = {start[joint]:.4f} '
                                 f'rad is outside [{self.sim.lower[joint]:.4f}, '
                                 f'{self.sim.upper[joint]:.4f}]')
        return start

    def _make_interfaces(self):
        """Create publishers, subscriptions, services and the control timer."""
        self.joint_pub = self.create_publisher(JointState, 'joint_states', JOINT_STATES)
        self.contacts_pub = self.create_publisher(String, 'sim/contacts', STATUS)
        self.execution_pub = self.create_publisher(String, 'sim/execution', STATUS)
        self.status_pub = self.create_publisher(String, 'sim/status', STATUS)
        self.clock_pub = (self.create_publisher(Clock, '/clock', CLOCK)
                          if self.publish_clock else None)
        self.create_subscription(JointTrajectory, 'arm/joint_trajectory', self._on_trajectory,
                                 TRAJECTORY)
        # latched and default-QoS (volatile) scene publishers alike
        self.scene_input = StateSubscription(self, MarkerArray, 'scene/obstacles',
                                             self._on_obstacles, on_problem=self._on_problem)
        self.create_subscription(JointState, 'sim/set_joints', self._on_set_joints, TRAJECTORY)
        self.create_service(Trigger, 'sim/snapshot', self._on_snapshot)
        self.create_service(Trigger, 'sim/reset', self._on_reset)
        # A steady clock: under use_sim_time the ROS clock only moves when /clock does, and
        # this timer is what drives /clock.
        self.timer = self.create_timer(1.0 / self.rate, self._tick,
                                       clock=SteadyClock(clock_type=ClockType.STEADY_TIME))

    # ---------------------------------------------------------------- reporting

    def _reject(self, publisher, what, reason, **fields):
        """Log a rejected input (throttled) and report it on ``publisher``."""
        self.get_logger().warning(f'rejected {what}: {reason}', throttle_duration_sec=1.0)
        self.health.note(f'rejected {what}: {reason}')
        publisher.publish(cv.status_msg('rejected', input=what, reason=reason,
                                        success=False, **fields))

    def _on_problem(self, reason):
        """Report a scene publisher that cannot be matched on sim/status."""
        self.health.error(reason)
        self.status_pub.publish(cv.status_msg('error', input='scene/obstacles', reason=reason,
                                              success=False))

    # ---------------------------------------------------------------- inputs

    def _on_obstacles(self, msg):
        """Apply a MarkerArray to the obstacle set and rebuild the spheres if it changed."""
        before = self.tracker.keys, self.tracker.obstacles
        try:
            self.tracker.apply(msg)
        except ValueError as exc:
            self._reject(self.status_pub, 'scene/obstacles', str(exc))
            return
        if (self.tracker.keys, self.tracker.obstacles) == before:
            return
        self.sim.set_obstacles(dict(zip(self.tracker.keys, self.tracker.obstacles)))
        self.status_pub.publish(cv.status_msg(
            'obstacles', success=True, obstacles=[
                {'ns': key[0], 'id': key[1], **obstacle.to_dict()}
                for key, obstacle in zip(self.tracker.keys, self.tracker.obstacles)]))

    def _on_set_joints(self, msg):
        """Teleport the arm to a JointState (by name), at rest."""
        try:
            positions = self._within_limits(cv.joint_state_positions(msg, JOINT_NAMES)[None])
        except ValueError as exc:
            self._reject(self.status_pub, 'sim/set_joints', str(exc))
            return
        self._abort('sim/set_joints')
        self._drop_pending('sim/set_joints')
        self.sim.reset_joints(positions[0])
        self.status_pub.publish(cv.status_msg('joints_set', success=True,
                                              positions=positions[0]))

    def _on_reset(self, request, response):
        """Put the arm back at ``start_positions``."""
        self._abort('sim/reset')
        self._drop_pending('sim/reset')
        self.sim.reset_joints(self.start_positions)
        self.sim.clear_trail()
        response.success, response.message = True, 'arm reset to start_positions'
        return response

    def _within_limits(self, positions):
        """Return ``positions`` (T, 7) or raise ValueError naming a point outside the limits."""
        low = self.sim.lower - self.limit_tolerance
        high = self.sim.upper + self.limit_tolerance
        outside = (positions < low) | (positions > high)
        if np.any(outside):
            point, joint = np.argwhere(outside)[0]
            raise ValueError(f'point {point}: {JOINT_NAMES[joint]} = '
                             f'{positions[point, joint]:.4f} rad is outside '
                             f'[{self.sim.lower[joint]:.4f}, {self.sim.upper[joint]:.4f}]')
        return positions

    def _on_trajectory(self, msg):
        """Validate a JointTrajectory; start it now or schedule it at its ``header.stamp``.

        A zero stamp (or one late by at most ``late_tolerance``) starts now and preempts the
        current execution; a later stamp is checked now against where the arm will be then
        and waits (:meth:`_schedule`). Either replaces a pending one. A rejected command
        changes nothing: the current and the pending execution go on.
        """
        self.executions += 1
        number = self.executions
        stamp = stamp_nanoseconds(msg.header.stamp)
        try:
            # max_points before any point is read: parsing a huge one stalls the control loop
            times, positions = cv.trajectory_from_msg(msg, JOINT_NAMES,
                                                      max_points=self.max_points)
            positions = self._within_limits(positions)
            velocities = self._velocities(msg)
            delay = start_delay(stamp, self.get_clock().now().nanoseconds,
                                self.late_tolerance, self.max_start_delay)
            current = None if delay == 0.0 else self._state_at(delay)
            plan, approach, teleport = self._plan(times, positions, velocities, current)
        except ValueError as exc:
            self._reject_trajectory(number, str(exc), stamp * 1e-9)
            return
        execution = Execution(number, plan, positions[-1], None, approach)
        execution.start_stamp = stamp * 1e-9
        self._drop_pending(f'trajectory {number}')
        if delay > 0.0:
            execution.command = (times, positions, velocities)
            self._schedule(execution, stamp, delay)
            return
        self._start(execution, teleport, 'a new trajectory')

    def _reject_trajectory(self, number, reason, start_stamp):
        """Report trajectory ``number`` as rejected on sim/execution and sim/status.

        ``start_stamp`` is its header.stamp (s), as every report of a run carries it.
        """
        self._reject(self.execution_pub, 'arm/joint_trajectory', reason, execution=number,
                     start_stamp=start_stamp, started_at=None)
        self.status_pub.publish(cv.status_msg(
            'rejected', input='arm/joint_trajectory', reason=reason, success=False,
            execution=number, start_stamp=start_stamp))

    def _state_at(self, delay):
        """Return where the arm will be (7,) ``delay`` s (ROS clock) from now, at rest or planned.

        At rest it stays where it is; during an execution, where its plan puts it then (the
        simulated seconds per ROS-clock second: 1 under use_sim_time, else
        ``real_time_factor``).
        """
        execution = self.execution
        if execution is None:
            return self.sim.positions()
        rate = 1.0 if self.get_parameter('use_sim_time').value else self.real_time_factor
        elapsed = self.sim_time - execution.started + delay * rate
        return execution.plan.positions_at([elapsed])[0]

    def _schedule(self, execution, stamp, delay):
        """Keep a checked execution until its stamp (ns); report it as ``scheduled``."""
        execution.start_ns = stamp
        self.pending = execution
        self.execution_pub.publish(cv.json_msg({
            **self._report(execution, 'scheduled',
                           f'starts at its header.stamp, {delay:.3f} s from now'),
            'delay': delay}))
        self.get_logger().info(
            f'trajectory {execution.number} scheduled at {execution.start_stamp:.3f} s '
            f'({delay:.3f} s from now): {len(execution.command[0])} points, '
            f'{execution.plan.duration:.2f} s')

    def _start_pending(self):
        """Start the pending execution at its stamp, checked again from the arm's state now.

        Refused then (the arm, the scene or a parameter changed since it was scheduled), it is
        ``rejected`` and the current execution goes on.
        """
        execution, self.pending = self.pending, None
        try:
            plan, approach, teleport = self._plan(*execution.command)
        except ValueError as exc:
            self._reject_trajectory(execution.number, f'at its start time '
                                    f'({execution.start_stamp:.3f} s): {exc}',
                                    execution.start_stamp)
            return
        execution.plan, execution.approach, execution.command = plan, approach, None
        self._start(execution, teleport, f'a new trajectory ({execution.number}, scheduled '
                                         f'at {execution.start_stamp:.3f} s)')

    def _start(self, execution, teleport, why):
        """Preempt the current execution (reason ``why``) and start ``execution`` now."""
        self._abort(why)
        if teleport is not None:
            self.sim.reset_joints(teleport)
        execution.started = self.sim_time
        execution.started_at = self.get_clock().now().nanoseconds * 1e-9
        self.execution = execution
        self.sim.clear_trail()
        self.get_logger().info(
            f'executing trajectory {execution.number}: {len(execution.plan.times)} points, '
            f'{execution.plan.duration:.2f} s (approach {execution.approach:.2f} s)')

    def _drop_pending(self, why):
        """Report the pending execution (if any) as preempted before its start by ``why``."""
        execution, self.pending = self.pending, None
        if execution is not None:
            self.execution_pub.publish(cv.json_msg(self._report(
                execution, 'preempted', f'preempted before its start by {why}')))

    # ---------------------------------------------------------------- control loop

    def _tick(self):
        """Start a pending trajectory at its stamp, advance one control period, publish."""
        if self.pending is not None:
            self._check_pending(self.get_clock().now().nanoseconds)
        execution = self.execution
        if execution is None:
            clearances = self.sim.step(self.substeps)
        else:
            target, clearances, contacts = self._follow(execution)
        self.sim_time += self.dt
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=self._sim_stamp()))
        stamp = self.get_clock().now().to_msg()
        self.joint_pub.publish(cv.joint_state_msg(self.sim.positions(), JOINT_NAMES,
                                                  velocities=self.sim.velocities(),
                                                  stamp=stamp))
        if execution is not None:
            self._monitor(execution, target, clearances, contacts)

    def _check_pending(self, now):
        """Start the pending execution once ``now`` (ns) reaches its stamp.

        If the clock went back so far that the stamp is again more than ``max_start_delay``
        ahead (e.g. a restarted /clock), it is rejected instead.
        """
        pending = self.pending
        if now >= pending.start_ns:
            self._start_pending()
        elif (pending.start_ns - now) * 1e-9 > self.max_start_delay:
            self.pending = None
            self._reject_trajectory(pending.number, (
                f"sim_node's clock went back to {now * 1e-9:.3f} s, "
                f'{(pending.start_ns - now) * 1e-9:.3f} s before the stamp '
                f'{pending.start_stamp:.3f} s (more than max_start_delay)'),
                pending.start_stamp)

    def _follow(self, execution):
        """Step the physics one control period along the plan, checking every physics step.

        Like a trajectory controller, every physics step commands the plan at its own time
        (the trajectory's ``time_from_start``): the position at the step's start and the mean
        velocity over the step as feed-forward (:meth:`TrajectoryPlan.command`), so the arm is
        on the plan at the end of each step, between the trajectory's points too, whatever
        ``real_time_factor``. The tracking error and the contacts are those of every step: a
        link that touches an object between two control periods is a contact.

        Returns
        -------
        target : ndarray, shape (7,)
            The plan's positions at the end of the period.
        clearances : dict
            The tool clearances' minima over the period's physics steps.
        contacts : list of dict
            The worst contact per (object, key, link) over the period's physics steps.
        """
        step = self.dt / self.substeps
        clearances, contacts = {}, {}
        elapsed = self.sim_time - execution.started + step * np.arange(self.substeps + 1)
        targets = execution.plan.positions_at(elapsed)  # at each physics step's bounds
        for index in range(self.substeps):
            target = targets[index + 1]
            self.sim.command(targets[index], (target - targets[index]) / step)
            minima = self.sim.step(1)
            for key, value in minima.items():
                clearances[key] = min(value, clearances.get(key, np.inf))
            positions, _, efforts = self.sim.joint_state()
            execution.record_step(positions, target, efforts / self.sim.effort_limits)
            merge_contacts(contacts, self.sim.contacts(
                self.contact_margin, self.table_margin, self.zone_tolerance,
                self.zone_links_collide, minima, self.body_links_collide))
        execution.record_deviations(self.kin)
        return target, clearances, list(contacts.values())

    def _sim_stamp(self):
        """Return the simulated time as a builtin_interfaces/Time."""
        duration = cv.seconds_to_duration(self.sim_time)
        return Time(sec=duration.sec, nanosec=duration.nanosec)

    def _abort(self, why):
        """Report the running execution (if any) as preempted and hold the arm where it is."""
        execution = self.execution
        if execution is None:
            return
        self.execution = None
        self.sim.command(self.sim.positions(), np.zeros(len(JOINT_NAMES)))
        self.execution_pub.publish(cv.json_msg(
            self._report(execution, 'preempted', f'preempted by {why}')))

    # ---------------------------------------------------------------- snapshots

    def _on_snapshot(self, request, response):
        """Render the scene into a PNG file; answer its path."""
        try:
            folder = Path(self.snapshot_dir).expanduser()
            folder.mkdir(parents=True, exist_ok=True)
            self.snapshots += 1
            stamp = datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')
            path = folder / f'sim_{stamp}_{os.getpid()}_{self.snapshots:03d}.png'
            width, height = (int(v) for v in self.snapshot_size)
            image = self.sim.render(width, height, **self.camera)
            write_png(path, image)
        except (OSError, ValueError) as exc:
            response.success, response.message = False, f'snapshot failed: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success, response.message = True, str(path)
        return response

    def destroy_node(self):
        """Report an unfinished execution, disconnect PyBullet and destroy the node."""
        try:
            self._abort('shutdown')
            self._drop_pending('shutdown')
        except Exception:  # noqa: B902 - the context may already be shut down
            pass
        self.sim.close()
        return super().destroy_node()


def main(args=None):
    """Run sim_node (``sim_node --ros-args --params-file config/sim_node.yaml``).

    A signal leaves the context up until ``destroy_node`` has reported the execution it cuts
    short (``preempted by shutdown``) and a pending one.
    """
    return run_node(SimNode, args)
