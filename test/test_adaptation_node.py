"""adaptation_node: verified results only, service, time budget, fallback, bad input, memory."""

import dataclasses
import json
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from coadapt_ros.adaptation import verify
from coadapt_ros.adaptation.verification import interpolated
from coadapt_ros.learning import WeightStore
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.adaptation_node import (AdaptationNode, check_weight_table,
                                               weights_from_table)
from coadapt_ros.nodes.state_input import HISTORY_COMING
from coadapt_ros.util.resources import share_path
from coadapt_ros.rewards import RewardWeights
from coadapt_ros.scene import Obstacle
from node_fixtures import (BackgroundSpin, config_parameters, declared_parameters, Gate,
                           JOINTS, obstacle_at, obstacles_msg, positions_of, publish_at_rate,
                           scenario, statuses)
from ros_utils import node_process, RosHarness

pytestmark = pytest.mark.ros

#: Short trajectories keep each adaptation well under a second on a loaded 2-core machine.
T = 50
#: A latched reader of adaptation/status that keeps every answer.
STATUS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Longest wait for an answer (s): beyond the node's time_limit (60 s), which answers first.
ANSWER_TIMEOUT = 90.0


def imitation(start=None, goal=None, n=T, duration=10.0):
    """Return y_D (n, 7) on the joint-space line from start to goal and its std (n, 7)."""
    _, s, g = scenario()
    start = s if start is None else start
    goal = g if goal is None else goal
    y_d = start + (goal - start) * np.linspace(0.0, 1.0, n)[:, None]
    return y_d, np.full_like(y_d, 0.02), np.linspace(0.0, duration, n)


class Client:
    """Stands in for the other nodes around adaptation_node.

    ``target`` is the adaptation_node when it runs in-process: inputs are then handed on
    once it has taken them; for a subprocess (None), once its readers acknowledged them.
    """

    def __init__(self, ros, target=None):
        self.ros = ros
        self.target = target
        node = self.node = ros.node('others')
        # deep enough to hear every answer of a burst (a depth-1 reader keeps the latest)
        self.status = ros.collect(node, String, 'adaptation/status', STATUS_QOS)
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
        self.joint_states = node.create_publisher(JointState, 'joint_states', qos.JOINT_STATES)
        self.arm_state = None  # where the stand-in arm is (joint_states at 50 Hz once set)
        node.create_timer(0.02, self._publish_state)

    def _publish_state(self):
        if self.arm_state is not None:
            self.joint_states.publish(conversions.joint_state_msg(
                self.arm_state, JOINTS, velocities=np.zeros(7)))

    def park(self, q):
        """Put the stand-in arm at ``q`` and wait until adaptation_node has heard of it.

        Its joint_states reader has it (acknowledged) before a request is published, and the
        node takes the ready joint_states before the imitation subscribed to after them.
        """
        self.arm_state = np.asarray(q, float)
        self.ros.deliver(self.joint_states, conversions.joint_state_msg(
            self.arm_state, JOINTS, velocities=np.zeros(7)), self.target, timeout=30.0)

    def ready(self, timeout=30.0):
        """Wait until the node subscribes to every input topic."""
        for pub in self.pubs.values():
            assert self.ros.wait_for_subscribers(pub, timeout=timeout)

    def scene(self, obstacles):
        self.ready()
        self.ros.deliver(self.pubs['scene/obstacles'], obstacles_msg(obstacles), self.target)

    def settle(self):
        """Return once every message the in-process node published has been taken here."""
        self.ros.settle(self.target, self.node)

    def imitation_msgs(self, y_d, std, times):
        self._stamp += 1
        stamp = Time(sec=100 + self._stamp)
        return (conversions.trajectory_msg(y_d, JOINTS, times=times, stamp=stamp),
                conversions.trajectory_msg(std, JOINTS, times=times, stamp=stamp))

    def send(self, y_d, std, times, timeout=ANSWER_TIMEOUT):
        """Publish an imitation pair; return the next adaptation/status (dict)."""
        mean_msg, std_msg = self.imitation_msgs(y_d, std, times)
        return self.send_msgs(mean_msg, std_msg, timeout)

    def status_after(self, count, timeout=ANSWER_TIMEOUT, stale=False):
        """Return the first adaptation/status after the first ``count`` (dict).

        'stale' notices (a scene change) are skipped unless ``stale``.
        """
        def found():
            return [s for s in statuses(self.status)[count:]
                    if stale or s['status'] != 'stale']
        assert self.ros.spin_until(lambda: len(found()) > 0, timeout)
        return found()[0]

    def send_msgs(self, mean_msg, std_msg, timeout=ANSWER_TIMEOUT):
        self.ready()
        count = len(self.status)
        self.pubs['imitation/trajectory'].publish(mean_msg)
        self.pubs['imitation/std'].publish(std_msg)
        assert self.ros.spin_until(lambda: len(self.status) > count, timeout)
        return statuses(self.status)[count]


def make_node(ros, **params):
    params.setdefault('time_limit', 60.0)  # generous: the machine is shared while testing
    # the stand-in arm's joint_states flow only while the test spins: generous too
    params.setdefault('state_timeout', 5.0)
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(AdaptationNode(context=ros.context, parameter_overrides=overrides))


def test_the_imitation_through_the_bowl_is_adapted_and_verified(ros, kin):
    node = make_node(ros)
    client = Client(ros, node)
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
    node = make_node(ros)
    client = Client(ros, node)
    reply = ros.call(client.adapt, Trigger.Request())
    assert not reply.success and 'no imitation' in json.loads(reply.message)['reason']
    assert client.send(*imitation())['success']
    ros.deliver(client.pubs['task/context'], String(data='knife'), node)
    reply = ros.call(client.adapt, Trigger.Request(), timeout=ANSWER_TIMEOUT)
    assert reply.success
    assert json.loads(reply.message)['context'] == 'knife'


def test_topics_are_taken_while_an_adaptation_runs(ros_domain_id):
    # as in main(): a single-threaded executor; the optimisation runs on the worker thread
    with RosHarness() as ros:
        _topics_are_taken_while_an_adaptation_runs(ros)


def _topics_are_taken_while_an_adaptation_runs(ros):
    node = make_node(ros, service_timeout=300.0)
    gate = node._worker._run = Gate(node._worker._run)  # adaptations wait until it opens
    client = Client(ros, node)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    mean_msg, std_msg = client.imitation_msgs(*imitation())
    client.ready()
    client.pubs['imitation/trajectory'].publish(mean_msg)
    client.pubs['imitation/std'].publish(std_msg)
    assert ros.spin_until(gate.entered.is_set, timeout=30.0)  # the adaptation has begun
    client.pubs['task/context'].publish(String(data='knife'))  # arrives mid-adaptation
    # taken by the executor while the worker is still inside that adaptation
    assert ros.spin_until(lambda: node._task_context == 'knife', timeout=30.0)
    gate.open()
    future = client.adapt.call_async(Trigger.Request())
    response = ros.spin_until_future(future, timeout=300.0)
    assert json.loads(response.message).get('context') == 'knife', response.message
    assert ros.spin_until(lambda: len(client.status) >= 2)
    first = statuses(client.status)[0]
    assert first["context"] == "leaking_bottle", statuses(client.status)


def test_over_the_time_budget_is_a_failure_and_nothing_is_published(ros):
    node = make_node(ros, time_limit=1e-4)
    client = Client(ros, node)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    reply = client.send(*imitation())
    assert reply['status'] == 'time_limit' and not reply['success'], reply
    assert not reply['published']
    client.settle()
    assert len(client.trajectory) == 0


def test_fallback_publishes_the_imitation_only_if_it_verifies(ros):
    node = make_node(ros, time_limit=1e-4, fallback_to_imitation=True)
    client = Client(ros, node)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    reply = client.send(*imitation())
    assert not reply['success'] and not reply['published'] and not reply['fallback']
    count = len(client.status)
    client.scene([])  # nothing in the way now: the re-run's imitation itself is safe
    reply = client.status_after(count)
    assert reply['trigger'] == 'scene'
    assert not reply['success'] and reply['published'] and reply['fallback']
    assert not reply.get('stale')  # the imitation replaced what was latched
    assert ros.spin_until(lambda: len(client.trajectory))
    np.testing.assert_allclose(positions_of(client.trajectory.last)[1], imitation()[0])


def test_a_scene_change_re_adapts_the_latest_imitation_without_moving_the_arm(ros, kin):
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    y_d, std, times = imitation()
    client.park(y_d[0])
    first = client.send(y_d, std, times)  # no obstacles known yet
    assert first['success'] and first['n_obstacles'] == 0 and first['trigger'] == 'imitation'
    assert first['executed'], first
    count = len(client.status)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)  # e.g. the latched scene arriving late
    stale = client.status_after(count, stale=True)  # said at once: the latched one is old
    assert stale['status'] == 'stale' and stale['stale'] and 'scene' in stale['reason']
    again = client.status_after(count + 1)
    assert again['trigger'] == 'scene' and again['success'] and again['n_obstacles'] == 1
    assert not again['executed'] and 'scene change' in again['execute_reason']
    assert ros.spin_until(lambda: len(client.trajectory) == 2)
    assert verify(positions_of(client.trajectory.last)[1], y_d, scene, kin).ok
    client.settle()
    assert len(client.arm) == 1  # only the request's result was executed


def test_a_request_met_by_a_new_latched_scene_is_refused_and_its_history_moves_nothing(
        ros, monkeypatch):
    """The history answers the request's stamp with a re-run that never moves the arm.

    (The discovery is made to fall on the request: it is a race otherwise.)
    """
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    y_d, std, times = imitation()
    client.park(y_d[0])
    real, found = node.input_problem, []

    def discovered_now(*topics):
        if not found:
            found.append(1)
            return f'scene/obstacles: {HISTORY_COMING}'
        return real(*topics)
    monkeypatch.setattr(node, 'input_problem', discovered_now)
    refused = client.send(y_d, std, times)
    assert refused['status'] == 'rejected' and HISTORY_COMING in refused['reason'], refused
    count = len(client.status)
    client.scene(scenario()[0].obstacles)   # the history
    answer = client.status_after(count)
    assert answer['trigger'] == 'scene' and answer['success'], answer
    assert answer['imitation_stamp'] == 101.0 and answer['n_obstacles'] == 1, answer
    assert not answer['executed'], answer
    client.settle()
    assert len(client.arm) == 0


def test_a_failed_re_adaptation_after_a_scene_change_says_the_latched_one_is_stale(ros, kin):
    node = make_node(ros)
    client = Client(ros, node)
    y_d, std, times = imitation()
    assert client.send(y_d, std, times)['published']
    count = len(client.status)
    client.scene([obstacle_at(kin.fk(y_d[0]), 0.05, 'duck')])  # now the start is inside
    reply = client.status_after(count)
    assert reply['trigger'] == 'scene' and not reply['published'], reply
    assert reply['stale'] and 'previous scene' in reply['stale_reason']
    # a failure after a success is on /diagnostics too (its log line must not raise)
    health = node.health.status()
    assert health.level == DiagnosticStatus.WARN and reply['reason'] in health.message


def test_start_inside_an_obstacle_fails_with_the_reason(ros, kin):
    node = make_node(ros)
    client = Client(ros, node)
    y_d, std, times = imitation()
    client.scene([obstacle_at(kin.fk(y_d[0]), 0.05, 'duck')])
    reply = client.send(y_d, std, times)
    assert reply['status'] == 'invalid_input' and 'inside obstacle' in reply['reason']
    assert not reply['published']
    client.settle()
    assert len(client.trajectory) == 0


def test_execute_sends_verified_results_to_the_arm(ros):
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    client.park(imitation()[0][0])
    sent = node.get_clock().now().nanoseconds
    assert client.send(*imitation())['success']
    assert ros.spin_until(lambda: len(client.arm))
    # stamped command_lead ahead of the node's clock, not zero: a replay of it is late
    header = client.arm.last.header.stamp
    stamp = header.sec * 10 ** 9 + header.nanosec
    lead = round(node.get_parameter('command_lead').value * 1e9)
    assert lead == 5 * 10 ** 8
    assert sent + lead <= stamp <= node.get_clock().now().nanoseconds + lead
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


def test_a_bug_in_a_run_is_answered_and_the_node_keeps_working(ros, monkeypatch):
    node = make_node(ros)
    client = Client(ros, node)
    real = node._publish

    def broken(*args):
        raise RuntimeError('a bug')
    monkeypatch.setattr(node, '_publish', broken)
    reply = client.send(*imitation())
    assert reply['status'] == 'error' and 'RuntimeError: a bug' in reply['reason'], reply
    assert reply['imitation_stamp'] == 101.0 and reply['trigger'] == 'imitation'
    assert reply['published'] is False and reply['executed'] is False   # as far as it got
    assert 'a bug' in node.health.status().message
    monkeypatch.setattr(node, '_publish', real)
    assert client.send(*imitation())['success']


def test_bad_input_is_rejected_on_the_status_topic_and_the_node_keeps_working(ros):
    node = make_node(ros)
    client = Client(ros, node)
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
    client.settle()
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
    node = make_node(ros)
    client = Client(ros, node)
    scene, _, _ = scenario()
    bad = [action for _, action, _ in _bad_inputs(client) if isinstance(action, tuple)]
    floods = [(client.pubs['imitation/trajectory'], [bad[i % len(bad)][0] for i in range(500)]),
              (client.pubs['scene/obstacles'], [obstacles_msg(scene.obstacles)] * 500)]
    client.ready()
    with BackgroundSpin(ros):
        for pub, messages in floods:
            publish_at_rate(pub, messages, rate=1000.0)
    ros.settle(client.node, node)  # the flood is taken (the scene before the next request)
    assert client.send(*imitation())['success']


def _rss_kib():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return 0


def test_50_consecutive_requests_succeed_with_bounded_memory(ros, kin):
    node = make_node(ros)
    client = Client(ros, node)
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
    with node_process('adaptation_node', params_file=share_path('config', 'adaptation_node.yaml'),
                      params={'time_limit': 60.0}) as proc:
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        client = Client(ros)
        client.ready()
        assert client.send(*imitation())['success']
        assert ros.spin_until(lambda: len(client.trajectory), 5.0)
        assert proc.stop() == 0   # within stop()'s timeout, else it kills: -9


# ------------------------------------------------------------------ motion safety
def test_uneven_times_are_verified_as_sent_and_never_reach_the_arm(ros, kin):
    """199 segments squeezed into 0.3 s, the last point at 10 s: too fast on the real times."""
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    y_d, std, _ = imitation(n=200)
    times = np.concatenate([np.linspace(0.0, 0.3, 199), [10.0]])
    even = verify(y_d, y_d, scenario()[0].__class__(), kin,
                  times=np.linspace(0.0, 10.0, 200))
    assert even.ok  # the same points on even times are slow enough
    client.park(y_d[0])
    reply = client.send(y_d, std, times)
    assert not reply['success'] and reply['status'] == 'unverified', reply
    assert 'times sent' in reply['reason'] and not reply['published']
    assert not reply['executed']
    client.settle()
    assert len(client.arm) == 0 and len(client.trajectory) == 0


def test_latched_history_prepares_a_plan_but_never_moves_the_arm(ros):
    """A restarted node hears the latched imitation pair again: it must not execute it."""
    client = Client(ros)
    y_d, std, times = imitation()
    client.arm_state = y_d[0]
    mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
    client.pubs['imitation/trajectory'].publish(mean_msg)  # latched before the node exists
    client.pubs['imitation/std'].publish(std_msg)
    client.target = make_node(ros, execute=True)
    reply = client.status_after(0)
    assert reply['trigger'] == 'latched' and reply['success'] and reply['published'], reply
    assert not reply['executed'] and 'only a new request' in reply['execute_reason']
    assert ros.spin_until(lambda: len(client.trajectory) > 0)  # the plan is prepared
    client.settle()
    assert len(client.arm) == 0
    client.park(y_d[0])
    fresh = client.send(y_d, std, times)  # a new request does move it
    assert fresh['trigger'] == 'imitation' and fresh['executed'], fresh
    assert ros.spin_until(lambda: len(client.arm) == 1)


def test_without_joint_states_nothing_moves(ros):
    node = make_node(ros, execute=True, state_timeout=0.3)
    client = Client(ros, node)
    reply = client.send(*imitation())
    assert reply['success'] and not reply['executed']
    assert 'joint_states' in reply['execute_reason']
    client.arm_state = imitation()[0][0] + 0.0
    client.park(client.arm_state)
    client.arm_state = None  # joint_states stop: they go stale
    ros.settle(client.node, node)
    # the condition itself: the latest state the node has is older than state_timeout
    assert ros.spin_until(lambda: time.monotonic() - node._state[2] > 0.6, timeout=10.0)
    reply = client.send(*imitation())
    assert not reply['executed'] and 'old' in reply['execute_reason'], reply
    client.settle()
    assert len(client.arm) == 0


def approach_scene():
    """Return the leaking-bottle scene with the bowl where the straight test line meets it.

    The straight joint-space line of :func:`imitation` crosses y = 0.28 nearer x = 0.75 than the
    shipped scenario's bowl (placed on the ProMP's path); with the bowl off-centre the MPC
    passes it at full speed in one step, which is verified at the samples but cuts the zone
    between them, and the node rightly refuses to send it.
    """
    scene, _, _ = scenario()
    bowl = scene.obstacles[0]
    return dataclasses.replace(scene, obstacles=(Obstacle(np.array([0.75, 0.28, -0.03]),
                                                          bowl.radius, bowl.kind),))


def _approach_setup(ros, kin, **params):
    node = make_node(ros, execute=True, **params)
    client = Client(ros, node)
    scene = approach_scene()
    client.scene(scene.obstacles)
    y_d, std, times = imitation(n=200)  # fine enough to verify between its points too
    line = y_d[::-1]  # the straight way back from the goal crosses the bowl's zone
    assert not verify(line, line, scene, kin).ok
    client.park(y_d[-1])  # the arm is parked at the goal, e.g. after a first run
    return client, scene, (y_d, std, times)


def test_a_request_away_from_the_arm_gets_a_verified_approach(ros, kin):
    client, scene, request = _approach_setup(ros, kin)
    reply = client.send(*request)
    assert reply['success'] and reply['executed'], reply
    assert reply['approach']['planned'] and reply['approach']['gap'] > 0.5
    assert ros.spin_until(lambda: len(client.arm) == 1)
    times, command = positions_of(client.arm.last)
    np.testing.assert_allclose(command[0], request[0][-1], atol=1e-9)  # from where the arm is
    check = verify(command, command, scene, kin, times=times)
    assert check.ok, check.reason  # approach and trajectory, on the times sent
    np.testing.assert_allclose(command[-1], request[0][-1], atol=1e-4)


def test_approach_refuse_moves_nothing_and_says_why(ros, kin):
    client, _, request = _approach_setup(ros, kin, approach='refuse')
    reply = client.send(*request)
    assert reply['success'] and not reply['executed']
    assert 'start_tolerance' in reply['execute_reason'], reply
    client.settle()
    assert len(client.arm) == 0


def test_every_request_of_a_burst_gets_an_answer(ros):
    node = make_node(ros)
    client = Client(ros, node)
    client.ready()
    y_d, std, times = imitation()
    stamps = []
    for _ in range(8):
        mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
        stamps.append(conversions.duration_to_seconds(mean_msg.header.stamp))
        client.pubs['imitation/trajectory'].publish(mean_msg)
        client.pubs['imitation/std'].publish(std_msg)

    def answered():
        return {s.get('imitation_stamp') for s in statuses(client.status)} >= set(stamps)
    assert ros.spin_until(answered, 60.0), statuses(client.status)
    kinds = {s['status'] for s in statuses(client.status)}
    assert kinds <= {'converged', 'iteration_limit', 'superseded'}, kinds
    assert statuses(client.status)[-1]['success']  # the latest request is the one adapted


def test_an_overlong_context_is_rejected(ros):
    node = make_node(ros)
    client = Client(ros, node)
    client.ready()
    client.pubs['task/context'].publish(String(data='x' * 100_000))
    assert ros.spin_until(lambda: len(client.status) > 0)
    reply = statuses(client.status)[0]
    assert reply['status'] == 'rejected' and 'at most 64' in reply['reason']
    assert len(reply['reason']) < 300
    assert client.send(*imitation())['context'] == 'leaking_bottle'


def test_entry_point_restarted_with_execute_sends_nothing_on_latched_inputs(ros):
    client = Client(ros)
    y_d, std, times = imitation()
    client.arm_state = y_d[0]
    params = {'time_limit': 60.0, 'execute': True, 'state_timeout': 5.0}
    with node_process('adaptation_node', params=params) as proc:
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        client.ready()
        client.park(y_d[0])
        assert client.send(y_d, std, times)['executed']
        assert ros.spin_until(lambda: len(client.arm) == 1, 5.0)
        assert proc.stop() == 0
    count = len(client.status)
    with node_process('adaptation_node', params=params) as proc:
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        reply = client.status_after(count)  # the latched pair, re-adapted
        assert reply['trigger'] == 'latched' and not reply['executed'], reply
        # a new request (12 s long) is sent to the arm after the latched one was handled:
        # anything the latched one had sent comes first on the same topic
        client.park(y_d[0])
        y_d, std, times = imitation(duration=12.0)
        assert client.send(y_d, std, times)['executed']

        def durations():
            return [round(positions_of(m)[0][-1], 6) for m in client.arm.messages]
        assert ros.spin_until(lambda: 12.0 in durations(), 10.0)
        assert durations() == [10.0, 12.0], 'the restarted node moved the arm'
        assert proc.stop() == 0


def test_parked_at_the_goal_a_request_never_takes_the_tool_into_the_bowl(ros, kin, tmp_path):
    """The bar, end to end with sim_node: tool clearance from joint_states over the motion."""
    from coadapt_ros.nodes.sim_node import SimNode
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[
        Parameter('real_time_factor', value=5.0), Parameter('snapshot_dir', value=str(tmp_path)),
        Parameter('trail_points', value=0)]))
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    probe = client.node
    states = ros.collect(probe, JointState, 'joint_states', qos.JOINT_STATES)
    reports = ros.collect(probe, String, 'sim/execution', qos.STATUS)
    set_joints = probe.create_publisher(JointState, 'sim/set_joints', qos.TRAJECTORY)
    assert ros.wait_for_subscribers(set_joints)
    scene = approach_scene()
    client.scene(scene.obstacles)
    y_d, std, times = imitation(n=200)  # as imitation_node sends: 200 points over 10 s
    set_joints.publish(conversions.joint_state_msg(y_d[-1], JOINTS))  # parked at the goal
    assert ros.spin_until(lambda: np.allclose(sim.sim.positions(), y_d[-1], atol=1e-6), 5.0)

    def at_rest_there():  # the node hears the arm at rest there before the request
        return node._state is not None and np.allclose(node._state[0], y_d[-1], atol=1e-3) \
            and node._state[1] is not None and np.max(np.abs(node._state[1])) < 0.01
    assert ros.spin_until(at_rest_there, 10.0), node._state
    since = len(states)
    reply = client.send(y_d, std, times)
    assert reply['executed'] and reply['approach']['planned'], reply

    def ended():   # the command is stamped command_lead ahead: 'scheduled' comes first
        return [r for r in map(json.loads, (m.data for m in reports.messages))
                if r['status'] != 'scheduled']
    assert ros.spin_until(ended, 60.0)
    report = ended()[0]
    assert report['status'] == 'succeeded', json.dumps(report)
    tool = kin.fk(np.array([conversions.joint_state_positions(m, JOINTS)
                            for m in states.messages[since:]]))
    bowl = scene.obstacles[0]
    clearance = np.linalg.norm(tool - bowl.center, axis=1) - bowl.radius
    moved = np.max(np.linalg.norm(tool - tool[0], axis=1))
    assert moved > 0.2  # it did go from the goal to the start and back
    assert clearance.min() >= -1e-3, f'the tool went {-clearance.min():.4f} m into the zone'
    # the same command again, as a bag played back would send it: it starts where the arm
    # now rests (the goal), but its stamp is seconds old, so it moves nothing
    replay = probe.create_publisher(JointTrajectory, 'arm/joint_trajectory', qos.TRAJECTORY)
    assert ros.wait_for_subscribers(replay)
    command, count = client.arm.last, len(reports.messages)
    resting = sim.sim.positions().copy()
    replay.publish(command)
    assert ros.spin_until(lambda: len(reports.messages) > count, 10.0)
    again = json.loads(reports.last.data)
    assert again['status'] == 'rejected' and 's late' in again['reason'], again
    ros.spin_for(0.5)
    np.testing.assert_allclose(sim.sim.positions(), resting, atol=1e-6)


def test_a_coarse_trajectory_is_adapted_to_clear_between_its_points(ros, kin):
    # coarse: a plan checked at its points only could dip into the zone between them; the
    # planner checks the chords too, so the node publishes a plan that clears them
    node = make_node(ros, execute=True)
    client = Client(ros, node)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    y_d, std, times = imitation(n=30)
    client.park(y_d[0])
    reply = client.send(y_d, std, times)
    assert reply['success'] and reply['published'] and reply['executed'], reply
    assert ros.spin_until(lambda: len(client.arm) == 1)
    sent_times, command = positions_of(client.arm.last)
    dense_times, dense = interpolated(sent_times, command)
    assert verify(dense, dense, scene, kin, times=dense_times).ok
