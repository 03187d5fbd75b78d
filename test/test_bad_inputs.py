"""Bad input a real user could send, node by node, beyond what the node tests already send.

The project's standard for each: the node does not crash, the arm does not move, the reason
names the problem (on the node's status topic, as that node reports), the next good input is
still answered and nothing learned is lost. In-process nodes on the private context (``ros``):
an exception escaping a callback would escape the test's spin and fail the test.
"""

import json

from builtin_interfaces.msg import Duration
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from coadapt_ros.learning import WeightStore
from coadapt_ros.nodes import conversions
from coadapt_ros.nodes.adaptation_node import MAX_IMITATION_POINTS
from node_fixtures import JOINTS, obstacles_msg, positions_of, scenario, statuses
import test_adaptation_node as adaptation
import test_feedback_node as feedback
import test_imitation_node as imitation
import test_learning_node as learning
import test_sim_node as sim

pytestmark = pytest.mark.ros

RIGHT_ARM = [name.replace('left_', 'right_') for name in JOINTS]


def _with_both_arms(msg):
    """Return ``msg`` (a JointTrajectory) with the right arm's 7 joints appended (zeros)."""
    msg.joint_names = list(msg.joint_names) + RIGHT_ARM
    for point in msg.points:
        point.positions = list(point.positions) + [0.0] * 7
    return msg


def _other_arm(msg):
    """Return ``msg`` with the right arm's joint names in place of the left arm's."""
    msg.joint_names = list(RIGHT_ARM)
    return msg


def _extra_value(msg):
    """Return ``msg`` with an 8th position on its first point (7 joint names)."""
    msg.points[0].positions = list(msg.points[0].positions) + [0.0]
    return msg


def _assert_rejected(reply, label, words, prefix=''):
    """Assert a node's status ``reply`` rejects input ``label``: ``prefix``, then ``words``."""
    assert reply['status'] == 'rejected', (label, reply)
    assert reply['reason'].startswith(prefix), (label, reply)
    assert words in reply['reason'].lower(), (label, reply['reason'])


# ------------------------------------------------------------------ conversions

@pytest.mark.parametrize('text', ['[' * 100_000, '{"a": ' * 50_000 + '1' + '}' * 50_000])
def test_json_nested_too_deeply_is_a_value_error(text):
    with pytest.raises(ValueError, match='nested too deeply'):
        conversions.json_from_msg(String(data=text))


def test_joint_state_velocities_are_none_only_when_absent():
    names = list(JOINTS) + ['left_gripper']
    msg = conversions.joint_state_msg(np.zeros(8), names, velocities=np.arange(8.0))
    np.testing.assert_array_equal(conversions.joint_state_velocities(msg, JOINTS[::-1]),
                                  np.arange(7.0)[::-1])
    assert conversions.joint_state_velocities(JointState(name=names, position=[0.0] * 8),
                                              JOINTS) is None
    with pytest.raises(ValueError, match='velocities has 3 values for 8 joints'):
        conversions.joint_state_velocities(
            JointState(name=names, position=[0.0] * 8, velocity=[0.0] * 3), JOINTS)
    with pytest.raises(ValueError, match='velocities holds NaN'):
        conversions.joint_state_velocities(
            JointState(name=names, position=[0.0] * 8, velocity=[float('nan')] * 8), JOINTS)


def test_trajectory_of_another_arm_or_with_extra_values_names_the_problem():
    msg = conversions.trajectory_msg(np.zeros((3, 7)), JOINTS, duration=1.0)
    with pytest.raises(ValueError, match="lacks joints .*'left_s0'"):
        conversions.trajectory_from_msg(_other_arm(msg), JOINTS)
    msg = conversions.trajectory_msg(np.zeros((3, 7)), JOINTS, duration=1.0)
    with pytest.raises(ValueError, match="unknown joints .*'right_s0'"):
        conversions.trajectory_from_msg(_with_both_arms(msg), JOINTS)
    msg = conversions.trajectory_msg(np.zeros((3, 7)), JOINTS, duration=1.0)
    with pytest.raises(ValueError, match='point 0 positions has 8 values for 7 joints'):
        conversions.trajectory_from_msg(_extra_value(msg), JOINTS)


def test_a_trajectory_over_max_points_is_refused_before_its_points_are_read():
    msg = conversions.trajectory_msg(np.zeros((4, 7)), JOINTS, duration=1.0)
    msg.points[3].positions[0] = float('nan')
    with pytest.raises(ValueError, match='has 4 points; at most 3 are accepted'):
        conversions.trajectory_from_msg(msg, JOINTS, max_points=3)


def test_a_100000_point_trajectory_converts_in_order():
    rows = np.linspace(0.0, 1.0, 100_000)[:, None] * np.ones(7)
    times, positions = conversions.trajectory_from_msg(
        conversions.trajectory_msg(rows, JOINTS, duration=1000.0), JOINTS)
    assert positions.shape == (100_000, 7) and times[-1] == pytest.approx(1000.0)
    np.testing.assert_array_equal(positions, rows)


# ------------------------------------------------------------------ adaptation_node

def test_deeply_nested_weights_are_rejected_and_the_node_keeps_adapting(ros):
    """json.loads raised RecursionError (not ValueError): it escaped the callback."""
    node = adaptation.make_node(ros)
    client = adaptation.Client(ros, node)
    client.ready()
    client.ros.deliver(client.pubs['reward/weights'], String(data='[' * 100_000), node)
    assert ros.spin_until(lambda: len(client.status) > 0)
    reply = statuses(client.status)[0]
    assert reply['status'] == 'rejected' and 'nested too deeply' in reply['reason'], reply
    assert client.send(*adaptation.imitation())['success']


def _bad_joint_states():
    """Yield (label, JointState, expected words in the reason): all 7 joints named."""
    q = adaptation.imitation()[0][0]
    nan = conversions.joint_state_msg(q, JOINTS, velocities=np.zeros(7))
    nan.position[3] = float('nan')
    yield 'nan position', nan, 'positions holds nan'
    short = conversions.joint_state_msg(q, JOINTS, velocities=np.zeros(7))
    short.position = list(short.position[:6])
    yield 'fewer positions than names', short, 'positions has 6 values for 7 joints'
    velocities = conversions.joint_state_msg(q, JOINTS)
    velocities.velocity = [0.0] * 3
    yield 'velocities of another length', velocities, 'velocities has 3 values'
    moving = conversions.joint_state_msg(q, JOINTS, velocities=np.zeros(7))
    moving.velocity[0] = float('inf')
    yield 'infinite velocity', moving, 'velocities holds nan or infinite'


def test_unusable_joint_states_move_nothing_and_say_why(ros):
    """A bad state after good ones left the good one standing; bad velocities read as 'at rest'.

    Now the arm's state is unknown until the next good joint_states, and the status says why.
    """
    node = adaptation.make_node(ros, execute=True)
    client = adaptation.Client(ros, node)
    request = adaptation.imitation()
    client.park(request[0][0])
    client.arm_state = None  # only the test's joint_states from now on
    for label, msg, words in _bad_joint_states():
        ros.deliver(client.joint_states, msg, node)
        reply = client.send(*request)
        assert reply['success'] and not reply['executed'], (label, reply)
        assert words in reply['execute_reason'].lower(), (label, reply['execute_reason'])
        assert 'joint_states' in reply['execute_reason'], label
    client.settle()
    assert len(client.arm) == 0
    client.park(request[0][0])
    assert client.send(*request)['executed']
    assert ros.spin_until(lambda: len(client.arm) == 1)


def _bad_imitations(client):
    """Yield (label, (trajectory msg, std msg), expected words in the reason)."""
    y_d, std, times = adaptation.imitation()

    def pair(edit):
        mean_msg, std_msg = client.imitation_msgs(y_d, std, times)
        return edit(mean_msg), edit(std_msg)
    yield 'another arm', pair(_other_arm), 'lacks joints'
    yield 'both arms', pair(_with_both_arms), 'unknown joints'
    yield 'an 8th value', pair(_extra_value), '8 values for 7 joints'

    def one_point(msg):
        del msg.points[1:]
        return msg
    yield 'one point', pair(one_point), 'at least 2'

    def no_points(msg):
        del msg.points[:]
        return msg
    yield 'no points', pair(no_points), 'no points'

    def nan_velocity(msg):
        msg.points[2].velocities = [0.0] * 6 + [float('nan')]
        return msg
    yield 'nan velocity', pair(nan_velocity), 'velocities holds nan'

    def negative_time(msg):
        msg.points[0].time_from_start = Duration(sec=-1)
        return msg
    yield 'negative time', pair(negative_time), 'negative'
    big = adaptation.imitation(n=MAX_IMITATION_POINTS + 1)  # 100 000 took 870 MB and 8 s
    yield 'too many points', client.imitation_msgs(*big), f'at most {MAX_IMITATION_POINTS}'


def test_bad_imitations_are_rejected_a_reordered_one_is_adapted(ros):
    node = adaptation.make_node(ros, execute=True)
    client = adaptation.Client(ros, node)
    y_d, std, times = adaptation.imitation()
    client.park(y_d[0])
    for label, (mean_msg, std_msg), words in _bad_imitations(client):
        reply = client.send_msgs(mean_msg, std_msg)
        _assert_rejected(reply, label, words)
    client.settle()
    assert len(client.arm) == 0 and len(client.trajectory) == 0
    order = [3, 0, 6, 1, 5, 2, 4]  # the same imitation, its joints in another order
    mean_msg, std_msg = client.imitation_msgs(y_d[:, order], std[:, order], times)
    mean_msg.joint_names = std_msg.joint_names = [JOINTS[i] for i in order]
    reply = client.send_msgs(mean_msg, std_msg)
    assert reply['success'] and reply['executed'], reply
    assert ros.spin_until(lambda: len(client.arm) == 1)
    np.testing.assert_allclose(positions_of(client.trajectory.last)[1][0], y_d[0], atol=1e-9)


def _bad_markers():
    """Yield (label, MarkerArray, expected words in the reason)."""
    scene, _, _ = scenario()

    def edited(edit):
        array = obstacles_msg(scene.obstacles)
        edit(array.markers[1])  # markers[0] is the DELETEALL
        return array
    yield 'nan pose', edited(lambda m: setattr(m.pose.position, 'y', float('nan'))), 'non-finite'
    yield 'zero scale', edited(lambda m: setattr(m.scale, 'x', 0.0)), 'scale.x = 0.0'
    yield 'negative scale', edited(lambda m: setattr(m.scale, 'x', -0.2)), 'scale.x = -0.2'
    yield 'cylinder', edited(lambda m: setattr(m, 'type', Marker.CYLINDER)), 'only sphere'
    yield 'world frame', edited(lambda m: setattr(m.header, 'frame_id', 'world')), "'world'"
    yield 'action 1', edited(lambda m: setattr(m, 'action', 1)), 'unsupported action 1'
    yield 'body text', edited(lambda m: setattr(m, 'text', 'body_radius=big')), 'body_radius'
    yield 'tab in ns', edited(lambda m: setattr(m, 'ns', 'bo\twl')), 'control character'


def test_bad_markers_leave_the_scene_and_the_arm_alone(ros, kin):
    node = adaptation.make_node(ros, execute=True)
    client = adaptation.Client(ros, node)
    scene, _, _ = scenario()
    client.scene(scene.obstacles)
    for label, array, words in _bad_markers():
        count = len(client.status)
        client.ros.deliver(client.pubs['scene/obstacles'], array, node)
        reply = client.status_after(count)
        _assert_rejected(reply, label, words)
    # a DELETE of an unknown marker and an empty array change nothing: no answer at all
    unknown = Marker(ns='nothing', id=7, action=Marker.DELETE)
    for array in (MarkerArray(markers=[unknown]), MarkerArray()):
        client.ros.deliver(client.pubs['scene/obstacles'], array, node)
    client.settle()
    assert len(client.arm) == 0 and len(client.trajectory) == 0
    assert [o.kind for o in node._tracker.obstacles] == [o.kind for o in scene.obstacles]
    y_d, std, times = adaptation.imitation()
    client.park(y_d[0])
    reply = client.send(y_d, std, times)
    assert reply['success'] and reply['n_obstacles'] == len(scene.obstacles), reply


@pytest.mark.parametrize('text, words', [
    ('', 'non-empty'), ('   \n', 'non-empty'), ('\x1b[31mred', 'control character'),
    ('a\tb', 'control character')])
def test_an_empty_or_control_character_context_is_rejected(ros, text, words):
    node = adaptation.make_node(ros)
    client = adaptation.Client(ros, node)
    client.ready()
    client.ros.deliver(client.pubs['task/context'], String(data='knife'), node)
    client.ros.deliver(client.pubs['task/context'], String(data=text), node)
    assert ros.spin_until(lambda: len(client.status) > 0)
    reply = statuses(client.status)[0]
    assert reply['status'] == 'rejected' and 'task/context' in reply['reason'], reply
    assert words in reply['reason'], reply
    assert client.send(*adaptation.imitation())['context'] == 'knife'  # the last good one


def test_a_context_with_unicode_and_yaml_characters_is_a_name_like_any_other(ros):
    node = adaptation.make_node(ros)
    client = adaptation.Client(ros, node)
    client.ready()
    client.ros.deliver(client.pubs['task/context'], String(data=' schüssel: #1 \n'), node)
    assert client.send(*adaptation.imitation())['context'] == 'schüssel: #1'


# ------------------------------------------------------------------ learning_node

def test_a_bad_adapted_trajectory_is_named_when_feedback_comes(ros, tmp_path):
    """A NaN in the adapted trajectory is named as the adapted trajectory's, not the feedback's."""
    path = tmp_path / 'w.yaml'
    client = learning.Client(ros)
    client.target = learning.make_node(ros, path)
    client.publish_situation()
    y_d, _, adapted, correction = learning.trajectories()
    broken = conversions.trajectory_msg(adapted, JOINTS, duration=10.0, stamp=learning.STAMP)
    broken.points[20].positions[1] = float('nan')
    client.deliver('adaptation/trajectory', broken)
    reply = client.send_feedback(correction)
    assert reply['status'] == 'rejected', reply
    assert 'adaptation/trajectory' in reply['reason'] and 'NaN' in reply['reason'], reply
    assert not path.exists()
    client.deliver('adaptation/trajectory', conversions.trajectory_msg(
        adapted, JOINTS, times=np.linspace(0.0, 10.0, 200), stamp=learning.STAMP))
    assert client.send_feedback(correction)['status'] == 'updated'


def test_bad_contexts_and_scenes_never_touch_the_learned_weights(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = learning.Client(ros)
    node = client.target = learning.make_node(ros, path)
    client.publish_situation()
    assert client.send_feedback(learning.trajectories()[3])['status'] == 'updated'
    learned = path.read_bytes()
    count = len(client.status)
    bad_scene = obstacles_msg(scenario()[0].obstacles)
    bad_scene.markers[1].scale.x = -1.0
    for topic, msg in (('task/context', String(data='')),
                       ('task/context', String(data='x' * 65)),
                       ('task/context', String(data='cup\x07')),
                       ('scene/obstacles', bad_scene)):
        client.deliver(topic, msg)
    ros.settle(node, client.node)
    replies = statuses(client.status)[count:]
    assert [r['status'] for r in replies] == ['rejected'] * 4, replies
    assert [r['reason'].split(':')[0] for r in replies] == [
        'task/context'] * 3 + ['scene/obstacles']
    assert path.read_bytes() == learned
    assert node._task_context == 'leaking_bottle' and len(node._tracker) == 1


def test_weights_learned_for_a_unicode_context_survive_a_restart(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = learning.Client(ros)
    first = client.target = learning.make_node(ros, path)
    client.publish_situation()
    client.deliver('task/context', String(data='schüssel: #1'))
    client.deliver('adaptation/trajectory', conversions.trajectory_msg(
        learning.trajectories()[2], JOINTS, times=np.linspace(0.0, 10.0, 200),
        stamp=learning.STAMP))
    reply = client.send_feedback(learning.trajectories()[3])
    assert reply['status'] == 'updated' and reply['context'] == 'schüssel: #1', reply
    learned = WeightStore(path).table()
    ros.executor.remove_node(first)
    first.destroy_node()
    late = learning.Client(ros)
    learning.make_node(ros, path)
    assert ros.spin_until(lambda: len(late.weights))
    assert late.latest_weights() == learned and 'schüssel: #1' in learned['objects']


# ------------------------------------------------------------------ feedback_node

def test_more_bad_feedback_is_rejected_with_the_reason(ros):
    node = feedback.make_node(ros)
    client = feedback.Client(ros)
    times, positions = feedback.correction(n_points=10)

    def msg():
        return conversions.trajectory_msg(positions, JOINTS, times=times)
    negative = msg()
    negative.points[0].time_from_start = Duration(sec=-1)
    velocity = msg()
    velocity.points[4].velocities = [float('inf')] * 7
    for label, bad, words in (('another arm', _other_arm(msg()), 'lacks joints'),
                              ('both arms', _with_both_arms(msg()), 'unknown joints'),
                              ('an 8th value', _extra_value(msg()), '8 values for 7 joints'),
                              ('negative time', negative, 'negative'),
                              ('inf velocity', velocity, 'velocities holds nan or infinite')):
        reply = client.send(bad)
        _assert_rejected(reply, label, words, 'feedback/trajectory: ')
    ros.settle(node, client.node)
    assert len(client.accepted) == 0
    assert client.send(msg())['status'] == 'accepted'


def test_a_100000_point_feedback_is_resampled_and_the_node_keeps_working(ros):
    node = feedback.make_node(ros)
    client = feedback.Client(ros)
    _, start, goal = scenario()
    s = np.linspace(0.0, 1.0, 100_000)
    positions = start + (goal - start) * (3 * s ** 2 - 2 * s ** 3)[:, None]
    reply = client.send(conversions.trajectory_msg(positions, JOINTS, duration=1000.0),
                        timeout=60.0)
    assert reply['status'] == 'accepted' and reply['points'] == 200, reply
    assert ros.spin_until(lambda: len(client.accepted) == 1)
    np.testing.assert_allclose(positions_of(client.accepted.last)[1][[0, -1]],
                               positions[[0, -1]], atol=1e-9)
    times, rows = feedback.correction()
    assert client.send(conversions.trajectory_msg(rows, JOINTS, times=times))[
        'status'] == 'accepted'
    ros.settle(node, client.node)
    assert len(client.accepted) == 2


# ------------------------------------------------------------------ imitation_node

def test_requests_with_both_arms_or_bad_velocities_are_rejected(ros, demos):
    node = imitation.make_node(ros, demos)
    client = imitation.Client(ros)
    _, start, goal = scenario()
    velocities = imitation.request(start, goal)
    velocities.points[1].velocities = [float('nan')] * 7
    for label, msg, words in (
            ('both arms', _with_both_arms(imitation.request(start, goal)), 'unknown joints'),
            ('another arm', _other_arm(imitation.request(start, goal)), 'lacks joints'),
            ('an 8th value', _extra_value(imitation.request(start, goal)), '8 values'),
            ('nan velocity', velocities, 'velocities holds nan')):
        reply = client.send(msg)
        _assert_rejected(reply, label, words, 'task/request: ')
    ros.settle(node, client.node)
    assert len(client.trajectory) == 0
    assert client.send(imitation.request(start, goal))['status'] == 'ok'
    assert client.send(imitation.request(start, start))['status'] == 'ok'  # "stay": no error
    assert ros.spin_until(lambda: len(client.trajectory) == 2)
    _, mean = positions_of(client.trajectory.last)
    np.testing.assert_allclose(mean[[0, -1]], [start, start], atol=0.01)


# ------------------------------------------------------------------ sim_node

def test_one_point_trajectories(ros, tmp_path):
    rig = sim.Rig(ros, tmp_path)
    here = rig.positions()
    report = rig.execute(conversions.trajectory_msg(here, JOINTS, times=[0.0]))
    assert report['status'] == 'succeeded', report        # "hold where you are"
    report = rig.execute(conversions.trajectory_msg(sim.GOAL, JOINTS, times=[2.0]))
    assert report['status'] == 'succeeded', report        # from the current state, in 2 s
    np.testing.assert_allclose(rig.positions(), sim.GOAL, atol=0.02)
    report = rig.execute(conversions.trajectory_msg(here, JOINTS, times=[0.0]))
    assert report['status'] == 'rejected' and 'rad away from the arm' in report['reason']


def test_commands_for_another_arm_bad_velocities_or_short_states_move_nothing(ros, tmp_path):
    rig = sim.Rig(ros, tmp_path)
    before = rig.positions()
    velocity = sim._move(sim.GOAL)
    for point in velocity.points:
        point.velocities = [0.0] * 7
    velocity.points[5].velocities[1] = float('nan')
    for label, msg, words in (('another arm', _other_arm(sim._move(sim.GOAL)), 'lacks joints'),
                              ('both arms', _with_both_arms(sim._move(sim.GOAL)), 'unknown'),
                              ('an 8th value', _extra_value(sim._move(sim.GOAL)), '8 values'),
                              ('nan velocity', velocity, 'velocities holds nan')):
        report = rig.execute(msg)
        assert report['status'] == 'rejected', (label, report)
        assert words in report['reason'].lower(), (label, report['reason'])
    short = conversions.joint_state_msg(sim.GOAL, JOINTS)
    short.position = list(short.position[:5])
    rig.set_joints_pub.publish(short)

    def answers():  # sim/status also repeats the trajectories' refusals
        return [r for r in statuses(rig.status) if r.get('input') == 'sim/set_joints']
    assert ros.spin_until(answers, 5.0)
    report = answers()[0]
    assert report['status'] == 'rejected', report
    assert 'positions has 5 values for 7 joints' in report['reason'], report
    np.testing.assert_allclose(rig.positions(), before, atol=1e-3)
    assert rig.execute(sim._move(sim.GOAL))['status'] == 'succeeded'


def test_a_100000_point_trajectory_is_executed_and_joint_states_keep_flowing(ros, tmp_path):
    rig = sim.Rig(ros, tmp_path)
    msg = conversions.trajectory_msg(sim._rows(sim.GOAL, points=100_000), JOINTS, 4.0)
    report = rig.execute(msg, timeout=60.0)
    assert report['status'] == 'succeeded', report
    count = len(rig.states)
    assert ros.spin_until(lambda: len(rig.states) > count + 10, 10.0)


# ------------------------------------------------------------------ parameters, by the service

def _set_request(name, value):
    """Return a SetParameters request for one parameter (a double, a string or an integer)."""
    if isinstance(value, str):
        kind = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    elif isinstance(value, int):
        kind = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    else:
        kind = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return SetParameters.Request(parameters=[ParameterMsg(name=name, value=kind)])


def test_bad_parameters_set_through_the_service_are_refused_with_the_reason(ros):
    """What ``ros2 param set`` sends: a negative, a wrong type, an out-of-range value."""
    node = adaptation.make_node(ros)
    probe = ros.node('param_user')
    service = probe.create_client(SetParameters, f'{node.get_name()}/set_parameters')
    for name, value, words in (('time_limit', -1.0, 'time_limit'),
                               ('time_limit', 'fast', 'type'),
                               ('horizon', 0, 'horizon'),
                               ('approach', 'jump', 'plan, refuse'),
                               ('start_tolerance', 1e9, 'start_tolerance')):
        before = node.get_parameter(name).value
        result = ros.call(service, _set_request(name, value)).results[0]
        assert not result.successful, (name, value)
        assert words in result.reason, (name, value, result.reason)
        assert node.get_parameter(name).value == before
    result = ros.call(service, _set_request('time_limit', 30.0)).results[0]
    assert result.successful and node.get_parameter('time_limit').value == 30.0
    client = adaptation.Client(ros, node)
    assert client.send(*adaptation.imitation())['success']


# ------------------------------------------------------------------ obstacles of no size

def _tiny_markers(scale):
    """Return a MarkerArray of the scenario's obstacles shrunk to ``scale`` (m) across."""
    array = obstacles_msg(scenario()[0].obstacles)
    for marker in array.markers[1:]:
        marker.scale.x = marker.scale.y = marker.scale.z = scale
        marker.text = ''
    return array


@pytest.mark.parametrize('scale', [1e-300, 1e-9])
def test_a_vanishingly_small_obstacle_is_simulated(ros, tmp_path, scale):
    rig = sim.Rig(ros, tmp_path)
    count = len(rig.status)
    rig.obstacle_pub.publish(_tiny_markers(scale))
    assert ros.spin_until(lambda: len(rig.status) > count, 5.0)
    report = json.loads(rig.status.last.data)
    assert report['status'] == 'obstacles', report
    assert [o['radius'] for o in report['obstacles']] == [scale / 2]
    assert rig.execute(sim._move(sim.GOAL))['status'] == 'succeeded'


@pytest.mark.parametrize('scale', [1e-300, 1e-9])
def test_a_vanishingly_small_obstacle_is_adapted_around(ros, scale):
    node = adaptation.make_node(ros)
    client = adaptation.Client(ros, node)
    client.ready()
    client.ros.deliver(client.pubs['scene/obstacles'], _tiny_markers(scale), node)
    reply = client.send(*adaptation.imitation())
    assert reply['success'] and reply['n_obstacles'] == 1, reply


def test_start_positions_outside_the_joint_limits_are_refused(ros, tmp_path):
    """Finite start positions beyond the limits are refused; sim/reset never puts the arm there."""
    rig = sim.Rig(ros, tmp_path)
    beyond = list(sim.DEFAULT_START)
    beyond[3] = 5.0
    result = rig.sim.set_parameters([Parameter('start_positions', value=beyond)])[0]
    assert not result.successful and 'left_e1 = 5.0000 rad is outside' in result.reason, result
    reset = rig.probe.create_client(Trigger, 'sim/reset')
    assert ros.call(reset, Trigger.Request()).success
    count = len(rig.states)
    assert ros.spin_until(lambda: len(rig.states) > count)
    np.testing.assert_allclose(rig.positions(), sim.DEFAULT_START, atol=1e-3)
    with pytest.raises(ValueError, match='left_e1 = 5.0000 rad is outside'):
        sim.SimNode(context=ros.context, parameter_overrides=[
            Parameter('start_positions', value=beyond)])


@pytest.mark.parametrize('value, words', [('x' * 65, 'at most 64'),
                                          ('a\tb', 'control character')])
def test_a_context_parameter_the_topic_would_refuse_is_refused(ros, tmp_path, value, words):
    """task/context refused it, the parameter took it (learning then refused every feedback)."""
    for node in (adaptation.make_node(ros), learning.make_node(ros, tmp_path / 'w.yaml')):
        result = node.set_parameters([Parameter('context', value=value)])[0]
        assert not result.successful and words in result.reason, (node.get_name(), result)
        assert node.get_parameter('context').value == 'leaking_bottle'
