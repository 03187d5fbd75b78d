"""The four core nodes together: in one process on one executor, and as separate processes.

The scripted user publishes the scene, the context and a request, reads the adapted
trajectory, corrects it (same start and goal, passing further to the side) and checks that
the weights are learned, persisted and used; then nodes are killed and restarted.
"""

import json
import signal
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.learning import learning_error, WeightStore
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.adaptation_node import AdaptationNode
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.learning_node import LearningNode
from coadapt_ros.resources import share_path
from node_fixtures import (BackgroundSpin, JOINTS, obstacles_msg, positions_of,
                           publish_at_rate, request, scenario, statuses)
from ros_utils import NodeProcess, RosHarness

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: Shorter trajectories than the default 200 keep each adaptation quick on a shared machine.
N_STEPS = 100


class User:
    """The scripted user and every observer topic of the system."""

    def __init__(self, ros):
        self.ros = ros
        node = self.node = ros.node('user')
        self.adapted = ros.collect(node, JointTrajectory, 'adaptation/trajectory', qos.LATCHED)
        self.adaptation_status = ros.collect(node, String, 'adaptation/status', qos.LATCHED)
        self.imitation_status = ros.collect(node, String, 'imitation/status', qos.STATUS)
        self.accepted = ros.collect(node, JointTrajectory, 'feedback/accepted', qos.TRAJECTORY)
        self.weights = ros.collect(node, String, 'reward/weights', qos.LATCHED)
        self.learning_status = ros.collect(node, String, 'learning/status', qos.STATUS)
        self.feedback_status = ros.collect(node, String, 'feedback/status', qos.STATUS)
        self.pubs = {topic: node.create_publisher(kind, topic, qos.topic_qos(topic))
                     for topic, kind in (('scene/obstacles', MarkerArray),
                                         ('task/context', String),
                                         ('task/request', JointTrajectory),
                                         ('feedback/trajectory', JointTrajectory))}
        self.adapt = node.create_client(Trigger, 'adaptation/adapt')

    def wait_for_system(self, timeout=60.0):
        """Wait until every input topic has its subscribers (all nodes are up)."""
        counts = {'scene/obstacles': 3, 'task/context': 2, 'task/request': 1,
                  'feedback/trajectory': 1}
        for topic, count in counts.items():
            assert self.ros.wait_for_subscribers(self.pubs[topic], count, timeout), topic

    def situation(self):
        """Publish the leaking-bottle scene and context; return start and goal."""
        scene, start, goal = scenario()
        # acknowledged by every node's readers before the request is published (a node reads
        # a state input with a volatile and, for a latched publisher, a latched reader)
        self.ros.deliver(self.pubs['scene/obstacles'], obstacles_msg(scene.obstacles),
                         subscribers=2 * 3, timeout=60.0)
        self.ros.deliver(self.pubs['task/context'], String(data=scene.manipulated),
                         subscribers=2 * 2, timeout=60.0)
        return start, goal

    def adaptation_after(self, count, timeout=90.0):
        """Wait for the first answer after the first ``count`` statuses; return it.

        ``stale`` notices (a scene change made the latched trajectory stale) answer no request.
        """
        def answers():
            return [s for s in statuses(self.adaptation_status)[count:]
                    if s['status'] != 'stale']
        assert self.ros.spin_until(lambda: len(answers()) > 0, timeout)
        return answers()[0]

    def request(self, start, goal, timeout=90.0):
        """Publish a task request; return the adaptation status it leads to."""
        count = len(self.adaptation_status)
        self.pubs['task/request'].publish(request(start, goal))
        return self.adaptation_after(count, timeout)

    def correct(self, timeout=120.0):
        """Correct the latest adapted trajectory: further to the side.

        Returns the learning status, the corrected trajectory (T, 7) and the feedback (T, 7).
        The checked update re-adapts up to 8 trials before it answers, so a busy machine takes
        tens of seconds.
        """
        assert self.ros.spin_until(lambda: len(self.adapted), timeout)
        times, y = positions_of(self.adapted.last)
        s = np.linspace(0.0, 1.0, len(times))[:, None]
        feedback = y + np.sin(np.pi * s) * np.array([0.12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        msg = conversions.trajectory_msg(feedback, JOINTS, times=times)
        for _ in range(5):
            reply = self._learning_reply(msg, timeout)
            # processes discover each other pairwise: the learner may not have been matched
            # to the imitation node's latched topics yet; it says so, and a resend succeeds
            if 'has not been received' not in (reply.get('reason') or ''):
                break
            self.ros.spin_for(1.0)  # the pause of this polling loop (it checks the reply)
        return reply, y, feedback

    def _learning_reply(self, msg, timeout):
        count = len(self.learning_status)
        self.pubs['feedback/trajectory'].publish(msg)

        def answered():
            return [s for s in statuses(self.learning_status)[count:]
                    if s['status'] in ('updated', 'rejected', 'error')]
        assert self.ros.spin_until(answered, timeout)
        return answered()[0]

    def latest_weights(self):
        """Return the latest reward/weights table."""
        return json.loads(self.weights.last.data)


def run_the_loop(user, weights_file):
    """Request, adapt, correct, learn, re-adapt with the learned weights."""
    user.wait_for_system()
    start, goal = user.situation()
    first = user.request(start, goal)
    assert first['success'] and first['published'], first
    learned, before, feedback = user.correct()
    assert learned['status'] == 'updated', learned
    assert user.ros.spin_until(
        lambda: user.weights.last is not None and
        'leaking_bottle' in user.latest_weights()['objects'], 10.0)
    assert user.latest_weights() == WeightStore(weights_file).table()
    # used: the next adaptation runs with the learned weights (the adaptation node says which
    # it used; it may hear the latched table a moment after this test did, so ask again)
    weights = WeightStore(weights_file).weights_for('leaking_bottle', ('bowl',)).to_dict()
    count = len(user.adapted)
    for _ in range(5):
        reply = user.ros.call(user.adapt, Trigger.Request(), timeout=90.0)
        assert reply.success, reply.message
        if json.loads(reply.message)['weights'] == weights:
            break
    assert json.loads(reply.message)['weights'] == weights, (reply.message, weights)
    # and they change the robot's next move, towards the correction
    assert learned['accepted'], learned  # the update kept new weights
    assert user.ros.spin_until(lambda: len(user.adapted) > count, 10.0)
    _, after = positions_of(user.adapted.last)
    assert np.max(np.abs(after - before)) > 1e-3
    assert learning_error(feedback, after) < learning_error(feedback, before)
    return start, goal


def test_in_one_process_on_one_executor(ros_domain_id, tmp_path):
    weights_file = tmp_path / 'weights.yaml'
    with RosHarness(multithreaded=True) as ros:
        ctx = ros.context
        ros.add(ImitationNode(context=ctx, parameter_overrides=[
            Parameter('n_steps', value=N_STEPS)]))
        ros.add(AdaptationNode(context=ctx, parameter_overrides=[
            Parameter('time_limit', value=60.0)]))
        ros.add(FeedbackNode(context=ctx))
        ros.add(LearningNode(context=ctx, parameter_overrides=[
            Parameter('weights_file', value=str(weights_file))]))
        user = User(ros)
        run_the_loop(user, weights_file)
        assert len(user.accepted) == 1 and len(positions_of(user.accepted.last)[0]) == 200


def _processes(weights_file):
    """Return the NodeProcess of each core node, configured from config/ plus overrides."""
    def proc(name, **params):
        return NodeProcess(name, params_file=share_path('config', f'{name}.yaml'),
                           params=params)
    return {'imitation_node': proc('imitation_node', n_steps=N_STEPS),
            'adaptation_node': proc('adaptation_node', time_limit=60.0),
            'feedback_node': proc('feedback_node'),
            'learning_node': proc('learning_node', weights_file=str(weights_file))}


def test_as_separate_processes_with_kills_restarts_and_a_flood(ros_domain_id, tmp_path):
    weights_file = tmp_path / 'weights.yaml'
    procs = _processes(weights_file)
    killed = []
    with RosHarness(multithreaded=True) as ros:
        try:
            for proc in procs.values():
                proc.start()
            for proc in procs.values():
                assert proc.wait_for_log('ready', timeout=60.0), proc.log()
            user = User(ros)
            start, goal = run_the_loop(user, weights_file)
            learned = user.latest_weights()

            # kill -9 the learner and the adapter; restarted, they get every latched input
            # back, the learner republishes the weights and the adapter adapts on its own
            for name in ('learning_node', 'adaptation_node'):
                procs[name].process.send_signal(signal.SIGKILL)
                procs[name].process.wait(timeout=10.0)
                killed.append(procs[name])
            weights_before = len(user.weights)
            status_before = len(user.adaptation_status)
            procs.update({k: v for k, v in _processes(weights_file).items()
                          if k in ('learning_node', 'adaptation_node')})
            procs['learning_node'].start()
            procs['adaptation_node'].start()
            for name in ('learning_node', 'adaptation_node'):
                assert procs[name].wait_for_log('ready', timeout=60.0), procs[name].log()
            assert ros.spin_until(lambda: len(user.weights) > weights_before, 60.0)
            assert user.latest_weights() == learned
            again = user.adaptation_after(status_before)
            assert again['success'], again

            # a 1 kHz flood of garbage on the user-facing inputs; then it still works
            bad = request(start, goal)
            bad.points[1].positions[0] = float('nan')
            last = request(start, goal)  # the flood's last feedback: one it answers apart
            last.points[1].positions[0] = float('inf')
            count = len(user.feedback_status)
            with BackgroundSpin(ros):
                publish_at_rate(user.pubs['task/request'], [bad] * 500, rate=1000.0)
                publish_at_rate(user.pubs['feedback/trajectory'], [bad] * 499 + [last],
                                rate=1000.0)
            # the request queues behind the flood: answered, the flood of requests is done
            assert user.request(start, goal)['success']
            assert ros.spin_until(lambda: any(  # and the feedback node got through its flood
                'infinite' in (s.get('reason') or '')
                for s in statuses(user.feedback_status)[count:]), 60.0)
            assert all(p.alive for p in procs.values()), {n: p.log() for n, p in procs.items()}
        except BaseException:
            for proc in [*killed, *procs.values()]:
                sys.stderr.write(f'--- log of {proc.name} ---\n{proc.log()}\n')
            raise
        finally:
            codes = {name: proc.stop() for name, proc in procs.items()}
            for proc in [*procs.values(), *killed]:
                proc.close()
    assert codes == {name: 0 for name in procs}, codes
