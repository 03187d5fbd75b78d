"""The scripted user's ROS endpoint, shared by ``make demo`` and the system tests.

:class:`ScriptedUser` is an rclpy node (on a private context, or on the caller's executor):
it publishes the scene (``scene/obstacles``), the context (``task/context``) and requests
(``task/request``), forwards a trajectory to ``arm/joint_trajectory``, publishes
``feedback/trajectory``, calls ``adaptation/adapt`` and ``sim/snapshot``, and waits, always with
a timeout and on a condition (a message, an acknowledgement, a service answer), for what the
nodes answer. A wait that fails raises :class:`~coadapt_ros.clients.launch.DemoError` naming
the node, what it said and the end of its log.
"""

import json
import os
from pathlib import Path
import threading
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.clients.launch import DemoError, NODE_ORDER
from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions
from coadapt_ros.nodes.qos import topic_qos
from coadapt_ros.nodes.state_input import HISTORY_COMING
from coadapt_ros.rewards import RewardWeights

JOINTS = list(BAXTER_LEFT_JOINTS)
#: Topics the scripted user listens to.
LISTENED = {
    'imitation/trajectory': JointTrajectory, 'imitation/std': JointTrajectory,
    'imitation/status': String, 'adaptation/trajectory': JointTrajectory,
    'adaptation/status': String, 'feedback/status': String, 'learning/status': String,
    'learning/error': Float64, 'reward/weights': String, 'sim/execution': String,
    'sim/status': String, 'joint_states': JointState,
}
#: Topics the scripted user publishes, with the nodes that must read them before it does.
PUBLISHED = {
    'scene/obstacles': (MarkerArray, ('sim_node', 'imitation_node', 'adaptation_node',
                                      'learning_node', 'bag_recorder')),
    'task/context': (String, ('adaptation_node', 'learning_node', 'bag_recorder')),
    'task/request': (JointTrajectory, ('imitation_node', 'bag_recorder')),
    'feedback/trajectory': (JointTrajectory, ('feedback_node', 'bag_recorder')),
    'arm/joint_trajectory': (JointTrajectory, ('sim_node', 'bag_recorder')),
    'sim/set_joints': (JointState, ('sim_node',)),
}
#: Endpoints that show a node is up (its heavy start-up work is done before they exist).
READY_ENDPOINTS = {
    'sim_node': ('service', 'sim/snapshot'),
    'imitation_node': ('subscription', 'task/request'),
    'adaptation_node': ('service', 'adaptation/adapt'),
    'feedback_node': ('service', 'feedback/stop'),
    'learning_node': ('service', 'learning/reset'),
    'bag_recorder': ('subscription', 'feedback/trajectory'),
}


class Inbox:
    """Messages received on one topic, in order, with their arrival times.

    A subscription callback: the executor's thread appends, any thread reads.
    """

    def __init__(self):
        self.messages = []
        self.stamps = []
        self._lock = threading.Lock()

    def __call__(self, msg):
        """Store a message with its arrival time (time.monotonic)."""
        with self._lock:
            self.messages.append(msg)
            self.stamps.append(time.monotonic())

    def __len__(self):
        """Return the number of messages received so far."""
        return len(self.messages)

    def mark(self):
        """Return how many messages have arrived (to wait for later ones)."""
        return len(self.messages)

    def since(self, mark):
        """Return the messages that arrived after ``mark``."""
        return self.messages[mark:]

    @property
    def last(self):
        """Return the latest message or None."""
        return self.messages[-1] if self.messages else None


def json_of(msg):
    """Return the JSON object of a String message ({} when it is not one)."""
    try:
        return conversions.json_from_msg(msg)
    except ValueError:
        return {}


class ScriptedUser:
    """The scripted user's ROS endpoint: publishes what a person would, waits for the answers.

    Parameters
    ----------
    node : rclpy.node.Node, optional
        The user's node, spun by ``executor`` (e.g. a test harness'); when None, a node
        ``demo_user`` on a private context with its own executor, shut down by :meth:`close`.
    executor : rclpy executor, optional
        Spun while waiting (with ``node``: the executor it is on).
    nodes : sequence of str
        The nodes it works with (of :data:`NODE_ORDER`): what :meth:`wait_ready` waits for,
        and whether the scene is checked on sim_node.
    watchdog : object, optional
        ``check_alive()`` (raises :class:`DemoError` once a node process has exited) and
        ``tail(name)`` (the end of its log), as :class:`~coadapt_ros.clients.launch.NodeGroup`.
    execution_timeout : float
        Longest wait (s) for one simulated execution beyond its nominal duration.
    """

    def __init__(self, node=None, executor=None, nodes=NODE_ORDER, watchdog=None,
                 execution_timeout=30.0):
        self.context = None
        if node is None:
            self.context = Context()
            # No rclpy signal handlers: Ctrl-C stays a KeyboardInterrupt that stops the nodes.
            rclpy.init(context=self.context, args=[],
                       signal_handler_options=SignalHandlerOptions.NO)
            node = Node('demo_user', context=self.context)
            executor = SingleThreadedExecutor(context=self.context)
            executor.add_node(node)
        elif executor is None:
            raise ValueError('a ScriptedUser on a given node needs the executor that spins it')
        unknown = sorted(set(nodes) - set(NODE_ORDER))
        if unknown:
            raise ValueError(f'unknown nodes {unknown}; known: {NODE_ORDER}')
        self.node, self.executor, self.nodes = node, executor, tuple(nodes)
        self.watchdog = watchdog
        self.execution_timeout = execution_timeout
        self.execution_mark = None   # set by readapt(park_at=...)
        self.inbox = {}
        for topic, msg_type in LISTENED.items():
            self.inbox[topic] = Inbox()
            self.node.create_subscription(msg_type, topic, self.inbox[topic], topic_qos(topic))
        self.pub = {topic: self.node.create_publisher(msg_type, topic, topic_qos(topic))
                    for topic, (msg_type, _) in PUBLISHED.items()}
        self.snapshot_client = self.node.create_client(Trigger, 'sim/snapshot')
        self.adapt_client = self.node.create_client(Trigger, 'adaptation/adapt')
        self._sim_obstacles = []  # what sim_node last reported (it reports changes only)

    def close(self):
        """Destroy the node and shut the private context down (a given node is the caller's)."""
        if self.context is None:
            return
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _check_alive(self):
        if self.watchdog is not None:
            self.watchdog.check_alive()

    def _tail(self, node):
        return self.watchdog.tail(node) if self.watchdog is not None and node else ''

    # ------------------------------------------------------------------ waiting
    def spin_for(self, seconds):
        """Spin for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.02, max(deadline - time.monotonic(), 0)))

    def wait(self, predicate, timeout, what, node=None):
        """Spin until ``predicate()`` returns a truthy value; return it.

        Raises
        ------
        DemoError
            After ``timeout`` s (naming ``what`` and the end of ``node``'s log), or as soon as
            a node process has exited.
        """
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            self._check_alive()
            if time.monotonic() > deadline:
                tail = self._tail(node)
                detail = f'; the end of its log:\n{tail}' if tail else ''
                raise DemoError(f'timed out after {timeout:.0f} s waiting for {what}{detail}')
            self.executor.spin_once(timeout_sec=0.02)

    def _has_endpoint(self, node_name, kind, topic):
        """Return whether ``node_name`` has a subscription, publisher or service on ``topic``."""
        name = '/' + topic
        if kind == 'service':
            services = self.node.get_service_names_and_types_by_node(node_name, '/')
            return any(service == name for service, _ in services)
        infos = (self.node.get_subscriptions_info_by_topic(name) if kind == 'subscription'
                 else self.node.get_publishers_info_by_topic(name))
        return any(info.node_name == node_name for info in infos)

    def wait_ready(self, timeout=90.0, progress=print):
        """Wait until every node is up and reads what the user will publish."""
        pending = {name: READY_ENDPOINTS[name] for name in self.nodes}

        def ready():
            for name, (kind, topic) in list(pending.items()):
                try:
                    if self._has_endpoint(name, kind, topic):
                        progress(f'{name} is up ({kind} {topic} seen)')
                        del pending[name]
                except Exception:  # noqa: B902 - node not in the graph yet
                    pass
            return not pending
        self.wait(ready, timeout, 'the nodes to start: ' + ', '.join(pending))
        for topic, (_, readers) in PUBLISHED.items():
            readers = [name for name in readers if name in self.nodes]
            publisher = self.pub[topic]
            self.wait(lambda p=publisher, n=len(readers): p.get_subscription_count() >= n,
                      timeout, f'{len(readers)} readers of {topic} ({", ".join(readers)})')
        for client, node in ((self.snapshot_client, 'sim_node'),
                             (self.adapt_client, 'adaptation_node')):
            if node in self.nodes:
                self.wait(client.service_is_ready, timeout, f'the {client.srv_name} service',
                          node)
        if 'learning_node' in self.nodes:
            self.wait(lambda: self.inbox['reward/weights'].last, timeout,
                      'the latched reward/weights of learning_node', 'learning_node')

    # ------------------------------------------------------------------ the scene
    def set_scene(self, scene, timeout=15.0):
        """Publish the context and the obstacles; return once every reader has them.

        Every matched reader acknowledges both (reliable QoS), and sim_node, when it is one of
        the nodes, shows the new obstacles on ``sim/status``.
        """
        mark = self.inbox['sim/status'].mark()
        self.pub['task/context'].publish(String(data=scene.manipulated))
        self.pub['scene/obstacles'].publish(conversions.obstacle_markers(scene.obstacles))
        self.wait_acknowledged(('task/context', 'scene/obstacles'), timeout)
        wanted = sorted((o.kind, tuple(np.round(o.center, 6).tolist()))
                        for o in scene.obstacles)

        def shown():
            for msg in self.inbox['sim/status'].since(mark):
                data = json_of(msg)
                if data.get('status') != 'obstacles':
                    continue
                got = sorted((o['kind'], tuple(np.round(o['center'], 6).tolist()))
                             for o in data.get('obstacles', []))
                if got == wanted:
                    return True
            return False
        if 'sim_node' in self.nodes and wanted != self._sim_obstacles:
            self.wait(shown, timeout, 'sim_node to show the new obstacles', 'sim_node')
            self._sim_obstacles = wanted

    def wait_acknowledged(self, topics, timeout=15.0):
        """Wait until every matched reader has acknowledged what was published on ``topics``.

        Raises
        ------
        DemoError
            If a reader has not acknowledged within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        for topic in topics:
            left = Duration(nanoseconds=int(max(deadline - time.monotonic(), 0.0) * 1e9))
            if not self.pub[topic].wait_for_all_acked(left):
                self._check_alive()
                raise DemoError(f'a reader of {topic} did not acknowledge it within '
                                f'{timeout:.0f} s')

    # ------------------------------------------------------------------ imitation
    def request(self, start, goal, timeout=30.0, strict=True):
        """Publish a task/request; return the imitation dict (times, y_D, std, stamp, msg).

        With ``strict``, an imitation_node rejection meanwhile raises DemoError (without, it is
        taken for an earlier request's, e.g. after a flood of bad ones).
        """
        marks = {t: self.inbox[t].mark() for t in ('imitation/trajectory', 'imitation/std',
                                                   'imitation/status')}
        self.pub['task/request'].publish(conversions.task_request_msg(start, goal, JOINTS))

        def answered():
            for msg in self.inbox['imitation/status'].since(marks['imitation/status']):
                data = json_of(msg)
                if strict and data.get('status') in ('rejected', 'error'):
                    raise DemoError(f'imitation_node refused the request: {data.get("reason")}')
            trajectories = self.inbox['imitation/trajectory'].since(
                marks['imitation/trajectory'])
            stds = {stamp_of(m): m for m in self.inbox['imitation/std'].since(
                marks['imitation/std'])}
            for msg in reversed(trajectories):
                if stamp_of(msg) in stds:
                    return msg, stds[stamp_of(msg)]
            return None
        trajectory, std = self.wait(answered, timeout, 'imitation/trajectory and imitation/std',
                                    'imitation_node')
        times, y_D = conversions.trajectory_from_msg(trajectory, JOINTS)
        _, sigma = conversions.trajectory_from_msg(std, JOINTS)
        return {'times': times, 'y_D': y_D, 'std': sigma, 'stamp': stamp_of(trajectory),
                'msg': trajectory}

    # ------------------------------------------------------------------ adaptation
    def wait_adaptation(self, stamp, marks, timeout=90.0):
        """Return (status dict, trajectory or None) of the adaptation of imitation ``stamp``."""
        seconds = stamp[0] + stamp[1] * 1e-9

        def reported():
            for msg in self.inbox['adaptation/status'].since(marks['adaptation/status']):
                data = json_of(msg)
                if data.get('status') == 'rejected' and HISTORY_COMING in data.get('reason', ''):
                    continue  # a latched input found with the request: its history re-adapts
                if data.get('status') == 'rejected':
                    raise DemoError(f'adaptation_node rejected an input: {data.get("reason")}')
                if data.get('status') == 'stale':
                    continue  # a notice that a scene change outdated the latched trajectory
                if abs((data.get('imitation_stamp') or -1.0) - seconds) < 1e-6:
                    return data
            return None
        report = self.wait(reported, timeout, 'adaptation/status', 'adaptation_node')
        return report, self._adapted_trajectory(report, stamp, marks)

    def _adapted_trajectory(self, report, stamp, marks, timeout=10.0):
        """Return the published adapted trajectory (T, 7) of a report, None if unpublished."""
        if not report.get('published'):
            return None

        def published():
            for msg in reversed(self.inbox['adaptation/trajectory'].since(
                    marks['adaptation/trajectory'])):
                if stamp_of(msg) == stamp:
                    return msg
            return None
        msg = self.wait(published, timeout, 'adaptation/trajectory', 'adaptation_node')
        return conversions.trajectory_from_msg(msg, JOINTS)[1]

    def marks(self):
        """Return the current message count of every listened topic."""
        return {topic: inbox.mark() for topic, inbox in self.inbox.items()}

    def readapt(self, stamp, weights=None, timeout=90.0, park_at=None):
        """Call adaptation/adapt (latest inputs, latest weights); return (status, trajectory).

        With ``weights`` (RewardWeights), the call is repeated until adaptation_node's report
        says it adapted with them (it reads reward/weights, latched, on its own). With
        ``park_at`` (7,), the arm is parked there before every call (an executed call with
        older weights is cut short) and :attr:`execution_mark` is the ``sim/execution`` mark
        taken just before the call that answered.
        """
        deadline = time.monotonic() + timeout
        while True:
            if park_at is not None:
                self.park(park_at)
                self.execution_mark = self.inbox['sim/execution'].mark()
            marks = self.marks()
            future = self.adapt_client.call_async(Trigger.Request())
            response = self.wait(lambda: future.done() and future.result(),
                                 max(deadline - time.monotonic(), 0.0),
                                 'the adaptation/adapt service', 'adaptation_node')
            try:
                report = json.loads(response.message)
            except json.JSONDecodeError:
                raise DemoError(f'adaptation/adapt answered no JSON: {response.message!r}'
                                ) from None
            if weights is None or 'weights' not in report or \
                    RewardWeights.from_dict(report['weights']) == weights:
                return report, self._adapted_trajectory(report, stamp, marks)
            if time.monotonic() > deadline:
                raise DemoError('adaptation_node did not adapt with the learned weights '
                                f'within {timeout:.0f} s')

    # ------------------------------------------------------------------ simulator
    def wait_execution(self, mark, duration, timeout=None):
        """Return the sim/execution report of the next trajectory after ``mark``."""
        timeout = self.execution_timeout + duration if timeout is None else timeout

        def finished():
            for msg in self.inbox['sim/execution'].since(mark):
                data = json_of(msg)
                if data.get('status') == 'scheduled':  # waits for its stamp: not the end
                    continue
                if data.get('status') == 'rejected':
                    raise DemoError(f'sim_node rejected the trajectory: {data.get("reason")}')
                if (data.get('status') == 'preempted'
                        and data.get('reason') == 'preempted by sim/set_joints'):
                    continue  # a park cut an earlier run short (its report may come late)
                if data.get('status') == 'preempted':
                    raise DemoError('sim_node: the execution was preempted '
                                    f'({data.get("reason")})')
                return data
            return None
        return self.wait(finished, timeout, 'sim/execution (the simulated run)', 'sim_node')

    def park(self, positions, timeout=10.0):
        """Put the simulated arm at rest at ``positions`` (sim/set_joints).

        What the person does before each run, moving the arm back in zero-G mode: every run
        then starts where its request starts (adaptation_node plans from joint_states and
        would otherwise have to plan an approach). Returns once joint_states show it there.
        """
        mark = self.inbox['joint_states'].mark()
        self.pub['sim/set_joints'].publish(conversions.joint_state_msg(positions, JOINTS))

        def at_pose(msg):
            try:
                return np.allclose(conversions.joint_state_positions(msg, JOINTS), positions,
                                   atol=1e-4)
            except ValueError:  # e.g. a gripper's own joint_states, or a NaN: not the arm's
                return False

        def there():
            return any(at_pose(msg) for msg in self.inbox['joint_states'].since(mark))
        self.wait(there, timeout, 'joint_states at the parked pose', 'sim_node')

    def run_of(self, report, mark, duration):
        """Return the sim/execution report of an adapted run, or why none was sent.

        adaptation_node sends only what verifies as executed (``executed`` in its report);
        a refusal is shown as such instead of waiting for a run that never comes.
        """
        if report.get('executed') is False:
            return {'status': 'not sent', 'reason': report.get('execute_reason') or ''}
        return self.wait_execution(mark, duration)

    def execute(self, msg):
        """Forward a JointTrajectory to arm/joint_trajectory (start now); return the inbox mark."""
        mark = self.inbox['sim/execution'].mark()
        command = JointTrajectory(joint_names=list(msg.joint_names), points=list(msg.points))
        command.header.frame_id = msg.header.frame_id
        self.pub['arm/joint_trajectory'].publish(command)
        return mark

    def snapshot(self, target, timeout=30.0):
        """Render sim_node's scene (sim/snapshot) and move the PNG to ``target``; return it."""
        future = self.snapshot_client.call_async(Trigger.Request())
        response = self.wait(lambda: future.done() and future.result(), timeout,
                             'the sim/snapshot service', 'sim_node')
        if not response.success:
            raise DemoError(f'sim_node could not render a snapshot: {response.message}')
        target = Path(target)
        os.replace(response.message, target)
        return target

    def weights_table(self):
        """Return the latest reward/weights table learning_node published ({} before any)."""
        return json_of(self.inbox['reward/weights'].last) if self.inbox['reward/weights'].last \
            else {}

    # ------------------------------------------------------------------ feedback
    def _feedback_status(self, marks):
        """Return feedback_node's 'accepted' status since ``marks``; raise on a rejection."""
        for msg in self.inbox['feedback/status'].since(marks['feedback/status']):
            data = json_of(msg)
            if data.get('status') == 'rejected':
                raise DemoError(f'feedback_node rejected the feedback: {data.get("reason")}')
            if data.get('status') == 'accepted':
                return data
        return None

    def _learning_status(self, marks, taken=False):
        """Return learning_node's first 'updated', 'rejected' or 'error' status since marks.

        With ``taken``, also its first 'learning' or 'queued' (the feedback is being learned).
        """
        wanted = ('updated', 'rejected', 'error') + (('learning', 'queued') if taken else ())
        for msg in self.inbox['learning/status'].since(marks['learning/status']):
            data = json_of(msg)
            if data.get('status') in wanted:
                return data
        return None

    def give_feedback(self, trajectory, times, timeout=30.0, retry_after=1.0,
                      learn_timeout=600.0):
        """Publish feedback/trajectory; return the learning/status 'updated' dict with extras.

        ``timeout`` bounds each wait for an answer (feedback_node's, learning_node's first);
        once learning_node says it is learning, its update (the checked rule re-adapts dozens
        of times: up to minutes on a busy machine) is waited for up to ``learn_timeout``.

        Returns
        -------
        dict
            learning_node's report (error, alpha, iteration, ...) plus ``weights`` (the new
            reward/weights table) and ``learning_error`` (the learning/error value).
        """
        deadline = time.monotonic() + timeout
        while True:
            marks = self.marks()
            self.pub['feedback/trajectory'].publish(conversions.trajectory_msg(
                trajectory, JOINTS, times=times, frame_id='base'))
            accepted = self.wait(lambda: self._feedback_status(marks), timeout,
                                 'feedback/status from feedback_node', 'feedback_node')
            if accepted.get('learners') == 0:   # feedback_node has not matched learning_node
                if time.monotonic() > deadline:
                    raise DemoError(f'feedback_node: {accepted.get("warning")}')
                self.spin_for(retry_after)
                continue
            self.wait(lambda: self._learning_status(marks, taken=True), timeout,
                      'learning/status from learning_node', 'learning_node')
            report = self.wait(lambda: self._learning_status(marks), learn_timeout,
                               'learning_node to finish its update', 'learning_node')
            if report.get('status') == 'updated':
                break
            # Discovery is pairwise: learning_node may not have matched imitation_node's
            # latched topics yet. It says so; correct again after a backoff, as a user would.
            if 'has not been received' not in str(report.get('reason')) or \
                    time.monotonic() > deadline:
                raise DemoError(f'learning_node did not learn from the feedback: '
                                f'{report.get("status")}: {report.get("reason")}')
            self.spin_for(retry_after)
        errors = self.wait(lambda: self.inbox['learning/error'].since(marks['learning/error']),
                           timeout, 'learning/error', 'learning_node')
        weights = self.wait(lambda: self.inbox['reward/weights'].since(marks['reward/weights']),
                            timeout, 'the updated reward/weights', 'learning_node')
        return {**report, 'learning_error': float(errors[-1].data),
                'weights': json_of(weights[-1])}


def stamp_of(msg):
    """Return a message header stamp as (sec, nanosec)."""
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)
