"""imitation_node: conditioned ProMP on task/request, request validation, bad demonstrations."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from coadapt_ros.nodes import qos
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.imitation_settings import expand_sources
from coadapt_ros.util.resources import share_path
from node_fixtures import (BackgroundSpin, config_parameters, declared_parameters, JOINTS,
                           obstacle_at, obstacles_msg, positions_of, publish_at_rate, request,
                           scenario, statuses)
from ros_utils import node_process, RosHarness

pytestmark = pytest.mark.ros


class Client:
    """The test's side of imitation_node: publishes requests, collects what comes back."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('client')
        self.status = ros.collect(self.node, String, 'imitation/status', qos.STATUS)
        self.trajectory = ros.collect(self.node, JointTrajectory, 'imitation/trajectory',
                                      qos.LATCHED)
        self.std = ros.collect(self.node, JointTrajectory, 'imitation/std', qos.LATCHED)
        self.requests = self.node.create_publisher(JointTrajectory, 'task/request',
                                                   qos.TRAJECTORY)
        self.obstacles = self.node.create_publisher(MarkerArray, 'scene/obstacles',
                                                    qos.LATCHED)

    def send(self, msg, timeout=5.0):
        """Publish a request; return the next status (a dict) that answers it.

        The node subscribes to requests before it has learned, so its "ready" report may
        arrive after the request was sent: it is no answer.
        """
        assert self.ros.wait_for_subscribers(self.requests)
        count = len(self.status)
        self.requests.publish(msg)

        def answers():
            return [s for s in statuses(self.status)[count:] if s['status'] != 'ready']
        assert self.ros.spin_until(answers, timeout)
        return answers()[0]


def make_node(ros, demos, **params):
    overrides = [Parameter('demonstrations', value=[str(demos)])]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(ImitationNode(context=ros.context, parameter_overrides=overrides))


def test_request_gives_conditioned_mean_and_std(ros, demos):
    make_node(ros, demos, duration=8.0)
    client = Client(ros)
    _, start, goal = scenario()
    reply = client.send(request(start, goal))
    assert reply['status'] == 'ok', reply
    assert ros.spin_until(lambda: len(client.trajectory) and len(client.std))
    mean_msg, std_msg = client.trajectory.last, client.std.last
    assert list(mean_msg.joint_names) == list(JOINTS) == list(std_msg.joint_names)
    assert mean_msg.header.stamp == std_msg.header.stamp  # how subscribers pair them
    times, mean = positions_of(mean_msg)
    std_times, std = positions_of(std_msg)
    assert mean.shape == std.shape == (200, 7)
    np.testing.assert_allclose(times, np.linspace(0.0, 8.0, 200), atol=1e-8)
    np.testing.assert_allclose(std_times, times)
    np.testing.assert_allclose(mean[0], start, atol=2e-3)
    np.testing.assert_allclose(mean[-1], goal, atol=2e-3)
    assert np.all(std >= 0.0)
    assert std[[0, -1]].max() < std[100].max()  # conditioning shrinks the ends


def test_duration_can_change_at_run_time_and_stamps_stay_unique(ros, demos):
    node = make_node(ros, demos)
    client = Client(ros)
    _, start, goal = scenario()
    assert client.send(request(start, goal))['status'] == 'ok'
    node.set_parameters([Parameter('duration', value=4.0)])
    assert client.send(request(start, goal))['status'] == 'ok'
    assert ros.spin_until(lambda: len(client.trajectory) == 2)
    first, second = client.trajectory.messages
    assert positions_of(second)[0][-1] == pytest.approx(4.0)
    assert positions_of(first)[0][-1] == pytest.approx(10.0)
    assert (second.header.stamp.sec, second.header.stamp.nanosec) > \
        (first.header.stamp.sec, first.header.stamp.nanosec)
    refused = node.set_parameters([Parameter('duration', value=-1.0)])[0]
    assert not refused.successful  # the descriptor's range


def test_joint_order_of_the_request_does_not_matter(ros, demos):
    make_node(ros, demos)
    client = Client(ros)
    _, start, goal = scenario()
    msg = request(start, goal)
    order = [6, 2, 0, 4, 1, 5, 3]
    msg.joint_names = [JOINTS[i] for i in order]
    for point in msg.points:
        point.positions = [point.positions[i] for i in order]
    assert client.send(msg)['status'] == 'ok'
    assert ros.spin_until(lambda: len(client.trajectory))
    _, mean = positions_of(client.trajectory.last)
    np.testing.assert_allclose(mean[0], start, atol=2e-3)


def _bad_requests(start, goal, kin):
    """Yield (label, message, expected words in the reason)."""
    def edited(edit):
        msg = request(start, goal)
        edit(msg)
        return msg

    def set_value(index, joint, value):
        return lambda m: m.points[index].positions.__setitem__(joint, value)

    yield 'nan', edited(set_value(0, 2, float('nan'))), 'nan'
    yield 'inf', edited(set_value(1, 4, float('inf'))), 'infinite'

    def six_joints(msg):
        msg.joint_names = list(JOINTS[:6])
        for p in msg.points:
            p.positions = list(p.positions[:6])
    yield 'six joints', edited(six_joints), 'lacks'

    def unknown(msg):
        msg.joint_names[3] = 'right_e1'
    yield 'unknown name', edited(unknown), 'left_e1'

    def duplicated(msg):
        msg.joint_names[3] = msg.joint_names[2]
    yield 'duplicated name', edited(duplicated), 'duplicated'

    def too_few_values(msg):
        msg.points[0].positions = list(msg.points[0].positions[:5])
    yield 'short point', edited(too_few_values), 'values'
    yield 'three points', edited(lambda m: m.points.append(JointTrajectoryPoint(
        positions=list(goal)))), 'exactly 2'
    yield 'one point', edited(lambda m: m.points.pop()), 'exactly 2'
    yield 'empty', JointTrajectory(joint_names=list(JOINTS)), 'no points'
    yield 'no names', JointTrajectory(), 'no joint names'
    over = kin.upper[1] + 0.2
    yield 'start out of limits', edited(set_value(0, 1, over)), 'limits'
    below = goal.copy()
    below[1] = 0.9  # shoulder pitched down: the hand goes through the table
    assert kin.fk(below)[2] < -0.1
    yield 'goal below table', request(start, below), 'below the table'


def test_bad_requests_are_rejected_and_the_node_keeps_working(ros, demos, kin):
    node = make_node(ros, demos)
    client = Client(ros)
    _, start, goal = scenario()
    for label, msg, words in _bad_requests(start, goal, kin):
        reply = client.send(msg)
        assert reply['status'] == 'rejected', (label, reply)
        assert words in reply['reason'].lower(), (label, reply['reason'])
    ros.settle(node, client.node)  # whatever it published is here now
    assert len(client.trajectory) == 0  # nothing published for any bad request
    assert client.send(request(start, goal))['status'] == 'ok'


def test_start_inside_an_obstacle_is_rejected_until_the_obstacle_is_deleted(ros, demos, kin):
    node = make_node(ros, demos)
    client = Client(ros)
    _, start, goal = scenario()
    ros.deliver(client.obstacles, obstacles_msg([obstacle_at(kin.fk(start), 0.05, 'bowl')]),
                node)
    reply = client.send(request(start, goal))
    assert reply['status'] == 'rejected' and 'inside obstacle 0 (bowl' in reply['reason']
    ros.deliver(client.obstacles, MarkerArray(markers=[Marker(action=Marker.DELETEALL)]), node)
    assert client.send(request(start, goal))['status'] == 'ok'


@pytest.mark.parametrize('kind', ['missing', 'malformed'])
def test_unusable_demonstrations_leave_the_node_running_and_saying_why(ros, tmp_path, kind):
    if kind == 'missing':
        path = tmp_path / 'no_such_folder'
    else:
        path = tmp_path / 'broken.csv'
        path.write_text('time,left_s0\n0.0,zero\n')
    node = ros.add(ImitationNode(context=ros.context, parameter_overrides=[
        Parameter('demonstrations', value=[str(path)])]))
    client = Client(ros)
    _, start, goal = scenario()
    reply = client.send(request(start, goal))
    assert reply['status'] == 'error'
    assert str(path) in reply['reason'] and 'demonstrations' in reply['reason']
    assert node.context.ok()


def test_a_1khz_flood_of_requests_is_survived(ros, demos):
    node = make_node(ros, demos)
    client = Client(ros)
    _, start, goal = scenario()
    assert ros.wait_for_subscribers(client.requests)
    bad = request(start, goal)
    bad.points[0].positions[0] = float('nan')
    # the last one is good: a reader that falls behind drops the oldest, never the newest
    flood = [request(start, goal) if i % 10 == 9 else bad for i in range(1000)]
    with BackgroundSpin(ros):
        publish_at_rate(client.requests, flood, rate=1000.0)
    ros.settle(client.node, node)  # the node has taken what it kept of the flood
    ros.settle(node, client.node)  # and its answers are here
    assert len(client.trajectory) >= 1
    assert client.send(request(start, goal))['status'] == 'ok'


def test_shipped_keyword_expands_to_the_installed_demonstrations():
    paths = expand_sources(['shipped', '', '/data/my_bag'])
    assert paths[1] == '/data/my_bag' and paths[0].endswith('demonstrations')
    assert expand_sources([]) == expand_sources(['shipped'])


def test_config_file_holds_every_parameter_with_its_default(ros_domain_id):
    with RosHarness() as harness:
        declared = declared_parameters(harness.add(ImitationNode(context=harness.context)))
    assert config_parameters('imitation_node.yaml') == declared


def test_entry_point_answers_a_request_and_stops_on_sigint(ros, demos):
    with node_process('imitation_node', params_file=share_path('config', 'imitation_node.yaml'),
                      params={'demonstrations': [str(demos)]}) as proc:
        client = Client(ros)
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        # the ready status reports the settings chosen from the demonstrations
        assert 'rest_speed_fraction' in proc.log() and 'cv_error_median' in proc.log()
        _, start, goal = scenario()
        assert client.send(request(start, goal), timeout=10.0)['status'] == 'ok'
        assert ros.spin_until(lambda: len(client.trajectory) and len(client.std), 5.0)
        assert proc.stop() == 0
