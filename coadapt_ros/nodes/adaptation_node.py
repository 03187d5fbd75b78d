"""Adaptation node: adapts each imitation trajectory to the latest scene, context and weights.

Topics and services (relative names)
------------------------------------
- in ``imitation/trajectory`` + ``imitation/std`` (JointTrajectory, latched), paired by header
  stamp; ``scene/obstacles`` (MarkerArray, latched); ``task/context`` (std_msgs/String, the
  manipulated object kind, latched); ``reward/weights`` (std_msgs/String JSON weight table,
  latched).
- out ``adaptation/trajectory`` (JointTrajectory, latched): only verified results, with the
  imitation's header stamp and times; ``adaptation/status`` (std_msgs/String JSON, latched):
  status, success, reason, timings, clearances; ``arm/joint_trajectory`` (JointTrajectory) when
  the ``execute`` parameter is true.
- service ``adaptation/adapt`` (std_srvs/Trigger): re-run on the latest inputs and answer with
  the status JSON.

Threading: the optimisation runs on a worker thread of its own, never on the executor thread,
so topics and the service stay responsive while it works. The worker takes the latest job only
(a flood of requests never queues up work); the service waits for its own job's result, so
run the node on a multi-threaded executor (main() does) for other callbacks to go on meanwhile.
A change of the obstacle set re-adapts the latest imitation, since what was published was
verified against the old scene.
"""

import functools
import sys
import threading
import time

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.adaptation import AdaptationConfig, adapt, verify
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.learning import STORE_FORMAT
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.contract_node import ContractNode
from coadapt_ros.rewards import RewardWeights
from coadapt_ros.scene import Scene, Table


def weights_from_table(table, manipulated, kinds):
    """Return the weights to adapt with from a ``reward/weights`` table.

    Mirrors ``WeightStore.weights_for`` on the JSON table that the learning node publishes
    (``WeightStore.table()``): learned weights of the keys that have some, the table's initial
    weights otherwise.

    Parameters
    ----------
    table : dict or None
        The decoded JSON; None (nothing received yet) gives the paper's initial weights.
    manipulated : str
        Manipulated object kind.
    kinds : sequence of str
        Obstacle kinds of the scene.

    Returns
    -------
    RewardWeights
        Inside the box C.
    """
    if table is None:
        return RewardWeights.initial(kinds)
    if not isinstance(table, dict) or table.get('format') != STORE_FORMAT:
        raise ValueError(f'not a weight table (expected "format": "{STORE_FORMAT}")')
    initial = RewardWeights.from_dict(table['initial']) if 'initial' in table else \
        RewardWeights.initial()
    objects = table.get('objects') or {}
    if not isinstance(objects, dict):
        raise ValueError('"objects" must be a mapping of manipulated kind -> weights')
    base = initial.for_kinds(kinds)
    entry = objects.get(manipulated)
    if entry is None:
        return base
    try:
        learned = entry.get('obstacles') or {}
        blocks = {kind: learned[kind]['weights'] if kind in learned else base.obstacle[kind]
                  for kind in kinds}
        weights = RewardWeights(w_D=entry['w_D'], w_C=entry['w_C'], obstacle=blocks,
                                w_B=entry['w_B'], w_S=entry['w_S'])
    except (KeyError, TypeError, AttributeError) as error:
        raise ValueError(f'weights of {manipulated!r} are malformed ({error!r})') from None
    if not weights.in_box():
        raise ValueError(f'weights of {manipulated!r} lie outside the box C')
    return weights


def check_weight_table(table):
    """Raise ValueError unless every entry of a ``reward/weights`` table is usable."""
    weights_from_table(table, '__none__', ())
    for manipulated, entry in (table.get('objects') or {}).items():
        kinds = tuple(sorted((entry.get('obstacles') or {}) if isinstance(entry, dict) else ()))
        weights_from_table(table, manipulated, kinds)


#: Adaptation modes of :class:`coadapt_ros.adaptation.AdaptationConfig`.
MODES = ('mpc', 'whole')


class _Job:
    """One adaptation request: an immutable snapshot of the inputs plus its result slot."""

    def __init__(self, inputs, trigger):
        self.inputs = inputs
        self.trigger = trigger  # 'imitation', 'service' or 'scene'
        self.done = threading.Event()
        self.report = None


class _Worker:
    """A single background thread that runs the latest submitted job (latest wins)."""

    def __init__(self, run):
        self._run = run
        self._cv = threading.Condition()
        self._job = None
        self._stopping = False
        self._thread = threading.Thread(target=self._loop, name='adaptation', daemon=True)
        self._thread.start()

    def submit(self, job):
        with self._cv:
            superseded, self._job = self._job, job
            self._cv.notify()
        if superseded is not None:  # never started: tell a waiting caller what happened
            superseded.report = dict(status='superseded', success=False,
                                     reason='a newer request replaced this one')
            superseded.done.set()

    def stop(self):
        with self._cv:
            self._stopping = True
            self._cv.notify()
        self._thread.join(timeout=5.0)

    def _loop(self):
        while True:
            with self._cv:
                while self._job is None and not self._stopping:
                    self._cv.wait()
                if self._stopping:
                    return
                job, self._job = self._job, None
            try:
                job.report = self._run(job.inputs, job.trigger)
            except Exception as error:  # noqa: B902 - a bug must not kill the worker thread
                job.report = dict(status='error', success=False,
                                  reason=f'{type(error).__name__}: {error}')
            job.done.set()


class AdaptationNode(ContractNode):
    """Adapt imitation trajectories and publish only verified results."""

    def __init__(self, **kwargs):
        super().__init__('adaptation_node', **kwargs)
        self._declare_parameters()
        self._kin = ArmKinematics.baxter_left(tool_offset=tuple(self._tool_offset))
        self._table = Table()
        self._tracker = conversions.ObstacleTracker()
        self._context = ''
        self._weight_table = None
        self._imitation = {}     # stamp -> {'trajectory': msg, 'std': msg}, newest kept
        self._latest = None      # the newest complete imitation pair
        self._lock = threading.Lock()
        self._trajectory_pub = self.publisher(JointTrajectory, 'adaptation/trajectory')
        self._status_pub = self.publisher(String, 'adaptation/status')
        self._arm_pub = self.publisher(JointTrajectory, 'arm/joint_trajectory')
        self.subscription(MarkerArray, 'scene/obstacles', self._on_obstacles)
        self.subscription(String, 'task/context', self._on_context)
        self.subscription(String, 'reward/weights', self._on_weights)
        for part in ('trajectory', 'std'):
            self.subscription(JointTrajectory, f'imitation/{part}',
                              functools.partial(self._on_imitation, part))
        self.create_service(Trigger, 'adaptation/adapt', self._on_adapt,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self._worker = _Worker(self._run)
        self.get_logger().info('ready: waiting for imitation/trajectory and imitation/std')

    def destroy_node(self):
        """Stop the worker thread, then destroy the node."""
        self._worker.stop()
        return super().destroy_node()

    # ------------------------------------------------------------------ setup
    def _declare_parameters(self):
        declare = qos.declare
        declare(self, 'time_limit', 5.0,
                'wall-clock budget of one adaptation (s); over it the result is a failure and '
                'nothing is published', value_range=(1e-4, 600.0))
        declare(self, 'horizon', 11, 'MPC prediction horizon T_p (samples)',
                value_range=(1, 1000))
        mode = declare(self, 'mode', 'mpc', 'adaptation mode: "mpc" (receding horizon) or '
                       '"whole" (one SQP over the whole trajectory)',
                       constraints='one of: ' + ', '.join(MODES))
        if mode not in MODES:
            raise ValueError(f'parameter mode must be one of {MODES}, got {mode!r}')
        self.add_on_set_parameters_callback(self._check_new_parameters)
        declare(self, 'execute', False, 'also send verified results to arm/joint_trajectory')
        declare(self, 'fallback_to_imitation', False,
                'when adaptation fails, publish the imitation instead, but only if it verifies '
                'collision-free')
        declare(self, 'service_timeout', 30.0,
                'longest the adaptation/adapt service waits for its result (s)',
                value_range=(0.1, 3600.0))
        declare(self, 'context', 'leaking_bottle',
                'manipulated object kind used until task/context says otherwise')
        self._tool_offset = declare(self, 'tool_offset', [0.0, 0.0, 0.0],
                                    'tool point in the left_gripper frame (m), 3 numbers',
                                    read_only=True)

    @staticmethod
    def _check_new_parameters(params):
        for param in params:
            if param.name == 'mode' and param.value not in MODES:
                return SetParametersResult(successful=False,
                                           reason=f'mode must be one of {MODES}')
        return SetParametersResult(successful=True)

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
            # the published adaptation was verified against the old scene: redo it (latched
            # inputs arrive in any order, so the scene may come after the imitation)
            self._resubmit('scene')

    def _on_context(self, msg):
        self._context = msg.data.strip()

    def _on_weights(self, msg):
        try:
            table = conversions.json_from_msg(msg)
            check_weight_table(table)
        except ValueError as error:
            self._reject(f'reward/weights: {error}')
            return
        self._weight_table = table

    def _on_imitation(self, part, msg):
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        pair = self._imitation.setdefault(key, {})
        pair[part] = msg
        if len(pair) < 2:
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
        self._worker.submit(_Job(inputs, 'imitation'))

    def _resubmit(self, trigger):
        """Adapt the latest imitation again on the current inputs; return the job or None."""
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
        times, y_d = conversions.trajectory_from_msg(trajectory_msg, names, min_points=2)
        std_times, std = conversions.trajectory_from_msg(std_msg, names, min_points=2)
        if std.shape != y_d.shape or not np.allclose(std_times, times):
            raise ValueError(f'imitation/std ({std.shape[0]} points) does not match '
                             f'imitation/trajectory ({y_d.shape[0]} points)')
        if np.any(std < 0.0):
            raise ValueError('imitation/std has negative standard deviations')
        with self._lock:
            obstacles = self._tracker.obstacles
        context = self._context or self.get_parameter('context').value
        scene = Scene(obstacles=obstacles, table=self._table, manipulated=context)
        weights = weights_from_table(self._weight_table, context, scene.obstacle_kinds())
        return dict(y_d=y_d, var_d=std ** 2, times=times, scene=scene, weights=weights,
                    header=trajectory_msg.header, context=context)

    # ------------------------------------------------------------------ service
    def _on_adapt(self, request, response):
        if self._latest is None:
            response.success = False
            response.message = conversions.to_json(dict(
                status='rejected', success=False, reason='no imitation trajectory yet'))
            return response
        job = self._resubmit('service')
        if job is None:
            response.success = False
            response.message = conversions.to_json(dict(
                status='rejected', success=False, reason='the latest imitation is unusable'))
            return response
        if not job.done.wait(self.get_parameter('service_timeout').value):
            job.report = dict(status='timeout', success=False,
                              reason='no result within service_timeout')
        response.success = bool(job.report.get('success'))
        response.message = conversions.to_json(job.report)
        return response

    # ------------------------------------------------------------------ work (worker thread)
    def _run(self, inputs, trigger):
        """Adapt, verify, publish what verified and the status; return the status dict.

        Results of a re-run after a scene change are not sent to the arm even with
        ``execute``: only a new request (imitation) or the service moves the robot.
        """
        try:
            report, trajectory = self._adapt(inputs)
        except Exception as error:  # noqa: B902 - any failure must end in a status, not silence
            report = dict(status='error', success=False,
                          reason=f'{type(error).__name__}: {error}')
            trajectory = None
        report.update(trigger=trigger, context=inputs['context'],
                      n_obstacles=len(inputs['scene'].obstacles),
                      imitation_stamp=conversions.duration_to_seconds(inputs['header'].stamp),
                      published=trajectory is not None, fallback=report.get('fallback', False))
        if trajectory is not None:
            self._publish(trajectory, inputs, to_arm=trigger != 'scene')
        self._status_pub.publish(conversions.json_msg(report))
        log = self.get_logger().info if report['success'] else self.get_logger().warning
        log(f"adaptation {report['status']}: {report['reason'] or 'verified'}")
        return report

    def _config(self, inputs):
        duration = float(inputs['times'][-1] - inputs['times'][0])
        return AdaptationConfig(time_limit=self.get_parameter('time_limit').value,
                                horizon=self.get_parameter('horizon').value,
                                mode=self.get_parameter('mode').value,
                                velocity_limits=duration > 0.0,
                                duration=duration if duration > 0.0 else 1.0)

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
        check = verify(result.trajectory, inputs['y_d'], inputs['scene'], self._kin, config)
        if not check.ok:  # belt and braces: never publish what does not verify here
            report.update(status='unverified', success=False, reason=check.reason)
            return report, self._fallback(inputs, report, config)
        return report, result.trajectory

    def _fallback(self, inputs, report, config):
        """Return the imitation if the fallback is enabled and it verifies, else None."""
        if not self.get_parameter('fallback_to_imitation').value:
            return None
        check = verify(inputs['y_d'], inputs['y_d'], inputs['scene'], self._kin, config)
        report['fallback'] = bool(check.ok)
        if not check.ok:
            report['fallback_reason'] = f'the imitation does not verify either: {check.reason}'
        return inputs['y_d'] if check.ok else None

    def _publish(self, trajectory, inputs, to_arm):
        names, times = self._kin.joint_names, inputs['times']
        self._trajectory_pub.publish(conversions.trajectory_msg(
            trajectory, names, times=times, frame_id=inputs['header'].frame_id,
            stamp=inputs['header'].stamp))
        if to_arm and self.get_parameter('execute').value:
            command = conversions.trajectory_msg(trajectory, names, times=times,
                                                 frame_id=inputs['header'].frame_id)
            self._arm_pub.publish(command)  # zero stamp: start now, not at the imitation's

    def _reject(self, reason):
        report = dict(status='rejected', success=False, reason=reason)
        self._status_pub.publish(conversions.json_msg(report))
        self.get_logger().warning(reason)
        return report


def main(args=None):
    """Run the adaptation node until Ctrl-C; return the exit status.

    A multi-threaded executor lets topics be taken while the service waits for its result.
    """
    return qos.run_node(AdaptationNode, args, multithreaded=True)


if __name__ == '__main__':
    sys.exit(main())
