"""Imitation node: a ProMP learned from demonstrations, conditioned on each task request.

Topics (relative names)
-----------------------
- in ``task/request`` (trajectory_msgs/JointTrajectory, reliable): the 7 joint names and exactly
  two points, start and goal.
- in ``scene/obstacles`` (visualization_msgs/MarkerArray, latched): only used to refuse a start
  or goal whose tool point lies inside an obstacle.
- out ``imitation/trajectory`` (JointTrajectory, latched): the conditioned mean, ``n_steps``
  points over ``duration`` seconds. Its header stamp is unique per request (strictly
  increasing), so subscribers pair it with its std and later with its adaptation.
- out ``imitation/std`` (JointTrajectory, latched): same names, times and header stamp; the
  per-joint standard deviation sigma_j(t) in ``positions``.
- out ``imitation/status`` (std_msgs/String JSON, latched): ``ready`` or ``error`` after
  learning, then ``ok``, ``rejected`` or ``error`` (no model) for each request, with a reason;
  every report carries ``ready`` (the ProMP is learned), so a late subscriber knows. The
  ``ready`` report carries ``settings``: the rest trimming and covariance regularisation chosen
  from the demonstrations and their cross-validated error (``ProMP.selection``, see
  :func:`coadapt_ros.demonstrations.learn_imitation`).

``task/request`` is subscribed to before the ProMP is learned: a request sent during start-up
waits in the subscription's queue and is answered once learning is done.

If the demonstrations cannot be loaded the node keeps running, says why on the status topic
and answers every request with that error.
"""

import sys
import time

from builtin_interfaces.msg import Time
import numpy as np
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.adaptation import AdaptationConfig
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.nodes import conversions, parameters, runtime
from coadapt_ros.nodes.contract_node import ContractNode
from coadapt_ros.nodes.imitation_settings import declare_imitation_parameters
from coadapt_ros.nodes.imitation_settings import learn_node_imitation
from coadapt_ros.scene import endpoint_problems, Table


def check_endpoints(kin, table, obstacles, start, goal):
    """Raise ValueError when a start or goal configuration is unusable.

    The adaptation's endpoint rule (:func:`coadapt_ros.scene.endpoint_problems` with the
    default :class:`~coadapt_ros.adaptation.AdaptationConfig` tolerances and table margin),
    after the joint limits: a request the adaptation would refuse is refused here.

    Parameters
    ----------
    kin : ArmKinematics
        The arm.
    table : Table
        Its ``surface_height`` (m) bounds the tool point from below.
    obstacles : sequence of Obstacle
        Spheres the tool point must not be inside.
    start, goal : ndarray, shape (7,)
        Joint states (rad) in the arm's joint order.
    """
    config = AdaptationConfig()
    for name, q in (('start', start), ('goal', goal)):
        if not kin.within_limits(q, tol=config.limit_tol):
            outside = [kin.joint_names[j] for j in range(kin.n_joints)
                       if not kin.lower[j] <= q[j] <= kin.upper[j]]
            raise ValueError(f'{name} is outside the joint limits at {", ".join(outside)}')
    problems = endpoint_problems({'start': kin.fk(start), 'goal': kin.fk(goal)}, obstacles,
                                 table, config.clearance_tol, config.table_margin)
    if problems:
        raise ValueError('; '.join(problems))


class ImitationNode(ContractNode):
    """Learn a ProMP at start and publish its conditioned mean and std for each request."""

    def __init__(self, **kwargs):
        super().__init__('imitation_node', **kwargs)
        self._declare_parameters()
        self._kin = ArmKinematics.baxter_left(tool_offset=tuple(self._tool_offset))
        self._table = Table()
        self._tracker = conversions.ObstacleTracker()
        self._last_stamp_ns = -1
        self._status_pub = self.publisher(String, 'imitation/status')
        self._trajectory_pub = self.publisher(JointTrajectory, 'imitation/trajectory')
        self._std_pub = self.publisher(JointTrajectory, 'imitation/std')
        # subscribe before learning: requests sent meanwhile wait in the queue (depth 10) and
        # are answered once spinning starts; imitation/status is latched and says "ready"
        self._model, self._model_error = None, 'the ProMP is not learned yet'
        self.subscription(MarkerArray, 'scene/obstacles', self._on_obstacles)
        self.subscription(JointTrajectory, 'task/request', self._on_request)
        self._model, self._model_error = self._learn()

    # ------------------------------------------------------------------ setup
    def _declare_parameters(self):
        declare = parameters.declare
        # demonstrations, n_basis, n_steps, condition_noise: shared with learning_node
        declare_imitation_parameters(
            self, on_noise_change=lambda v: setattr(self, '_noise', float(v)))
        self._noise = self.get_parameter('condition_noise').value
        self._duration = declare(self, 'duration', 10.0,
                                 'time_from_start of the last published point (s)',
                                 value_range=(0.01, 3600.0),
                                 on_change=lambda v: setattr(self, '_duration', float(v)))
        self._tool_offset = declare(self, 'tool_offset', [0.0, 0.0, 0.0],
                                    'tool point in the left_gripper frame (m), 3 numbers',
                                    read_only=True, check=parameters.finite_vector(3))

    def _learn(self):
        """Fit the ProMP; on failure keep running and refuse requests with the reason."""
        try:
            model, paths = learn_node_imitation(self)
        except (ValueError, OSError) as error:
            reason = f'cannot learn from the demonstrations: {error}'
            self._report('error', reason)
            self.health.error(reason)
            return None, reason
        self._report('ready', None, demonstrations=model.n_demonstrations, sources=paths,
                     settings=model.selection)
        self.health.ready(f'ProMP learned from {model.n_demonstrations} demonstrations',
                          demonstrations=model.n_demonstrations)
        return model, None

    # ------------------------------------------------------------------ callbacks
    def _on_obstacles(self, msg):
        try:
            self._tracker.apply(msg)
        except ValueError as error:
            self._report('rejected', f'scene/obstacles: {error}')

    def _on_request(self, msg):
        if self._model is None:
            self._report('error', self._model_error)
            return
        began = time.perf_counter()
        try:
            start, goal = self._parse_request(msg)
            conditioned = self._model.condition(start, goal, noise=self._noise)
            mean = conditioned.mean()
            std = np.sqrt(np.clip(conditioned.variance(), 0.0, None))
        except ValueError as error:
            self._report('rejected', f'task/request: {error}')
            self.health.note(f'task/request: {error}')
            return
        elapsed = time.perf_counter() - began
        self.get_logger().debug(
            f'request: start {np.round(start, 3).tolist()}, goal {np.round(goal, 3).tolist()}; '
            f'conditioned in {elapsed * 1e3:.2f} ms, {mean.shape[0]} points over '
            f'{self._duration:g} s, max std {float(std.max()):.4f} rad, '
            f'{len(self._tracker)} obstacle(s) known')
        self.health.ok('answering requests', condition_time=elapsed)
        times = np.linspace(0.0, self._duration, mean.shape[0])
        stamp = self._unique_stamp()
        names = self._kin.joint_names
        self._trajectory_pub.publish(conversions.trajectory_msg(
            mean, names, times=times, frame_id='base', stamp=stamp))
        self._std_pub.publish(conversions.std_msg(
            std, names, times=times, frame_id='base', stamp=stamp))
        self._report('ok', None, stamp=conversions.duration_to_seconds(stamp),
                     max_std=float(std.max()))

    def _unique_stamp(self):
        """Return now as a header stamp, strictly later than the previous one."""
        now = self.get_clock().now().nanoseconds
        self._last_stamp_ns = max(now, self._last_stamp_ns + 1)
        return Time(sec=self._last_stamp_ns // 10**9, nanosec=self._last_stamp_ns % 10**9)

    def _parse_request(self, msg):
        start, goal = conversions.start_goal_from_msg(msg, self._kin.joint_names)
        check_endpoints(self._kin, self._table, self._tracker.obstacles, start, goal)
        return start, goal

    def on_input_problem(self, reason):
        """Report a publisher of an input that cannot be matched on imitation/status."""
        self._report('error', reason)

    # ------------------------------------------------------------------ output
    def _report(self, status, reason, **extra):
        report = dict(status=status, reason=reason, ready=self._model is not None or
                      status == 'ready', **extra)
        self._status_pub.publish(conversions.json_msg(report))
        if status in ('rejected', 'error'):
            self.get_logger().warning(reason)
        else:
            self.get_logger().info(f'{status}: {conversions.to_json(extra)}')


def main(args=None):
    """Run the imitation node until Ctrl-C; return the exit status."""
    return runtime.run_node(ImitationNode, args)


if __name__ == '__main__':
    sys.exit(main())
