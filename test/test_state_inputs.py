"""State inputs: default-QoS (volatile) and latched publishers are heard; unheard ones refused.

With only imitation_node and adaptation_node running, a default-QoS
publisher of one bowl plus a request gives a trajectory that clears the bowl, or a clear
refusal; never a success with 0 obstacles.
"""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.adaptation import verify
from coadapt_ros.nodes import qos
from coadapt_ros.nodes.adaptation_node import AdaptationNode
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.state_input import StateSubscription
from node_fixtures import obstacles_msg, positions_of, request, scenario, statuses

pytestmark = pytest.mark.ros

#: What most perception and user code publishes with: rclpy's default (reliable, volatile).
DEFAULT_QOS = QoSProfile(depth=10)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


# ------------------------------------------------------------------ StateSubscription alone

class Reader:
    """A node with one StateSubscription on 'state', recording what reaches the callback."""

    def __init__(self, ros):
        self.node = ros.node('reader')
        self.messages, self.problems = [], []
        self.state = StateSubscription(self.node, String, 'state',
                                       lambda msg: self.messages.append(msg.data),
                                       on_problem=self.problems.append)

    def data(self):
        return list(self.messages)


def test_latched_history_and_default_qos_publishers_are_heard_once_each(ros):
    writer = ros.node('writer')
    latched = writer.create_publisher(String, 'state', qos.LATCHED)
    latched.publish(String(data='before'))      # published before the reader exists
    reader = Reader(ros)
    volatile = writer.create_publisher(String, 'state', DEFAULT_QOS)
    assert ros.spin_until(lambda: reader.data() == ['before'], timeout=10.0)
    assert ros.wait_for_subscribers(volatile, count=1, timeout=10.0)
    assert ros.spin_until(lambda: latched.get_subscription_count() == 2, timeout=10.0)
    latched.publish(String(data='latched'))     # reaches both readers: taken once
    assert ros.spin_until(lambda: len(reader.data()) >= 2, timeout=10.0)
    volatile.publish(String(data='volatile'))
    assert ros.spin_until(lambda: len(reader.data()) >= 3, timeout=10.0)
    ros.settle(writer, reader.node)  # any second copy has been taken too
    assert reader.data() == ['before', 'latched', 'volatile']
    assert reader.problems == [] and reader.state.problem() is None


def test_a_best_effort_publisher_is_a_problem_that_is_reported(ros):
    reader = Reader(ros)
    writer = ros.node('writer')
    writer.create_publisher(String, 'state', BEST_EFFORT)
    assert ros.spin_until(lambda: reader.problems, timeout=10.0)
    assert 'RELIABILITY' in reader.problems[0]
    assert 'best_effort' in reader.state.problem()


def test_a_volatile_publisher_that_was_never_heard_leaves_the_state_unknown(ros):
    reader = Reader(ros)
    writer = ros.node('writer')
    volatile = writer.create_publisher(String, 'state', DEFAULT_QOS)
    assert ros.wait_for_publishers(reader.node, 'state', timeout=10.0)
    assert 'no message received yet' in reader.state.problem()
    assert ros.wait_for_subscribers(volatile, count=1, timeout=10.0)
    volatile.publish(String(data='now'))
    assert ros.spin_until(lambda: reader.data() == ['now'], timeout=10.0)
    assert reader.state.problem() is None


# ------------------------------------------------------------------ imitation + adaptation

class Pipeline:
    """imitation_node and adaptation_node, plus the test's user with its publishers."""

    def __init__(self, ros, demos, user=None):
        self.ros = ros
        self.user = user or ros.node('user')
        self.nodes = (ros.add(ImitationNode(context=ros.context, parameter_overrides=[
            Parameter('demonstrations', value=[str(demos)])])),
                      ros.add(AdaptationNode(context=ros.context, parameter_overrides=[
                          Parameter('time_limit', value=60.0)])))
        self.status = ros.collect(self.user, String, 'adaptation/status', qos.LATCHED)
        self.trajectory = ros.collect(self.user, JointTrajectory, 'adaptation/trajectory',
                                      qos.LATCHED)
        self.requests = self.user.create_publisher(JointTrajectory, 'task/request',
                                                   qos.TRAJECTORY)
        self.scene, self.start, self.goal = scenario()

    def request(self):
        """Send the scenario's request; return the adaptation statuses that follow."""
        assert self.ros.wait_for_subscribers(self.requests, timeout=30.0)
        count = len(self.status)
        self.requests.publish(request(self.start, self.goal))
        assert self.ros.spin_until(lambda: len(self.status) > count, timeout=60.0)
        return statuses(self.status)[count:]

    def deliver(self, publisher, msg, subscribers=1):
        """Publish ``msg``; return once both nodes have taken it (see ros.deliver)."""
        self.ros.deliver(publisher, msg, *self.nodes, subscribers=subscribers, timeout=30.0)

    def answer(self, count, trigger=None, timeout=60.0):
        """Return the first answer after the first ``count`` statuses (of ``trigger``).

        'stale' notices (the scene changed) answer no request.
        """
        def answers():
            return [s for s in statuses(self.status)[count:] if s['status'] != 'stale'
                    and trigger in (None, s.get('trigger'))]
        assert self.ros.spin_until(answers, timeout), statuses(self.status)
        return answers()[0]


def _clears_the_bowl(pipeline, kin):
    _, y = positions_of(pipeline.trajectory.last)
    bowl = pipeline.scene.obstacles[0]
    distance = np.linalg.norm(kin.fk(y) - bowl.center, axis=1)
    return float(distance.min()) >= bowl.radius - 1e-3


def test_a_default_qos_bowl_publisher_is_heard_and_the_trajectory_clears_the_bowl(
        ros, demos, kin, capfd):
    pipeline = Pipeline(ros, demos)
    bowl = pipeline.user.create_publisher(MarkerArray, 'scene/obstacles', DEFAULT_QOS)
    # both nodes subscribe to the scene; once the volatile readers match, it is delivered
    pipeline.deliver(bowl, obstacles_msg(pipeline.scene.obstacles), subscribers=2)
    count = len(pipeline.status)
    replies = pipeline.request()
    assert all(r['success'] is False or r['n_obstacles'] == 1 for r in replies), replies
    final = pipeline.answer(count)
    assert final['success'] and final['n_obstacles'] == 1, final
    assert final['clearances']['obstacles'][0]['clearance'] >= -1e-3
    assert ros.spin_until(lambda: len(pipeline.trajectory), timeout=10.0)
    assert _clears_the_bowl(pipeline, kin)
    assert verify(positions_of(pipeline.trajectory.last)[1],
                  positions_of(pipeline.trajectory.last)[1], pipeline.scene, kin).ok
    # no latched publisher, so no transient_local reader: the publisher has nothing to warn
    assert 'incompatible QoS' not in capfd.readouterr().err


def test_a_lost_default_qos_scene_is_refused_then_heard_when_published_again(ros, demos, kin):
    user = ros.node('user')
    bowl = user.create_publisher(MarkerArray, 'scene/obstacles', DEFAULT_QOS)
    bowl.publish(obstacles_msg(scenario()[0].obstacles))  # before the nodes exist: lost
    pipeline = Pipeline(ros, demos, user)
    assert ros.wait_for_subscribers(bowl, count=2, timeout=30.0)
    replies = pipeline.request()
    assert not any(r['success'] for r in replies), replies   # never success with 0 obstacles
    assert 'refusing to plan' in replies[0]['reason']
    assert 'volatile' in replies[0]['reason']
    count = len(pipeline.status)
    bowl.publish(obstacles_msg(pipeline.scene.obstacles))  # heard now: re-adapted
    final = pipeline.answer(count, trigger='scene')
    assert final['success'] and final['n_obstacles'] == 1, final
    assert ros.spin_until(lambda: len(pipeline.trajectory), timeout=10.0)
    assert _clears_the_bowl(pipeline, kin)


def test_a_best_effort_scene_publisher_is_refused_with_the_reason(ros, demos):
    pipeline = Pipeline(ros, demos)
    bowl = pipeline.user.create_publisher(MarkerArray, 'scene/obstacles', BEST_EFFORT)
    assert ros.wait_for_publishers(pipeline.user, 'scene/obstacles', timeout=10.0)

    def reported():  # the adaptation node was told by its reader that it cannot match
        return any(r['status'] == 'input_error' and 'RELIABILITY' in r['reason']
                   for r in statuses(pipeline.status))
    assert ros.spin_until(reported, timeout=30.0), statuses(pipeline.status)
    bowl.publish(obstacles_msg(pipeline.scene.obstacles))
    replies = pipeline.request()
    ros.settle(pipeline.nodes[1], pipeline.user)  # everything it said is here
    every = statuses(pipeline.status)
    assert not any(r['success'] for r in every), every
    assert 'best_effort' in replies[-1]['reason'] and 'refusing to plan' in replies[-1]['reason']


def test_a_default_qos_context_publisher_is_heard(ros, demos):
    pipeline = Pipeline(ros, demos)
    scene = pipeline.user.create_publisher(MarkerArray, 'scene/obstacles', qos.LATCHED)
    pipeline.deliver(scene, obstacles_msg(pipeline.scene.obstacles), subscribers=2)
    context = pipeline.user.create_publisher(String, 'task/context', DEFAULT_QOS)
    pipeline.deliver(context, String(data='knife'))
    count = len(pipeline.status)
    pipeline.request()
    final = pipeline.answer(count)
    assert final['context'] == 'knife' and final['n_obstacles'] == 1, final
