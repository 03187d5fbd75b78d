"""feedback_node: validation and resampling of feedback trajectories, kinesthetic capture."""

import json
import re

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.util.resources import share_path
from node_fixtures import (BackgroundSpin, config_parameters, declared_parameters, JOINTS,
                           positions_of, publish_at_rate, publish_in_batches, scenario, statuses,
                           synthetic_demo)
from ros_utils import node_process

pytestmark = pytest.mark.ros


class Client:
    """The user's side: publishes feedback and joint states, calls the capture services."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('user')
        self.status = ros.collect(self.node, String, 'feedback/status', qos.STATUS)
        self.accepted = ros.collect(self.node, JointTrajectory, 'feedback/accepted',
                                    qos.TRAJECTORY)
        self.feedback = self.node.create_publisher(JointTrajectory, 'feedback/trajectory',
                                                   qos.TRAJECTORY)
        self.joint_states = self.node.create_publisher(JointState, 'joint_states',
                                                       qos.JOINT_STATES)
        self.start = self.node.create_client(Trigger, 'feedback/start')
        self.stop = self.node.create_client(Trigger, 'feedback/stop')

    def send(self, msg, timeout=5.0):
        """Publish a feedback trajectory; return the next status (a dict)."""
        assert self.ros.wait_for_subscribers(self.feedback)
        count = len(self.status)
        self.feedback.publish(msg)
        assert self.ros.spin_until(lambda: len(self.status) > count, timeout)
        return statuses(self.status)[count]


def make_node(ros, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(FeedbackNode(context=ros.context, parameter_overrides=overrides))


def correction(n_points=57, duration=6.0, seed=0):
    """Return times (N,), positions (N, 7) of a smooth correction with uneven timing."""
    _, start, goal = scenario()
    rng = np.random.default_rng(seed)
    times = np.sort(rng.uniform(0.0, duration, n_points))
    times[0], times[-1] = 0.0, duration
    s = times / duration
    positions = start + (goal - start) * s[:, None]
    positions[:, 1] -= 0.2 * np.sin(np.pi * s)
    return times, positions


def test_feedback_no_learner_hears_is_accepted_with_a_warning(ros):
    node = make_node(ros)
    user = ros.node('user_without_learner')
    status = ros.collect(user, String, 'feedback/status', qos.STATUS)
    feedback = user.create_publisher(JointTrajectory, 'feedback/trajectory', qos.TRAJECTORY)
    assert ros.wait_for_subscribers(feedback)
    times, positions = correction()
    feedback.publish(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert ros.spin_until(lambda: len(status))
    (reply,) = statuses(status)
    assert reply['status'] == 'accepted' and reply['learners'] == 0, reply
    assert 'went to no one' in reply['warning'] and 'not learned' in reply['warning']
    client = Client(ros)   # subscribes to feedback/accepted, as learning_node does
    assert ros.spin_until(lambda: node._accepted_pub.get_subscription_count() > 0)
    reply = client.send(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert reply['learners'] == 1 and 'warning' not in reply, reply
    assert ros.spin_until(lambda: len(client.accepted))


def test_feedback_only_a_recorder_hears_is_not_counted_as_learned(ros):
    # bag_recorder subscribes to feedback/accepted too: counted as a learner, the warning would
    # never come while learning_node is down and the feedback would be silently lost
    node = make_node(ros)
    recorder = ros.node('bag_recorder')
    ros.collect(recorder, JointTrajectory, 'feedback/accepted', qos.TRAJECTORY)
    client_node = ros.node('user_with_recorder')
    status = ros.collect(client_node, String, 'feedback/status', qos.STATUS)
    feedback = client_node.create_publisher(JointTrajectory, 'feedback/trajectory',
                                            qos.TRAJECTORY)
    assert ros.wait_for_subscribers(feedback)
    assert ros.spin_until(lambda: node._accepted_pub.get_subscription_count() == 1)
    times, positions = correction()
    feedback.publish(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert ros.spin_until(lambda: len(status))
    (reply,) = statuses(status)
    assert reply['status'] == 'accepted' and reply['learners'] == 0, reply
    assert reply['readers'] == ['/bag_recorder'], reply
    assert 'only /bag_recorder (a recorder) heard it' in reply['warning'], reply
    client = Client(ros)   # subscribes to feedback/accepted, as learning_node does
    assert ros.spin_until(lambda: node._accepted_pub.get_subscription_count() == 2)
    reply = client.send(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert reply['learners'] == 1 and 'warning' not in reply, reply
    assert len(reply['readers']) == 2, reply


def test_feedback_with_more_than_max_points_is_rejected(ros):
    node = make_node(ros, max_points=100)
    client = Client(ros)
    times, positions = correction(n_points=101)
    reply = client.send(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert reply['status'] == 'rejected', reply
    assert 'has 101 points; at most 100' in reply['reason'], reply
    ros.settle(node, client.node)
    assert len(client.accepted) == 0
    times, positions = correction(n_points=100)   # the node keeps working
    assert client.send(conversions.trajectory_msg(positions, JOINTS, times=times))[
        'status'] == 'accepted'


def test_feedback_of_any_length_and_timing_is_resampled_to_T(ros):
    make_node(ros)
    client = Client(ros)
    times, positions = correction()
    reply = client.send(conversions.trajectory_msg(positions, JOINTS, times=times))
    assert reply['status'] == 'accepted', reply
    assert client.ros.spin_until(lambda: len(client.accepted))
    out_times, out = positions_of(client.accepted.last)
    assert out.shape == (200, 7)
    np.testing.assert_allclose(out_times, np.linspace(0.0, 6.0, 200), atol=1e-8)
    np.testing.assert_allclose(out[[0, -1]], positions[[0, -1]], atol=1e-9)
    expected = np.stack([np.interp(out_times, times, positions[:, j]) for j in range(7)], 1)
    np.testing.assert_allclose(out, expected, atol=1e-9)


def test_untimed_feedback_is_spread_over_the_duration_parameter(ros):
    make_node(ros, duration=4.0)
    client = Client(ros)
    _, positions = correction(n_points=20)
    msg = conversions.trajectory_msg(positions, JOINTS, duration=1.0)
    for point in msg.points:
        point.time_from_start = conversions.seconds_to_duration(0.0)
    assert client.send(msg)['status'] == 'accepted'
    assert client.ros.spin_until(lambda: len(client.accepted))
    out_times, out = positions_of(client.accepted.last)
    assert out_times[-1] == pytest.approx(4.0)


def _bad_feedback(kin):
    """Yield (label, message, expected words in the reason)."""
    times, positions = correction(n_points=10)

    def edited(edit):
        msg = conversions.trajectory_msg(positions, JOINTS, times=times)
        edit(msg)
        return msg

    def set_value(index, joint, value):
        return lambda m: m.points[index].positions.__setitem__(joint, value)

    def set_time(index, seconds):
        return lambda m: setattr(m.points[index], 'time_from_start',
                                 conversions.seconds_to_duration(seconds))

    yield 'nan', edited(set_value(3, 2, float('nan'))), 'nan'
    yield 'inf', edited(set_value(5, 0, -float('inf'))), 'infinite'

    def six_joints(msg):
        msg.joint_names = list(JOINTS[:6])
        for p in msg.points:
            p.positions = list(p.positions[:6])
    yield 'six joints', edited(six_joints), 'lacks'

    def unknown(msg):
        msg.joint_names.append('head_pan')
        for p in msg.points:
            p.positions = list(p.positions) + [0.0]
    yield 'unknown name', edited(unknown), 'unknown'

    def duplicated(msg):
        msg.joint_names[0] = msg.joint_names[1]
    yield 'duplicated name', edited(duplicated), 'duplicated'
    yield 'repeated time', edited(set_time(4, times[3])), 'not strictly increasing'
    yield 'decreasing time', edited(set_time(6, 0.1)), 'not strictly increasing'
    yield 'one point', edited(lambda m: m.points.__delitem__(slice(1, None))), 'at least 2'
    yield 'empty', JointTrajectory(joint_names=list(JOINTS)), 'no points'
    yield 'out of limits', edited(set_value(7, 3, kin.lower[3] - 0.3)), 'limits at left_e1'


def test_bad_feedback_is_rejected_with_the_reason_and_nothing_is_accepted(ros, kin):
    node = make_node(ros)
    client = Client(ros)
    for label, msg, words in _bad_feedback(kin):
        reply = client.send(msg)
        assert reply['status'] == 'rejected', (label, reply)
        assert words in reply['reason'].lower(), (label, reply['reason'])
    ros.settle(node, client.node)  # whatever it published is here now
    assert len(client.accepted) == 0
    times, positions = correction()
    assert client.send(conversions.trajectory_msg(positions, JOINTS, times=times))[
        'status'] == 'accepted'


def _joint_states(times, positions):
    """Return JointState messages (stamped) that also carry the right arm and a gripper."""
    extra = ['right_s0', 'left_gripper']
    msgs = []
    for t, q in zip(times, positions):
        msg = conversions.joint_state_msg(list(q) + [0.3, 100.0], list(JOINTS) + extra)
        msg.header.stamp = Time(sec=1000 + int(t), nanosec=int(round((t % 1.0) * 1e9)))
        msgs.append(msg)
    return msgs


def test_kinesthetic_capture_trims_the_rest_and_publishes_the_movement(ros):
    node = make_node(ros)
    client = Client(ros)
    _, start, goal = scenario()
    times, positions = synthetic_demo(start, goal, np.random.default_rng(1), rate=100.0,
                                      duration=2.0, rest=0.5)
    assert ros.call(client.start, Trigger.Request()).success
    messages = _joint_states(times, positions)
    broken = _joint_states(times[100:101], positions[100:101])[0]
    broken.position[2] = float('nan')
    gripper_only = conversions.joint_state_msg([0.02], ['left_gripper'])
    # every sample reaches the node (its queue holds 10): the stamps, not the pace, count
    publish_in_batches(ros, client.joint_states,
                       messages[:100] + [broken, gripper_only] + messages[100:], node)
    reply = ros.call(client.stop, Trigger.Request())
    assert reply.success, reply.message
    assert json.loads(reply.message)['invalid_ignored'] == 1  # the NaN one; not the gripper's
    assert ros.spin_until(lambda: len(client.accepted))
    out_times, out = positions_of(client.accepted.last)
    assert out.shape == (200, 7)
    # the rest (0.5 s at each end) is trimmed: about 2 s of movement remain
    assert 1.6 < out_times[-1] < 2.4
    np.testing.assert_allclose(out[0], start, atol=0.02)
    np.testing.assert_allclose(out[-1], goal, atol=0.02)


def test_a_rejected_capture_is_kept_to_be_checked_again(ros):
    # a person's kinesthetic correction is not thrown away with its rejection
    node = make_node(ros)
    client = Client(ros)
    _, start, goal = scenario()
    times, positions = synthetic_demo(start, goal, np.random.default_rng(1), rate=100.0,
                                      duration=2.0, rest=0.5)
    positions[120, 3] += 0.01   # a jolt: 200 rad/s^2 over 10 ms, above acceleration_limit
    assert ros.call(client.start, Trigger.Request()).success
    publish_in_batches(ros, client.joint_states, _joint_states(times, positions), node)
    reply = ros.call(client.stop, Trigger.Request())
    assert not reply.success and 'acceleration_limit' in reply.message, reply.message
    # where (the rest at the start is trimmed: the jolt at 1.2 s is 0.5-0.7 s after it)
    assert re.search(r'\(0\.[5-7]\d\d s after the first\)', reply.message), reply.message
    assert 'the capture is kept' in reply.message, reply.message
    node.set_parameters([Parameter('acceleration_limit', value=500.0)])
    reply = ros.call(client.stop, Trigger.Request())   # no new recording: the kept one
    assert reply.success, reply.message
    report = json.loads(reply.message)
    assert report['source'] == 'kinesthetic capture (checked again)', report
    assert report['samples'] == len(times), report
    assert ros.spin_until(lambda: len(client.accepted))
    reply = ros.call(client.stop, Trigger.Request())   # accepted: nothing is kept any more
    assert not reply.success and 'not recording' in reply.message, reply.message
    # a kept capture is discarded by the next feedback/start, which says so
    node.set_parameters([Parameter('acceleration_limit', value=50.0)])
    assert ros.call(client.start, Trigger.Request()).success
    publish_in_batches(ros, client.joint_states, _joint_states(times, positions), node)
    assert not ros.call(client.stop, Trigger.Request()).success
    reply = ros.call(client.start, Trigger.Request())
    assert reply.success and 'rejected capture' in reply.message, reply.message
    reply = ros.call(client.stop, Trigger.Request())
    assert not reply.success and 'only 0' in reply.message, reply.message


def test_capture_services_refuse_what_makes_no_sense(ros):
    node = make_node(ros)
    client = Client(ros)
    reply = ros.call(client.stop, Trigger.Request())
    assert not reply.success and 'not recording' in reply.message
    assert ros.call(client.start, Trigger.Request()).success
    reply = ros.call(client.stop, Trigger.Request())
    assert not reply.success and 'only 0' in reply.message
    # a capture of an arm at rest has nothing left after trimming
    assert ros.call(client.start, Trigger.Request()).success
    _, start, _ = scenario()
    publish_in_batches(ros, client.joint_states,
                       _joint_states(np.arange(50) / 100.0, np.repeat(start[None], 50, 0)), node)
    reply = ros.call(client.stop, Trigger.Request())
    assert not reply.success and 'rad/s' in reply.message
    ros.settle(node, client.node)
    assert len(client.accepted) == 0
    # a second feedback/start says what it throws away
    assert ros.call(client.start, Trigger.Request()).success
    publish_in_batches(ros, client.joint_states,
                       _joint_states(np.arange(20) / 100.0, np.repeat(start[None], 20, 0)), node)
    reply = ros.call(client.start, Trigger.Request())
    assert reply.success and 'the 20 samples recorded' in reply.message, reply.message


def test_a_1khz_flood_of_feedback_is_survived(ros, kin):
    node = make_node(ros)
    client = Client(ros)
    times, positions = correction(n_points=30)
    good = conversions.trajectory_msg(positions, JOINTS, times=times)
    bad = [msg for _, msg, _ in _bad_feedback(kin)]
    # the last one is good: a reader that falls behind drops the oldest, never the newest
    flood = [good if i % 50 == 49 else bad[i % len(bad)] for i in range(1000)]
    assert ros.wait_for_subscribers(client.feedback)
    with BackgroundSpin(ros):
        publish_at_rate(client.feedback, flood, rate=1000.0)
    ros.settle(client.node, node)  # the node has taken what it kept of the flood
    ros.settle(node, client.node)  # and its answers are here
    assert len(client.accepted) >= 1
    assert client.send(good)['status'] == 'accepted'


def test_config_file_holds_every_parameter_with_its_default(ros):
    node = make_node(ros)
    assert config_parameters('feedback_node.yaml') == declared_parameters(node)


def test_entry_point_accepts_feedback_and_stops_on_sigint(ros):
    with node_process('feedback_node',
                      params_file=share_path('config', 'feedback_node.yaml')) as proc:
        client = Client(ros)   # before the node is up: it matches the volatile readers first
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        times, positions = correction()
        assert ros.wait_for_subscribers(client.feedback, timeout=30.0), proc.log()
        reply = client.send(conversions.trajectory_msg(positions, JOINTS, times=times), 10.0)
        assert reply['status'] == 'accepted'
        assert ros.spin_until(lambda: len(client.accepted), 5.0)
        assert proc.stop() == 0


def _feedback_msg(positions, times):
    return conversions.trajectory_msg(positions, JOINTS, times=times)


def test_feedback_no_person_could_give_is_rejected(ros, kin):
    """Alternating between the joint limits every 50 ms, or through the table: refused."""
    make_node(ros)
    client = Client(ros)
    times = np.arange(200) * 0.05
    corners = np.where((np.arange(200) % 2 == 0)[:, None], kin.lower, kin.upper)
    reply = client.send(_feedback_msg(corners, times))
    assert reply['status'] == 'rejected' and 'velocity limit' in reply['reason'], reply
    _, start, goal = scenario()
    line = start + (goal - start) * np.linspace(0.0, 1.0, 200)[:, None]
    shaky = line.copy()
    shaky[::2, 5] += 0.15  # w1 zig-zag of 0.15 rad every 50 ms: 3 rad/s (< 4), 120 rad/s^2
    reply = client.send(_feedback_msg(shaky, times))
    assert reply['status'] == 'rejected' and 'accelerates' in reply['reason'], reply
    # the tool pushed 5 cm under the table surface, half way
    target = kin.fk(line[100]) * np.array([1.0, 1.0, 0.0]) + np.array([0.0, 0.0, -0.15])
    q_down = kin.clip(kin.inverse(target, line[100])[0])
    blend = np.sin(np.linspace(0.0, np.pi, 200))[:, None]
    low = line + blend * (q_down - line[100])
    assert kin.fk(low)[:, 2].min() < -0.11
    reply = client.send(_feedback_msg(low, times))
    assert reply['status'] == 'rejected' and 'below the table' in reply['reason'], reply
    assert len(client.accepted) == 0
    reply = client.send(_feedback_msg(line, times))  # an ordinary correction still passes
    assert reply['status'] == 'accepted', reply
