"""Adaptation node: adapts each imitation trajectory to the latest scene, context and weights.

Topics and services (relative names)
------------------------------------
- in ``imitation/trajectory`` + ``imitation/std`` (JointTrajectory, latched), paired by header
  stamp; ``scene/obstacles`` (MarkerArray, latched); ``task/context`` (std_msgs/String, the
  manipulated object kind, latched, at most 64 printable characters); ``reward/weights``
  (std_msgs/String JSON weight table, latched); ``joint_states`` (the arm's measured state).
- out ``adaptation/trajectory`` (JointTrajectory, latched): only verified results, with the
  imitation's header stamp and times; ``adaptation/status`` (std_msgs/String JSON, latched,
  history 100): status, success, reason, timings, clearances, the weights used, executed /
  execute_reason / approach; one answer per request (``superseded`` when a newer one
  replaced it before it started), and ``stale`` as soon as a scene change makes the latched
  trajectory out of date;
  ``arm/joint_trajectory`` (JointTrajectory) when the ``execute`` parameter is true.
- service ``adaptation/adapt`` (std_srvs/Trigger): re-run on the latest inputs and answer with
  the status JSON.

Motion safety (``execute``): nothing moves unless asked and nothing moves unverified.

- Only a new request moves the arm: an imitation pair published while this node runs (each
  stamp once), or the service. Latched inputs of an earlier run (published before this node
  started, told by the message's source timestamp) and re-runs after a scene change prepare a
  plan (``adaptation/trajectory``) but send nothing.
- Every trajectory is verified with exact FK on the times it will be sent at (uneven times
  included), at its points and as executed between them (linear interpolation in joint space).
- What is sent starts where ``joint_states`` says the arm is: fresh (``state_timeout``) and at
  rest (``rest_speed``), the request's start within ``start_tolerance`` of it, or else a
  verified approach from the measured state is planned with the same planner and verifier
  (``approach:=plan``, with ``approach_margin`` of extra clearance) and sent in front of it,
  or nothing is sent (``approach:=refuse``). The status says what was done and why not.

Threading: the optimisation runs on a worker thread of its own, never on the executor thread,
so topics stay responsive while it works. The worker takes the latest job only (a flood of
requests never queues up work; every replaced request is answered ``superseded``). main()
spins a single-threaded executor: a multi-threaded one with exclusive callback groups delayed
requests by seconds. The service waits for its own job's result, blocking the executor
meanwhile (messages queue and are taken afterwards).
A change of the obstacle set re-adapts the latest imitation, since what was published was
verified against the old scene.
"""

import dataclasses
import sys
import threading
import time
import traceback

import numpy as np
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.adaptation import adapt, Verification, verify
from coadapt_ros.kinematics import approach_time, ArmKinematics
from coadapt_ros.learning import check_context_name, weights_from_table
from coadapt_ros.nodes import conversions, parameters, runtime
from coadapt_ros.nodes.adaptation_settings import adaptation_config, declare_adaptation_parameters
from coadapt_ros.nodes.adaptation_settings import stop_timeout
from coadapt_ros.nodes.contract_node import ContractNode
from coadapt_ros.nodes.worker import Worker
from coadapt_ros.util.resampling import minimum_jerk
from coadapt_ros.scene import Scene, Table


def check_weight_table(table):
    """Raise ValueError unless a ``reward/weights`` table is a valid weight table.

    Validated by :func:`coadapt_ros.learning.weights_from_table`, the weight store's parser.
    """
    weights_from_table(table, '__none__', ())


#: What ``execute`` does when the request's start is not where the arm is.
APPROACHES = ('plan', 'refuse')
#: Triggers whose verified result may be sent to the arm (a new request or the service).
MOVING_TRIGGERS = ('imitation', 'service')
#: History depth of the adaptation/status publisher (answers of a burst of requests).
STATUS_DEPTH = 100
#: Queue depth of the imitation subscriptions (a burst of requests).
IMITATION_DEPTH = 50
#: Approach lines tried, as divisors of ``approach_speed``, until one can be adapted.
APPROACH_SLOWDOWNS = (1, 2, 4)
#: Shortest planned approach (s): at 100 samples/s a rest-to-rest line of at least 100 samples,
#: which the planner then moves out of the zones.
APPROACH_MIN_DURATION = 1.0
#: Executed imitation stamps remembered (each is sent to the arm at most once).
MOVED_KEPT = 1000
#: Most points of an imitation (imitation_node's largest n_steps): 100 000 points would take
#: 870 MB and outlast the time limit, only to be refused as unverified.
MAX_IMITATION_POINTS = 10000


def approach_line(current, target, velocity_limits, speed_fraction, rate=100.0,
                  minimum=APPROACH_MIN_DURATION):
    """Return a rest-to-rest joint-space line (minimum-jerk timing) from the arm to a start.

    It is only the imitation the approach is adapted from: the planner moves it out of the
    obstacles' zones and the verifier checks the result like any other trajectory.

    Parameters
    ----------
    current, target : ndarray, shape (7,)
        Measured joint positions and the request's start (rad).
    velocity_limits : ndarray, shape (7,)
    speed_fraction : float
        Mean speed as a fraction of the velocity limits (the peak is 1.875 times it).
    rate : float
        Samples per second.
    minimum : float
        Shortest duration (s).

    Returns
    -------
    times : ndarray, shape (N,)
        From 0, evenly spaced, 20 <= N <= 1000.
    positions : ndarray, shape (N, 7)
    """
    current, target = np.asarray(current, float), np.asarray(target, float)
    duration = approach_time(current, target, velocity_limits, speed_fraction, minimum)
    n_points = int(np.clip(np.ceil(duration * rate) + 1, 20, 1000))
    times = np.linspace(0.0, duration, n_points)
    blend = minimum_jerk(times / duration)
    return times, current + blend[:, None] * (target - current)


class _Job:
    """One adaptation request: an immutable snapshot of the inputs plus its result slot."""

    def __init__(self, inputs, trigger):
        self.inputs = inputs
        self.trigger = trigger  # 'imitation', 'service', 'scene' or 'latched'
        self.done = threading.Event()
        self.report = None


class AdaptationNode(ContractNode):
    """Adapt imitation trajectories and publish only verified results."""

    def __init__(self, **kwargs):
        super().__init__('adaptation_node', **kwargs)
        self._declare_parameters()
        self._kin = ArmKinematics.baxter_left(tool_offset=tuple(self._tool_offset))
        self._table = Table()
        self._tracker = conversions.ObstacleTracker()
        self._task_context = ''  # not _context: rclpy's Node keeps its Context there
        self._weight_table = None
        self._imitation = {}     # stamp -> {'trajectory': msg, 'std': msg}, newest kept
        self._latest = None      # the newest complete imitation pair
        self._refusal = None     # why the last try was refused (the scene or context unknown)
        self._lock = threading.Lock()
        self._state = None       # (positions (7,), velocities (7,) or None, monotonic time)
        self._state_problem = None  # why the latest joint_states was unusable, if it was
        self._started_ns = time.time_ns()  # what was published before this is history
        self._moved = {}         # imitation stamps already sent to the arm (at most once)
        self._trajectory_pub = self.publisher(JointTrajectory, 'adaptation/trajectory')
        # latched like the contract says, but deeper: a burst of answers is not overwritten
        # before a reliable reader with a deep queue has them (late joiners still get the
        # latest; a depth-1 reader keeps only that)
        self._status_pub = self.create_publisher(String, 'adaptation/status', QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=STATUS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._arm_pub = self.publisher(JointTrajectory, 'arm/joint_trajectory')
        self.subscription(MarkerArray, 'scene/obstacles', self._on_obstacles)
        self.subscription(String, 'task/context', self._on_context)
        self.subscription(String, 'reward/weights', self._on_weights)
        self.subscription(JointState, 'joint_states', self._on_joint_state)
        for part in ('trajectory', 'std'):
            # two arguments: rclpy then passes the message info (its source timestamp);
            # latched like the contract, but a deeper queue, so a burst of requests is not
            # thinned out by this reader (each one gets an answer on adaptation/status)
            self.create_subscription(
                JointTrajectory, f'imitation/{part}',
                lambda msg, info, part=part: self._on_imitation(part, msg, info),
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMITATION_DEPTH,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.create_service(Trigger, 'adaptation/adapt', self._on_adapt)
        self._worker = Worker('adaptation', self._run, self._finish, latest_only=True,
                              superseded=self._on_superseded)
        self.get_logger().info('ready: waiting for imitation/trajectory and imitation/std')
        self.health.ready('waiting for imitation/trajectory and imitation/std')

    def destroy_node(self):
        """Stop the worker thread (after its running adaptation), then destroy the node."""
        timeout = stop_timeout(self)   # the running adaptation is waited out
        if not self._worker.stop(timeout):
            self.get_logger().error(f'the adaptation thread did not end within {timeout} s')
        return super().destroy_node()

    # ------------------------------------------------------------------ setup
    def _declare_parameters(self):
        # every parameter but tool_offset is read with get_parameter where it is used, so a
        # change applies from the next adaptation
        declare = parameters.declare
        declare_adaptation_parameters(self)
        declare(self, 'execute', False, 'also send verified results to arm/joint_trajectory',
                at_use=True)
        declare(self, 'fallback_to_imitation', False,
                'when adaptation fails, publish the imitation instead, but only if it verifies '
                'collision-free', at_use=True)
        declare(self, 'service_timeout', 30.0,
                'longest the adaptation/adapt service waits for its result (s)',
                value_range=(0.1, 3600.0), at_use=True)
        declare(self, 'context', 'leaking_bottle',
                'manipulated object kind used until task/context says otherwise',
                check=parameters.context_name, at_use=True)
        self._tool_offset = declare(self, 'tool_offset', [0.0, 0.0, 0.0],
                                    'tool point in the left_gripper frame (m), 3 numbers',
                                    read_only=True, check=parameters.finite_vector(3))
        declare(self, 'start_tolerance', 0.01,
                'largest joint difference (rad) between the measured joint_states and the '
                "request's start for the arm to count as there (keep it <= sim_node's)",
                value_range=(0.0, 0.5), at_use=True)
        declare(self, 'approach', 'plan',
                "with execute, when the request's start is not where the arm is: "
                '"plan" a verified approach from the measured state (adapted and '
                'verified like any trajectory) or "refuse" to move',
                constraints='one of: ' + ', '.join(APPROACHES),
                check=parameters.one_of(APPROACHES), at_use=True)
        declare(self, 'approach_margin', 0.01,
                'extra clearance (m) beyond d_k a planned approach aims for, for the '
                'controller\'s tracking error', value_range=(0.0, 0.2), at_use=True)
        declare(self, 'approach_speed', 0.3,
                'mean speed of a planned approach as a fraction of the velocity limits',
                value_range=(0.01, 0.5), at_use=True)
        declare(self, 'state_timeout', 0.5,
                'joint_states older than this (s, steady clock) do not count as the arm\'s '
                'state: nothing is sent to the arm', value_range=(0.01, 60.0), at_use=True)
        declare(self, 'rest_speed', 0.05,
                'fastest joint speed (rad/s) at which the arm counts as at rest; a moving arm '
                'is not sent a new trajectory', value_range=(0.0, 10.0), at_use=True)
        declare(self, 'command_lead', 0.5,
                "the arm command's header.stamp is the node's clock at sending plus this (s): "
                'a controller starts it on time unless delivery takes longer (a '
                'joint_trajectory_controller would then start it part-way), and a late or '
                'replayed one (a bag played again) is refused as late instead of moving the '
                'arm', value_range=(0.0, 5.0), at_use=True)

    # ------------------------------------------------------------------ inputs
    def _on_obstacles(self, msg):
        try:
            with self._lock:
                before = self._tracker.obstacles
                after = self._tracker.apply(msg)
        except ValueError as error:
            self._reject(f'scene/obstacles: {error}')
            return
        if after != before and self._latest is not None:
            # the published adaptation was verified against the old scene: say so at once
            # (latched, so late joiners learn it too)
            self._status_pub.publish(conversions.json_msg(dict(
                status='stale', success=False, stale=True,
                imitation_stamp=conversions.duration_to_seconds(
                    self._latest['trajectory'].header.stamp),
                reason='scene/obstacles changed: the latched adaptation/trajectory was '
                       'verified against the previous scene; re-adapting')))
        if (after != before or self._refusal) and self._latest is not None:
            # redo it (latched inputs arrive in any order, so the scene may come after the
            # imitation); after a refusal for an unknown scene, any scene message is worth a
            # new try
            self._resubmit('scene')

    def _on_context(self, msg):
        try:
            self._task_context = check_context_name(msg.data.strip())
        except ValueError as error:
            self._reject(f'task/context: {error}')
            return
        if self._refusal and self._latest is not None:
            self._resubmit('scene')

    def _on_joint_state(self, msg):
        if not all(name in msg.name for name in self._kin.joint_names):
            return  # e.g. gripper or head states on the same topic: not ours
        try:
            positions = conversions.joint_state_positions(msg, self._kin.joint_names)
            velocities = conversions.joint_state_velocities(msg, self._kin.joint_names)
        except ValueError as error:
            # the arm's latest state is unusable: it is unknown (nothing moves) until a good
            # one comes, and the status of a request says why
            self._state, self._state_problem = None, f'joint_states: {error}'
            self.get_logger().warning(self._state_problem, throttle_duration_sec=5.0)
            self.health.note(self._state_problem)
            return
        self._state, self._state_problem = (positions, velocities, time.monotonic()), None

    def _on_weights(self, msg):
        try:
            table = conversions.json_from_msg(msg)
            check_weight_table(table)
        except ValueError as error:
            self._reject(f'reward/weights: {error}')
            return
        self._weight_table = table

    def _on_imitation(self, part, msg, info=None):
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        pair = self._imitation.setdefault(key, {})
        pair[part] = msg
        # published before this node started: the latched history of an earlier run, which
        # may prepare a plan but never move the arm
        if info is not None and info['source_timestamp'] < self._started_ns:
            pair['history'] = True
        if 'trajectory' not in pair or 'std' not in pair:
            # keep only the stamps of the last few half-received pairs
            for old in list(self._imitation)[:-4]:
                del self._imitation[old]
            return
        del self._imitation[key]
        try:
            inputs = self._inputs(pair['trajectory'], pair['std'])
        except ValueError as error:
            self._reject(f'imitation: {error}')
            return
        self._latest = pair
        if self._refuse_unknown_inputs():
            return
        trigger = 'latched' if pair.get('history') or key in self._moved else 'imitation'
        self._worker.submit(_Job(inputs, trigger))

    def _refuse_unknown_inputs(self):
        """Refuse to plan while the scene or context cannot be trusted; return the reason.

        A publisher that cannot be matched, or a volatile one whose messages were lost, leaves
        the scene unknown, not empty (see ``StateSubscription.problem``). The refusal is
        reported on adaptation/status; the next scene or context message re-adapts (a re-run
        that moves nothing: a new request does that).
        """
        reason = self._refusal = self.input_problem()
        if reason is not None:
            self._reject(f'refusing to plan: {reason}')
        return reason

    def on_input_problem(self, reason):
        """Report a publisher of an input that cannot be matched on adaptation/status."""
        report = dict(status='input_error', success=False, reason=reason)
        self._status_pub.publish(conversions.json_msg(report))

    def _resubmit(self, trigger):
        """Adapt the latest imitation again on the current inputs; return the job or None."""
        if self._refuse_unknown_inputs():
            return None
        try:
            job = _Job(self._inputs(self._latest['trajectory'], self._latest['std']), trigger)
        except ValueError as error:
            self._reject(f'imitation: {error}')
            return None
        self._worker.submit(job)
        return job

    def _inputs(self, trajectory_msg, std_msg):
        """Snapshot everything one adaptation needs (raises ValueError on bad input)."""
        names = self._kin.joint_names
        times, y_d = conversions.trajectory_from_msg(trajectory_msg, names, min_points=2,
                                                     max_points=MAX_IMITATION_POINTS)
        std_times, std = conversions.trajectory_from_msg(std_msg, names, min_points=2,
                                                         max_points=MAX_IMITATION_POINTS)
        if std.shape != y_d.shape or not np.allclose(std_times, times):
            raise ValueError(f'imitation/std ({std.shape[0]} points) does not match '
                             f'imitation/trajectory ({y_d.shape[0]} points)')
        if np.any(std < 0.0):
            raise ValueError('imitation/std has negative standard deviations')
        with self._lock:
            obstacles = self._tracker.obstacles
        context = self._task_context or self.get_parameter('context').value.strip()
        scene = Scene(obstacles=obstacles, table=self._table, manipulated=context)
        weights = weights_from_table(self._weight_table, context, scene.obstacle_kinds())
        return dict(y_d=y_d, var_d=std ** 2, times=times, scene=scene, weights=weights,
                    header=trajectory_msg.header, context=context, state=self._state,
                    state_problem=self._state_problem, submitted=time.monotonic())

    # ------------------------------------------------------------------ service
    def _on_adapt(self, request, response):
        if self._latest is None:
            response.success = False
            response.message = conversions.to_json(dict(
                status='rejected', success=False, reason='no imitation trajectory yet'))
            return response
        job = self._resubmit('service')
        if job is None:
            reason = (f'refusing to plan: {self._refusal}' if self._refusal
                      else 'the latest imitation is unusable')
            response.success = False
            response.message = conversions.to_json(dict(
                status='rejected', success=False, reason=reason))
            return response
        if not job.done.wait(self.get_parameter('service_timeout').value):
            job.report = dict(status='timeout', success=False,
                              reason='no result within service_timeout')
        response.success = bool(job.report.get('success'))
        response.message = conversions.to_json(job.report)
        return response

    # ------------------------------------------------------------------ work (worker thread)
    def _run(self, job):
        """Adapt, verify, publish what verified and the status; return the status dict.

        ``job.report`` is the status dict as it is filled in (what a crash leaves of it).

        Only a new request (imitation published while this node runs, once per stamp) or the
        service moves the robot: re-runs after a scene change and the latched history that
        a restarted node receives prepare a plan (``adaptation/trajectory``) but send nothing
        to the arm. What is sent starts where ``joint_states`` says the arm is: either the
        request's start is within ``start_tolerance`` of it, or a verified approach is
        planned (``approach:=plan``), or nothing moves (the status says why).
        """
        inputs, trigger = job.inputs, job.trigger
        try:
            report, trajectory = self._adapt(inputs)
        except Exception as error:  # noqa: B902 - any failure must end in a status, not silence
            report = dict(status='error', success=False,
                          reason=f'{type(error).__name__}: {error}')
            trajectory = None
        report.update(trigger=trigger, context=inputs['context'],
                      weights=inputs['weights'].to_dict(),
                      n_obstacles=len(inputs['scene'].obstacles),
                      imitation_stamp=conversions.duration_to_seconds(inputs['header'].stamp),
                      published=False, fallback=report.get('fallback', False),
                      executed=False)
        job.report = report
        if trajectory is not None:
            self._publish(trajectory, inputs)
            report['published'] = True
            if self.get_parameter('execute').value:
                self._execute(trajectory, inputs, trigger, report)
        elif trigger == 'scene':  # what stays latched was verified against the old scene
            report['stale'] = True
            report['stale_reason'] = ('the latched adaptation/trajectory was verified against '
                                      'a previous scene and must not be used')
        # (two call sites: rclpy refuses a severity change at one, 'Logger severity cannot
        # be changed between calls')
        if report['success']:
            self.get_logger().info(f"adaptation {report['status']}: "
                                   f"{report['reason'] or 'verified'}")
        else:
            self.get_logger().warning(f"adaptation {report['status']}: {report['reason']}")
        timings = report.get('timings') or {}
        self.get_logger().debug(  # timings in s: total, wall, mean/max window; QP solves
            f"adaptation ({trigger}): context {inputs['context']!r}, "
            f"{report['n_obstacles']} obstacle(s), weights "
            f"{conversions.to_json(inputs['weights'].to_dict())}; status {report['status']}, "
            f"timings {conversions.to_json(timings)}, reward {report.get('reward')}, "
            f"clearances {conversions.to_json(report.get('clearances'))}")
        figures = dict(status=report['status'], n_obstacles=report['n_obstacles'],
                       **{f'timing_{k}': v for k, v in timings.items()})
        if report['success']:
            self.health.ok(f"adaptation {report['status']}", **figures)
        else:
            self.health.warn(f"adaptation {report['status']}: {report['reason']}", **figures)
        # last: a client acting on the status finds the diagnostics and the log already there
        self._status_pub.publish(conversions.json_msg(report))
        return report

    def _config(self, inputs, duration=None):
        if duration is None:
            duration = float(inputs['times'][-1] - inputs['times'][0])
        return adaptation_config(self, duration)

    def _check(self, trajectory, y_d, inputs, config, times):
        """Verify with exact FK on the times that will be sent (uneven times included)."""
        try:
            return verify(trajectory, y_d, inputs['scene'], self._kin, config, times=times)
        except ValueError as error:  # e.g. times that do not increase
            return Verification(False, f'the times to send are unusable: {error}',
                                np.zeros(0), np.zeros((0, 0)), 0.0, 0.0, 0.0, 0.0)

    def _adapt(self, inputs):
        """Return the status dict and the trajectory to publish (None: publish nothing)."""
        config = self._config(inputs)
        began = time.perf_counter()
        result = adapt(inputs['y_d'], inputs['var_d'], inputs['scene'], inputs['weights'],
                       self._kin, config)
        elapsed = time.perf_counter() - began
        kinds = [o.kind for o in inputs['scene'].obstacles]
        report = dict(
            status=str(result.status), success=bool(result.success), reason=result.reason,
            reward=result.reward,
            timings=dict(total=result.total_time, wall=elapsed,
                         mean_step=result.mean_step_time,
                         max_step=float(np.max(result.step_times, initial=0.0)),
                         windows=int(result.step_times.size), qp_solves=result.qp_solves),
            clearances=dict(obstacles=[dict(index=int(k), kind=kinds[int(k)], clearance=v)
                                       for k, v in sorted(result.min_clearance.items())],
                            table=result.table_clearance,
                            # whole arm: min over time, links and objects (null: no object)
                            body=result.body_clearance,
                            body_table=result.body_table_clearance),
            terminal_error=result.terminal_error)
        if not result.success:
            return report, self._fallback(inputs, report, config)
        if elapsed > config.time_limit:  # the budget is the node's promise, whatever the core
            report.update(status='time_limit', success=False,
                          reason=f'took {elapsed:.3f} s, over time_limit {config.time_limit} s')
            return report, self._fallback(inputs, report, config)
        check = self._check(result.trajectory, inputs['y_d'], inputs, config, inputs['times'])
        if not check.ok:  # belt and braces: never publish what does not verify here
            report.update(status='unverified', success=False, reason=check.reason)
            return report, self._fallback(inputs, report, config)
        return report, result.trajectory

    def _fallback(self, inputs, report, config):
        """Return the imitation if the fallback is enabled and it verifies, else None."""
        if not self.get_parameter('fallback_to_imitation').value:
            return None
        check = self._check(inputs['y_d'], inputs['y_d'], inputs, config, inputs['times'])
        report['fallback'] = bool(check.ok)
        if not check.ok:
            report['fallback_reason'] = f'the imitation does not verify either: {check.reason}'
        return inputs['y_d'] if check.ok else None

    def _publish(self, trajectory, inputs):
        names, times = self._kin.joint_names, inputs['times']
        self._trajectory_pub.publish(conversions.trajectory_msg(
            trajectory, names, times=times, frame_id=inputs['header'].frame_id,
            stamp=inputs['header'].stamp))

    def _execute(self, trajectory, inputs, trigger, report):
        """Send a verified trajectory to the arm if this trigger may move it and it is safe.

        Fills ``report`` with ``executed``, ``execute_reason`` and ``approach``.
        """
        if self._worker.stopping:   # shutting down: a request answered now moves nothing
            report['execute_reason'] = 'not sent to the arm: the node is shutting down'
            return
        if trigger not in MOVING_TRIGGERS:
            report['execute_reason'] = (
                'not sent to the arm: only a new request or adaptation/adapt moves it ('
                + ('latched input of an earlier run or an already executed request)'
                   if trigger == 'latched' else 're-adapted after a scene change)'))
            return
        try:
            times, positions, approach = self._motion(trajectory, inputs)
        except ValueError as error:
            report['execute_reason'] = f'not sent to the arm: {error}'
            self.get_logger().warning(report['execute_reason'])
            return
        stamp = inputs['header'].stamp   # marked first: never sent twice, whatever comes
        self._moved[(stamp.sec, stamp.nanosec)] = True
        for old in list(self._moved)[:-MOVED_KEPT]:  # bounded: the newest stamps only
            del self._moved[old]
        # stamped, not zero ("start on receipt"): a replay or a late delivery must not move
        lead = Duration(seconds=self.get_parameter('command_lead').value)
        self._arm_pub.publish(conversions.trajectory_msg(
            positions, self._kin.joint_names, times=times, frame_id=inputs['header'].frame_id,
            stamp=(self.get_clock().now() + lead).to_msg()))
        report.update(executed=True, approach=approach, execute_reason='')

    def _motion(self, trajectory, inputs):
        """Return the times (N,), positions (N, 7) and approach report of the arm command.

        Raises ValueError (the reason) when the arm's state is unknown, stale or moving, or
        the start is away and no verified approach can be had.
        """
        state = inputs['state']
        if state is None and inputs.get('state_problem'):
            raise ValueError(f"the latest {inputs['state_problem']}; the arm's state is "
                             'unknown')
        if state is None:
            raise ValueError("no joint_states received: the arm's state is unknown")
        current, velocities, received = state
        age = inputs['submitted'] - received  # when the request came
        if age > self.get_parameter('state_timeout').value:
            raise ValueError(f'the latest joint_states was {age:.2f} s old when the request '
                             f"came (state_timeout {self.get_parameter('state_timeout').value}"
                             ' s)')
        rest = self.get_parameter('rest_speed').value
        if velocities is not None and np.max(np.abs(velocities)) > rest:
            raise ValueError(f'the arm is moving ({np.max(np.abs(velocities)):.3f} rad/s > '
                             f'rest_speed {rest} rad/s); send the request when it is at rest')
        times = inputs['times'] - inputs['times'][0]
        gap = float(np.max(np.abs(trajectory[0] - current)))
        if gap <= self.get_parameter('start_tolerance').value:
            # verify checks the chords between the points too (what the controller executes)
            check = self._check(trajectory, trajectory, inputs, self._config(inputs), times)
            if not check.ok:
                raise ValueError('the trajectory, as executed between its points, does not '
                                 f'verify: {check.reason}')
            return times, trajectory, dict(planned=False, gap=gap)
        if self.get_parameter('approach').value == 'refuse':
            raise ValueError(f"the request's start is {gap:.3f} rad from the arm (more than "
                             'start_tolerance) and approach is "refuse"')
        line_times, line, result, config = self._plan_approach(current, trajectory[0], inputs)
        if not result.success:
            raise ValueError(f"the request's start is {gap:.3f} rad from the arm and no "
                             f'verified approach was found ({result.status}: {result.reason})')
        check = self._check(result.trajectory, line, inputs, config, line_times)
        if not check.ok:
            raise ValueError(f'the approach does not verify: {check.reason}')
        times = np.concatenate([line_times, line_times[-1] + times[1:]])
        positions = np.vstack([result.trajectory, trajectory[1:]])
        whole = self._check(positions, positions, inputs, self._config(inputs), times)
        if not whole.ok:
            raise ValueError('approach + trajectory, as executed between the points, does '
                             f'not verify: {whole.reason}')
        clearance = [float(v) for v in check.min_clearance]
        return times, positions, dict(planned=True, gap=gap, duration=float(line_times[-1]),
                                      points=int(line_times.size), min_clearance=clearance,
                                      table_clearance=float(check.table_clearance))

    def _plan_approach(self, current, start, inputs):
        """Adapt a rest-to-rest line from the arm to ``start``; slower lines if it fails.

        Returns the line's times (N,), the line (N, 7), the adaptation result and its config.
        The approach may dodge at twice its mean speed, never at the limits, so a controller
        tracks it closely; a line too quick to dodge the scene is retried at half and a
        quarter of its speed (longer approaches) before the request is refused.
        """
        speed = self.get_parameter('approach_speed').value
        for slower in APPROACH_SLOWDOWNS:
            if self._worker.stopping:   # each try may take time_limit: not at shutdown
                raise ValueError('the node is shutting down')
            line_times, line = approach_line(current, start, self._kin.velocity_limits,
                                             speed / slower)
            config = dataclasses.replace(
                self._config(inputs, duration=float(line_times[-1])),
                obstacle_margin=self.get_parameter('approach_margin').value,
                velocity_scale=min(1.0, 2.0 * speed))
            result = adapt(line, np.zeros_like(line), inputs['scene'],
                           self._weights_for_approach(inputs), self._kin, config)
            if result.success:
                break
        return line_times, line, result, config

    @staticmethod
    def _weights_for_approach(inputs):
        """Return the weights the approach is adapted with: the request's own."""
        return inputs['weights']

    def _finish(self, job, outcome, waiting):
        """Keep a run's status dict (worker thread); a run that raised is answered as an error."""
        try:
            if not isinstance(outcome, Exception):
                job.report = outcome
                return
            # what the run had filled in (e.g. executed) stays: it may have moved the arm
            job.report = dict(job.report or {}, status='error', success=False,
                              reason=f'{type(outcome).__name__}: {outcome}')
            if not self._worker.stopping:  # at shutdown the publisher may be gone
                self._on_crashed(job, outcome)
        finally:
            job.done.set()

    def _on_superseded(self, job):
        """Answer on adaptation/status a request that a newer one replaced before it started."""
        try:
            report = dict(status='superseded', success=False,
                          reason='a newer request replaced this one before it started',
                          trigger=job.trigger, context=job.inputs['context'],
                          imitation_stamp=conversions.duration_to_seconds(
                              job.inputs['header'].stamp), published=False, executed=False)
            job.report = report
            self._status_pub.publish(conversions.json_msg(report))
        finally:
            job.done.set()

    def _on_crashed(self, job, error):
        """Answer a request whose run raised (a bug) on the log, /diagnostics and the status."""
        self.get_logger().error(
            f'the adaptation run failed: {type(error).__name__}: {error}\n'
            + ''.join(traceback.format_exception(error)))
        self.health.warn(f'the adaptation run failed: {job.report["reason"]}')
        stamp = conversions.duration_to_seconds(job.inputs['header'].stamp)
        self._status_pub.publish(conversions.json_msg(dict(
            job.report, trigger=job.trigger, imitation_stamp=stamp)))

    def _reject(self, reason):
        report = dict(status='rejected', success=False, reason=reason)
        self.get_logger().warning(reason)
        self.health.warn(reason)
        self._status_pub.publish(conversions.json_msg(report))
        return report


def main(args=None):
    """Run the adaptation node until Ctrl-C; return the exit status.

    A single-threaded executor: the optimisation runs on the node's worker thread, so the
    executor only takes messages (a multi-threaded executor with exclusive callback groups
    delayed requests by seconds). The adaptation/adapt service blocks the executor while it
    waits for its result; messages arriving meanwhile queue and are taken afterwards.
    """
    return runtime.run_node(AdaptationNode, args)


if __name__ == '__main__':
    sys.exit(main())
