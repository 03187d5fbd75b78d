"""Learning node: co-active weight updates from accepted feedback, persisted and republished.

Topics and services (relative names)
------------------------------------
- in ``feedback/accepted`` (JointTrajectory): a correction of the latest adapted trajectory.
- in ``adaptation/trajectory`` (JointTrajectory, latched): what the feedback corrects; its
  header stamp names the imitation it was adapted from.
- in ``imitation/trajectory`` + ``imitation/std`` (latched), ``scene/obstacles`` (latched),
  ``task/context`` (latched): the rest of what the update needs. The scene and context are
  the ones current when the adapted trajectory arrived.
- out ``reward/weights`` (std_msgs/String JSON of the whole weight table, latched),
  ``learning/error`` (std_msgs/Float64), ``learning/status`` (std_msgs/String JSON).
- service ``learning/reset`` (std_srvs/Trigger): back to the initial weights (refused while
  updates run or wait).

Updates run on a thread of their own, one at a time in the order the feedback came (up to
:data:`QUEUE_LIMIT` wait; one more is rejected with the reason): a checked update of a
person's correction takes up to a minute, and the node keeps its inputs, /diagnostics and
the reset service answering meanwhile. ``learning/status`` says ``learning`` (or ``queued``,
with ``ahead``) when a feedback is taken, then ``updated`` (with ``waiting``), ``rejected``
or ``error``. At shutdown the waiting updates are dropped and the running one is abandoned
before its next re-adaptation: it is lost whole, never half-written (the store writes
atomically and reconciles its history on the next start), and its thread is joined (up to
``max(30 s, 2 x time_limit)``; the log says if it did not end) so that nothing is computing
while the process exits.

The update is the core's checked one by default (``rule: checked``): each step length is
re-adapted, with the same adaptation parameters as adaptation_node (``time_limit``, ``horizon``,
``mode``, and the duration of the adapted trajectory for its velocity limits), and weights are
kept only if the robot's next move comes no further from the correction
(:class:`coadapt_ros.learning.CoactiveLearner`). The status message reports the error before
and after, the kept step length and the adaptations it ran.

The weights live in ``weights_file`` (default ``$ROS_HOME/coadapt_ros/weights.yaml``, ROS_HOME
defaulting to ``~/.ros``), written atomically by the core's WeightStore; on start the node
reloads and republishes them. A broken file is reported and left untouched: the node then
refuses feedback until the file is fixed or ``learning/reset`` replaces it.
"""

import functools
import os
import sys
from pathlib import Path

import numpy as np
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros import adaptation
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.learning import check_weights_path, CoactiveLearner, LEARNING_RULES
from coadapt_ros.learning import check_context_name, WeightStore
from coadapt_ros.nodes import conversions, parameters, runtime
from coadapt_ros.nodes.adaptation_settings import adaptation_config, declare_adaptation_parameters
from coadapt_ros.nodes.adaptation_settings import stop_timeout
from coadapt_ros.nodes.contract_node import ContractNode
from coadapt_ros.nodes.worker import Abandoned, Worker
from coadapt_ros.scene import Scene, Table

#: How many imitation stamps are remembered for pairing with an adapted trajectory.
IMITATIONS_KEPT = 8
#: Feedbacks that may wait while an update runs (the feedback topic's depth); more are refused.
QUEUE_LIMIT = 10


def default_weights_file():
    """Return ``$ROS_HOME/coadapt_ros/weights.yaml`` (ROS_HOME defaults to ``~/.ros``)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join('~', '.ros')
    return Path(ros_home).expanduser() / 'coadapt_ros' / 'weights.yaml'


def _stamp_key(header):
    return (header.stamp.sec, header.stamp.nanosec)


def _parse(msg, names, what):
    """Return times and positions of a JointTrajectory; a ValueError names the message."""
    try:
        return conversions.trajectory_from_msg(msg, names, min_points=2)
    except ValueError as error:
        raise ValueError(f'{what}: {error}') from None


class LearningNode(ContractNode):
    """Pair feedback with what it corrects, update the weights, persist and publish them."""

    def __init__(self, **kwargs):
        super().__init__('learning_node', **kwargs)
        self._declare_parameters()
        self._kin = ArmKinematics.baxter_left(tool_offset=tuple(self._tool_offset))
        self._table = Table()
        self._tracker = conversions.ObstacleTracker()
        self._task_context = ''  # not _context: rclpy's Node keeps its Context there
        self._imitations = {}    # stamp -> {'trajectory': msg, 'std': msg}
        self._adapted = None     # dict(msg=..., scene=...) of the latest adapted trajectory
        self._weights_pub = self.publisher(String, 'reward/weights')
        self._error_pub = self.publisher(Float64, 'learning/error')
        self._status_pub = self.publisher(String, 'learning/status')
        # a path that can never hold weights is a start-up error, not a broken file to reset
        self._path = check_weights_path(self._weights_file or default_weights_file())
        self._store, self._learner, self._broken = self._open_store()
        self._updates = Worker(
            'learning', self._learn, lambda _, outcome, waiting: self._announce(outcome, waiting),
            limit=QUEUE_LIMIT, on_error=self._on_crash,
            full_reason='feedbacks are already being learned or waiting (at most {limit} wait): '
                        'send it again once learning/status says updated')
        self.subscription(MarkerArray, 'scene/obstacles', self._on_obstacles)
        self.subscription(String, 'task/context', self._on_context)
        for part in ('trajectory', 'std'):
            self.subscription(JointTrajectory, f'imitation/{part}',
                              functools.partial(self._on_imitation, part))
        self.subscription(JointTrajectory, 'adaptation/trajectory', self._on_adapted)
        self.subscription(JointTrajectory, 'feedback/accepted', self._on_feedback)
        self.create_service(Trigger, 'learning/reset', self._on_reset)

    def _declare_parameters(self):
        declare = parameters.declare
        self._weights_file = declare(
            self, 'weights_file', '',
            'YAML file of the learned weights; empty: $ROS_HOME/coadapt_ros/weights.yaml '
            '(ROS_HOME defaults to ~/.ros)', read_only=True)
        declare(self, 'context', 'leaking_bottle',
                'manipulated object kind used until task/context says otherwise',
                check=parameters.context_name, at_use=True)
        self._rule = declare(self, 'rule', 'checked',
                             'learning rule: "checked" (the paper\'s direction in each '
                             'feature\'s units, its length re-adapted and kept only if the '
                             'next move comes no further from the feedback) or "paper" '
                             '(Algorithm 1)', read_only=True,
                             constraints='one of: ' + ', '.join(LEARNING_RULES),
                             check=parameters.one_of(LEARNING_RULES))
        self._tolerance = declare(self, 'endpoint_tolerance', 0.05,
                                  'largest start/goal difference (rad) between a feedback and '
                                  'the adapted trajectory it corrects',
                                  value_range=(0.0, 3.2), read_only=True)
        self._tool_offset = declare(self, 'tool_offset', [0.0, 0.0, 0.0],
                                    'tool point in the left_gripper frame (m), 3 numbers',
                                    read_only=True, check=parameters.finite_vector(3))
        # the checked rule re-adapts: with adaptation_node's parameters
        declare_adaptation_parameters(self)

    def _adapt_config(self, times):
        """Return the adaptation settings of adaptation_node for a trajectory's sample times."""
        return adaptation_config(self, float(times[-1] - times[0]))

    def _open_store(self):
        """Load the weight store; a broken file is reported and never overwritten."""
        try:
            store = WeightStore(self._path)
        except (ValueError, OSError) as error:
            reason = (f'weights file {self._path} is unusable ({error}); it is left as it '
                      'is: fix it or call learning/reset to replace it')
            self._report('error', reason)
            self.health.error(reason)
            return None, None, reason
        self._publish_weights(store)
        self._report('ready', None, weights_file=str(self._path))
        self.health.ready(f'weights in {self._path}')
        return store, CoactiveLearner(store, self._rule, self._tolerance,
                                      adapter=self._adapt), None

    # ------------------------------------------------------------------ inputs
    def _on_obstacles(self, msg):
        try:
            self._tracker.apply(msg)
        except ValueError as error:
            self._report('rejected', f'scene/obstacles: {error}')

    def _on_context(self, msg):
        try:
            self._task_context = check_context_name(msg.data.strip())
        except ValueError as error:
            self._report('rejected', f'task/context: {error}')

    def _on_imitation(self, part, msg):
        self._imitations.setdefault(_stamp_key(msg.header), {})[part] = msg
        for old in list(self._imitations)[:-IMITATIONS_KEPT]:
            del self._imitations[old]

    def _on_adapted(self, msg):
        context = self._task_context or self.get_parameter('context').value.strip()
        scene = Scene(obstacles=self._tracker.obstacles, table=self._table,
                      manipulated=context)
        # an unheard scene is unknown, not empty: never learn from it (say why on feedback)
        self._adapted = dict(msg=msg, scene=scene, problem=self.input_problem())

    # ------------------------------------------------------------------ feedback
    def _on_feedback(self, msg):
        """Pair a feedback with what it corrects and queue its update (:meth:`_learn`)."""
        try:
            inputs = self._pair(msg)
            # the update may take a while: say at once that the feedback was taken
            self._updates.submit(inputs, taken=self._report_taken)
        except ValueError as error:
            self._reject_feedback(error)

    def _reject_feedback(self, error):
        """Report a refused feedback on /diagnostics, then learning/status (health first)."""
        self.health.note(f'feedback/accepted: {error}')
        self._report('rejected', f'feedback/accepted: {error}')

    def _report_taken(self, ahead):
        self._report('learning' if ahead == 0 else 'queued', None, ahead=ahead,
                     rule=self._rule)

    def _learn(self, inputs):
        """Run one queued update (update thread); return its UpdateReport."""
        return self._learner.update(**inputs, kin=self._kin)[1]

    def _announce(self, outcome, waiting):
        """Report an update's outcome (its report or error) on learning/status."""
        if isinstance(outcome, Abandoned):
            self.get_logger().warning(f'{outcome}; the weights are unchanged')
            return
        # (health first, then the status: a client acting on the status sees both)
        if isinstance(outcome, ValueError):
            self._reject_feedback(outcome)
            return
        if isinstance(outcome, Exception):
            if isinstance(outcome, OSError):  # the store keeps its old state when it fails
                reason = f'cannot save the weights to {self._path}: {outcome}'
            else:  # a bug must end in a status, not silence
                reason = f'the update failed: {type(outcome).__name__}: {outcome}'
            self.health.error(reason)
            self._report('error', reason)
            return
        report = outcome
        learned = self._store.table().get('objects', {}).get(report.manipulated)
        self.get_logger().debug(
            f'update of {report.manipulated!r} with {list(report.obstacle_kinds)}: error '
            f'{report.error:.6f}, iteration {conversions.to_json(report.iteration)}, alpha '
            f'{conversions.to_json(report.alpha)}, clipped {report.clipped}; weights now '
            f'{conversions.to_json(learned)}')
        self.health.ok('learning', learning_error=report.error,
                       iteration=conversions.to_json(report.iteration))
        self._publish_weights(self._store)
        self._error_pub.publish(Float64(data=report.error))
        self._report('updated', None, error=report.error, context=report.manipulated,
                     kinds=list(report.obstacle_kinds), alpha=report.alpha,
                     iteration=report.iteration, clipped=report.clipped, rule=report.rule,
                     error_after=report.error_after, step=report.step,
                     accepted=report.accepted, adaptations=report.adaptations,
                     waiting=waiting)

    def _pair(self, msg):
        """Return the learner's inputs for a feedback message, or raise ValueError why not."""
        if self._broken:
            raise ValueError(self._broken)
        if self._adapted is None:
            raise ValueError('nothing to correct: no adaptation/trajectory has been received')
        names = self._kin.joint_names
        adapted_msg, scene = self._adapted['msg'], self._adapted['scene']
        if self._adapted.get('problem'):
            raise ValueError(f'the scene or context of the adapted trajectory was unknown: '
                             f'{self._adapted["problem"]}')
        imitation = self._imitations.get(_stamp_key(adapted_msg.header), {})
        if len(imitation) < 2:
            raise ValueError('the imitation (trajectory and std) the adapted trajectory was '
                             'computed from has not been received')
        _, feedback = _parse(msg, names, 'the feedback')
        times, adapted = _parse(adapted_msg, names, 'the adaptation/trajectory it corrects')
        _, y_d = _parse(imitation['trajectory'], names, 'the imitation/trajectory')
        _, std = _parse(imitation['std'], names, 'the imitation/std')
        inputs = dict(adapted=adapted, feedback=feedback, y_D=y_d, var_D=np.square(std),
                      scene=scene, adapt_config=self._adapt_config(times))
        return inputs

    def _on_reset(self, request, response):
        busy = self._updates.pending()
        if busy:  # the queued feedback corrects trajectories of the weights it would reset
            response.success = False
            response.message = (f'reset refused: {busy} update(s) running or waiting; call it '
                                'again once learning/status says updated')
            self._report('rejected', f'learning/reset: {response.message}')
            return response
        try:
            if self._store is None:  # broken file: an explicit reset moves it aside
                kept = self._set_aside_broken_file()
                self._store = WeightStore(self._path)
                self._learner = CoactiveLearner(self._store, self._rule, self._tolerance,
                                                adapter=self._adapt)
                self._broken = None
                self.get_logger().warning(f'the broken weights file was kept as {kept}')
            self._store.reset()
        except (ValueError, OSError) as error:
            response.success = False
            response.message = f'reset failed: {error}'
            self._report('error', response.message)
            return response
        self._publish_weights(self._store)
        self.health.ready(f'weights reset; in {self._path}')
        response.success, response.message = True, f'weights reset; saved to {self._path}'
        self._report('reset', None, weights_file=str(self._path))
        return response

    def _set_aside_broken_file(self):
        """Rename the broken weights file to ``<name>.broken-<n>``; return the new path."""
        for n in range(1, 10000):
            kept = self._path.with_name(f'{self._path.name}.broken-{n}')
            if not kept.exists():
                os.replace(self._path, kept)
                return kept
        raise OSError(f'too many broken copies of {self._path}')

    def _on_crash(self, error):
        """Report an update that failed outside the learner (e.g. while publishing)."""
        self.get_logger().error(f'update failed: {type(error).__name__}: {error}')

    def _adapt(self, *args):
        """Re-adapt for the checked rule, unless the node is shutting down (update thread)."""
        self._updates.check_not_abandoned()
        return adaptation.adapt(*args)

    def destroy_node(self):
        """Abandon the running update and stop its thread, then the node."""
        timeout = stop_timeout(self)
        if not self._updates.stop(timeout):
            self.get_logger().error(f'the update thread did not end within {timeout} s')
        return super().destroy_node()

    def on_input_problem(self, reason):
        """Report a publisher of an input that cannot be matched on learning/status."""
        self._report('error', reason)

    # ------------------------------------------------------------------ output
    def _publish_weights(self, store):
        self._weights_pub.publish(conversions.json_msg(store.table()))

    def _report(self, status, reason, **extra):
        self._status_pub.publish(conversions.json_msg(dict(status=status, reason=reason,
                                                           **extra)))
        if reason:
            self.get_logger().warning(reason)
        else:
            self.get_logger().info(f'{status} {conversions.to_json(extra)}')


def main(args=None):
    """Run the learning node until Ctrl-C; return the exit status."""
    return runtime.run_node(LearningNode, args)


if __name__ == '__main__':
    sys.exit(main())
