"""adaptation_node: verified results only, service, time budget, fallback, bad input, memory."""

import json
import time

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from coadapt_ros.adaptation import verify
from coadapt_ros.learning import WeightStore
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.adaptation_node import (AdaptationNode, check_weight_table,
                                               weights_from_table)
from coadapt_ros.resources import share_path
from coadapt_ros.rewards import RewardWeights
from node_fixtures import (BackgroundSpin, config_parameters, declared_parameters, JOINTS,
                           obstacle_at, obstacles_msg, positions_of, publish_at_rate, scenario,
                           statuses)
from ros_utils import NodeProcess, RosHarness

pytestmark = pytest.mark.ros

#: Short trajectories keep each adaptation well under a second on a loaded 2-core machine.
T = 50


@pytest.fixture
def ros(ros_domain_id):
    """Give the test a private rclpy context and executor on its own domain."""
    with RosHarness() as harness:
        yield harness


def imitation(start=None, goal=None, n=T, duration=10.0):
    """Return y_D (n, 7) on the joint-space line from start to goal and its std (n, 7)."""
    _, s, g = scenario()
    start = s if start is None else start
    goal = g if goal is None else goal
    y_d = start + (goal - start) * np.linspace(0.0, 1.0, n)[:, None]
    return y_d, np.full_like(y_d, 0.02), np.linspace(0.0, duration, n)


class Client:
    """Stands in for the other nodes around adaptation_node."""

    def __init__(self, ros):
        self.ros = ros
        node = self.node = ros.node('others')
        self.status = ros.collect(node, String, 'adaptation/status', qos.LATCHED)
        self.trajectory = ros.collect(node, JointTrajectory, 'adaptation/trajectory',
                                      qos.LATCHED)
        self.arm = ros.collect(node, JointTrajectory, 'arm/joint_trajectory', qos.TRAJECTORY)
        self.pubs = {topic: node.create_publisher(kind, topic, qos.topic_qos(topic))
                     for topic, kind in (('imitation/trajectory', JointTrajectory),
                                         ('imitation/std', JointTrajectory),
                                         ('scene/obstacles', MarkerArray),
                                         ('task/context', String),
                                         ('reward/weights', String))}
        self.adapt = node.create_client(Trigger, 'adaptation/adapt')
        self._stamp = 0

    def ready(self, timeout=30.0):
        """Wait until the node subscribes to every input topic."""
        for pub in self.pubs.values():
            assert self.ros.wait_for_subscribers(pub, timeout=timeout)

    def scene(self, obstacles):
        self.ready()
        self.pubs['scene/obstacles'].publish(obstacles_msg(obstacles))
        self.ros.spin_for(0.1)

    def imitation_msgs(self, y_d, std, times):
        self._stamp += 1
        stamp = Time(sec=100 + self._stamp)
        return (conversions.trajectory_msg(y_d, JOINTS, times=times, stamp=stamp),
                conversions.trajectory_msg(std, JOINTS, times=times, stamp=stamp))

    def send(self, y_d, std, times, timeout=30.0):
        """Publish an imitation pair; return the next adaptation/status (dict)."""
        mean_msg, std_msg = self.imitation_msgs(y_d, std, times)
        return self.send_msgs(mean_msg, std_msg, timeout)

    def status_after(self, count, timeout=30.0):
        """Return the first adaptation/status after the first ``count`` (dict)."""
        assert self.ros.spin_until(lambda: len(self.status) > count, timeout)
        return statuses(self.status)[count]

    def send_msgs(self, mean_msg, std_msg, timeout=30.0):
        self.ready()
        count = len(self.status)
        self.pubs['imitation/trajectory'].publish(mean_msg)
        self.pubs['imitation/std'].publish(std_msg)
        assert self.ros.spin_until(lambda: len(self.status) > count, timeout)
        return statuses(self.status)[count]


def make_node(ros, **params):
    params.setdefault('time_limit', 60.0)  # generous: the machine is shared while testing
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(AdaptationNode(context=ros.context, parameter_overrides=overrides))


def test_the_imitation_through_the_bowl_is_adapted_and_verified(ros, kin):
    make_node(ros)
    client = Client(ros)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    y_d, std, times = imitation()
    assert not verify(y_d, y_d, scene, kin).ok  # the imitation hits the bowl
    reply = client.send(y_d, std, times)
    assert reply['success'] and reply['published'], reply
    assert reply['clearances']['obstacles'][0]['kind'] == 'bowl'
    assert reply['clearances']['obstacles'][0]['clearance'] >= -1e-3
    # whole arm: no link enters the bowl's body (carried by the marker) nor the table
    assert reply['clearances']['body'] >= -1e-3 and reply['clearances']['body_table'] >= -1e-3
    assert reply['timings']['total'] > 0.0
    assert ros.spin_until(lambda: len(client.trajectory))
    msg = client.trajectory.last
    assert msg.header.stamp == Time(sec=101)  # names the imitation it adapts
    out_times, y = positions_of(msg)
    np.testing.assert_allclose(out_times, times, atol=1e-8)
    assert verify(y, y_d, scene, kin).ok
    assert len(client.arm) == 0  # execute is false by default


def test_service_reruns_on_the_latest_inputs_and_answers_with_the_status(ros):
    make_node(ros)
    client = Client(ros)
    reply = ros.call(client.adapt, Trigger.Request())
    assert not reply.success and 'no imitation' in json.loads(reply.message)['reason']
    assert client.send(*imitation())['success']
    client.pubs['task/context'].publish(String(data='knife'))
    ros.spin_for(0.1)
    reply = ros.call(client.adapt, Trigger.Request(), timeout=30.0)
    assert reply.success
    assert json.loads(reply.message)['context'] == 'knife'


def test_topics_are_taken_while_an_adaptation_runs(ros_domain_id):
    # as in main(): a multi-threaded executor, so the waiting service blocks nothing else
    with RosHarness(multithreaded=True) as ros:
        _topics_are_taken_while_an_adaptation_runs(ros)


def _topics_are_taken_while_an_adaptation_runs(ros):
    make_node(ros, service_timeout=300.0)
    client = Client(ros)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    mean_msg, std_msg = client.imitation_msgs(*imitation(n=100))  # a slower one
    client.ready()
    client.pubs['imitation/trajectory'].publish(mean_msg)
    client.pubs['imitation/std'].publish(std_msg)
    ros.spin_for(0.05)
    client.pubs['task/context'].publish(String(data='knife'))  # arrives mid-adaptation
    future = client.adapt.call_async(Trigger.Request())
    response = ros.spin_until_future(future, timeout=300.0)
    assert json.loads(response.message).get('context') == 'knife', response.message
    first = statuses(client.status)[0]
    assert first["context"] == "leaking_bottle", statuses(client.status)


def test_over_the_time_budget_is_a_failure_and_nothing_is_published(ros):
    make_node(ros, time_limit=1e-4)
    client = Client(ros)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    reply = client.send(*imitation())
    assert reply['status'] == 'time_limit' and not reply['success'], reply
    assert not reply['published']
    ros.spin_for(0.2)
    assert len(client.trajectory) == 0


def test_fallback_publishes_the_imitation_only_if_it_verifies(ros):
    make_node(ros, time_limit=1e-4, fallback_to_imitation=True)
    client = Client(ros)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    reply = client.send(*imitation())
    assert not reply['success'] and not reply['published'] and not reply['fallback']
    count = len(client.status)
    client.scene([])  # nothing in the way now: the re-run's imitation itself is safe
    reply = client.status_after(count)
    assert reply['trigger'] == 'scene'
    assert not reply['success'] and reply['published'] and reply['fallback']
    assert ros.spin_until(lambda: len(client.trajectory))
    np.testing.assert_allclose(positions_of(client.trajectory.last)[1], imitation()[0])


def test_a_scene_change_re_adapts_the_latest_imitation_without_moving_the_arm(ros, kin):
    make_node(ros, execute=True)
    client = Client(ros)
    y_d, std, times = imitation()
    first = client.send(y_d, std, times)  # no obstacles known yet
    assert first['success'] and first['n_obstacles'] == 0 and first['trigger'] == 'imitation'
    count = len(client.status)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)  # e.g. the latched scene arriving late
    again = client.status_after(count)
    assert again['trigger'] == 'scene' and again['success'] and again['n_obstacles'] == 1
    assert ros.spin_until(lambda: len(client.trajectory) == 2)
    assert verify(positions_of(client.trajectory.last)[1], y_d, scene, kin).ok
    ros.spin_for(0.2)
    assert len(client.arm) == 1  # only the request's result was executed


def test_start_inside_an_obstacle_fails_with_the_reason(ros, kin):
    make_node(ros)
    client = Client(ros)
    y_d, std, times = imitation()
    client.scene([obstacle_at(kin.fk(y_d[0]), 0.05, 'duck')])
    reply = client.send(y_d, std, times)
    assert reply['status'] == 'invalid_input' and 'inside obstacle' in reply['reason']
    assert not reply['published']
    ros.spin_for(0.2)
    assert len(client.trajectory) == 0


def test_execute_sends_verified_results_to_the_arm(ros):
    make_node(ros, execute=True)
    client = Client(ros)
    assert client.send(*imitation())['success']
    assert ros.spin_until(lambda: len(client.arm))
    assert client.arm.last.header.stamp == Time()  # start now
    np.testing.assert_allclose(positions_of(client.arm.last)[1],
                               positions_of(client.trajectory.last)[1])


def _bad_inputs(client):
    """Yield (label, publish action, expected words in the reason)."""
    y_d, std, times = imitation()
    mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
    mean_msg.points[5].positions[2] = float('nan')
    yield 'nan imitation', (mean_msg, std_msg), 'nan'
    mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
    std_msg.points.pop()
    yield 'std of another length', (mean_msg, std_msg), 'does not match'
    mean_msg, std_msg = client.imitation_msgs(y_d, -std, times)
    yield 'negative std', (mean_msg, std_msg), 'negative'
    mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
    mean_msg.points[7].time_from_start = mean_msg.points[6].time_from_start
    yield 'repeated time', (mean_msg, std_msg), 'not strictly increasing'
    mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
    mean_msg.joint_names[0] = 'left_s9'
    yield 'unknown joint', (mean_msg, std_msg), 'left_s9'
    yield 'weights not json', String(data='{oops'), 'not valid json'
    table = WeightStore('/nonexistent/w.yaml').table()
    table['objects'] = {'knife': {'w_D': [1e3] * 7, 'w_C': 10, 'w_B': 0, 'w_S': 0,
                                  'obstacles': {}, 'iterations': 1}}
    yield 'weights out of box', String(data=json.dumps(table)), 'outside the box'
    marker = Marker(type=Marker.CUBE, action=Marker.ADD, ns='bowl')
    yield 'cube marker', MarkerArray(markers=[marker]), 'sphere'


def test_bad_input_is_rejected_on_the_status_topic_and_the_node_keeps_working(ros):
    make_node(ros)
    client = Client(ros)
    client.ready()
    topics = {String: 'reward/weights', MarkerArray: 'scene/obstacles'}
    for label, action, words in _bad_inputs(client):
        count = len(client.status)
        if isinstance(action, tuple):
            client.pubs['imitation/trajectory'].publish(action[0])
            client.pubs['imitation/std'].publish(action[1])
        else:
            client.pubs[topics[type(action)]].publish(action)
        assert ros.spin_until(lambda: len(client.status) > count), label
        reply = statuses(client.status)[count]
        assert reply['status'] == 'rejected', (label, reply)
        assert words in reply['reason'].lower(), (label, reply['reason'])
    ros.spin_for(0.1)
    assert len(client.trajectory) == 0
    assert client.send(*imitation())['success']


def test_learned_weights_of_the_context_are_used(tmp_path):
    store = WeightStore(tmp_path / 'w.yaml')
    learned = RewardWeights.initial(('bowl',)).for_kinds(('bowl',))
    learned = RewardWeights(learned.w_D, 20.0, {'bowl': [5.0, 0.0, 30.0, 0.0]}, 1.0, 2.0)
    store.record_update('knife', learned, {'error': 0.0})
    table = json.loads(json.dumps(store.table()))
    check_weight_table(table)
    assert weights_from_table(table, 'knife', ('bowl',)) == learned
    assert weights_from_table(table, 'knife', ('bowl', 'duck')).obstacle_block('duck').sum() == 0
    assert weights_from_table(table, 'leaking_bottle', ('bowl',)) == \
        RewardWeights.initial(('bowl',))
    assert weights_from_table(None, 'knife', ()) == RewardWeights.initial()


def test_a_1khz_flood_of_inputs_is_survived(ros):
    make_node(ros)
    client = Client(ros)
    scene, _, _ = scenario()
    bad = [action for _, action, _ in _bad_inputs(client) if isinstance(action, tuple)]
    floods = [(client.pubs['imitation/trajectory'], [bad[i % len(bad)][0] for i in range(500)]),
              (client.pubs['scene/obstacles'], [obstacles_msg(scene.obstacles)] * 500)]
    client.ready()
    with BackgroundSpin(ros):
        for pub, messages in floods:
            publish_at_rate(pub, messages, rate=1000.0)
    ros.spin_for(0.3)
    assert client.send(*imitation())['success']


def _rss_kib():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return 0


def test_50_consecutive_requests_succeed_with_bounded_memory(ros, kin):
    make_node(ros)
    client = Client(ros)
    rng = np.random.default_rng(3)
    y_d, std, times = imitation(n=30)
    for _ in range(5):  # warm-up: solver set-up, caches, first allocations
        assert client.send(y_d, std, times)['success']
    before = _rss_kib()
    for _ in range(50):
        y_shifted = y_d + rng.normal(0.0, 0.02, 7)  # start and goal move together
        while kin.fk(y_shifted[[0, -1]])[:, 2].min() < -0.075:  # 2.5 cm: over the 2 cm margin
            y_shifted = y_d + rng.normal(0.0, 0.02, 7)
        reply = client.send(y_shifted, std, times)
        assert reply['success'], (reply['status'], reply['reason'], y_shifted[[0, -1]].tolist())
    growth_mib = (_rss_kib() - before) / 1024.0
    assert growth_mib < 8.0, f'RSS grew by {growth_mib:.1f} MiB over 50 adaptations'


def test_config_file_holds_every_parameter_with_its_default(ros_domain_id):
    with RosHarness() as harness:
        declared = declared_parameters(harness.add(AdaptationNode(context=harness.context)))
    assert config_parameters('adaptation_node.yaml') == declared


def test_entry_point_adapts_and_stops_on_sigint(ros):
    with NodeProcess('adaptation_node', params_file=share_path('config', 'adaptation_node.yaml'),
                     params={'time_limit': 60.0}) as proc:
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        client = Client(ros)
        client.ready()
        assert client.send(*imitation(), timeout=60.0)['success']
        assert ros.spin_until(lambda: len(client.trajectory), 5.0)
        began = time.monotonic()
        assert proc.stop() == 0
        assert time.monotonic() - began < 10.0
