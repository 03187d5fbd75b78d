"""Node health on /diagnostics, DEBUG lines per request, imitation readiness latched."""

import json

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.adaptation_node import AdaptationNode
from coadapt_ros.nodes.bag_recorder import BagRecorder
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.learning_node import LearningNode
from coadapt_ros.nodes.sim_node import SimNode
from node_fixtures import JOINTS, obstacles_msg, request, scenario, statuses
from ros_utils import node_process

pytestmark = pytest.mark.ros


def _latest_by_node(collected):
    """Return {status name: DiagnosticStatus} of the latest arrays received."""
    latest = {}
    for array in collected.messages:
        for status in array.status:
            latest[status.name] = status
    return latest


def _values(status):
    return {kv.key: kv.value for kv in status.values}


def _imitation_pair(n=30):
    _, start, goal = scenario()
    y_d = start + (goal - start) * np.linspace(0.0, 1.0, n)[:, None]
    times = np.linspace(0.0, 10.0, n)
    return (conversions.trajectory_msg(y_d, JOINTS, times=times, stamp=Time(sec=7)),
            conversions.trajectory_msg(np.full_like(y_d, 0.02), JOINTS, times=times,
                                       stamp=Time(sec=7)))


def test_every_node_says_it_is_ready_on_diagnostics(ros, tmp_path, demos):
    ros.add(SimNode(context=ros.context))
    ros.add(ImitationNode(context=ros.context, parameter_overrides=[
        Parameter('demonstrations', value=[str(demos)])]))
    ros.add(AdaptationNode(context=ros.context))
    ros.add(FeedbackNode(context=ros.context))
    ros.add(LearningNode(context=ros.context, parameter_overrides=[
        Parameter('weights_file', value=str(tmp_path / 'w.yaml'))]))
    ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))]))
    probe = ros.node('monitor')
    diagnostics = ros.collect(probe, DiagnosticArray, '/diagnostics', qos.STATUS)
    names = {f'{n}: health' for n in ('sim_node', 'imitation_node', 'adaptation_node',
                                      'feedback_node', 'learning_node', 'bag_recorder')}
    assert ros.spin_until(lambda: names <= set(_latest_by_node(diagnostics)), timeout=20.0)
    for name, status in _latest_by_node(diagnostics).items():
        assert status.level == DiagnosticStatus.OK, (name, status.message)
        values = _values(status)
        assert values['ready'] == 'True' and 'last_error' in values, name
        assert status.hardware_id.startswith('/'), name


def test_unusable_demonstrations_are_an_error_and_failures_a_warning(ros, tmp_path):
    ros.add(ImitationNode(context=ros.context, parameter_overrides=[
        Parameter('demonstrations', value=[str(tmp_path / 'none')])]))
    ros.add(AdaptationNode(context=ros.context, parameter_overrides=[
        Parameter('time_limit', value=60.0), Parameter('horizon', value=5)]))
    probe = ros.node('monitor')
    diagnostics = ros.collect(probe, DiagnosticArray, '/diagnostics', qos.STATUS)
    pubs = [probe.create_publisher(JointTrajectory, f'imitation/{part}', qos.LATCHED)
            for part in ('trajectory', 'std')]
    status = ros.collect(probe, String, 'adaptation/status', qos.LATCHED)
    mean, std = _imitation_pair()
    std.points[3].positions[0] = -1.0       # a negative std: the adaptation is rejected
    for pub, msg in zip(pubs, (mean, std)):
        assert ros.wait_for_subscribers(pub, timeout=10.0)
        pub.publish(msg)
    assert ros.spin_until(lambda: len(status), timeout=30.0)

    def settled():
        latest = _latest_by_node(diagnostics)
        return ('imitation_node: health' in latest and 'adaptation_node: health' in latest
                and latest['adaptation_node: health'].level == DiagnosticStatus.WARN)
    assert ros.spin_until(settled, timeout=10.0)
    latest = _latest_by_node(diagnostics)
    imitation = latest['imitation_node: health']
    assert imitation.level == DiagnosticStatus.ERROR
    assert 'cannot learn' in imitation.message and _values(imitation)['ready'] == 'False'
    adaptation = latest['adaptation_node: health']
    assert 'negative' in _values(adaptation)['last_error']


def test_debug_log_level_shows_timings_qp_counts_and_weights_per_request(ros):
    with node_process('adaptation_node', params={'time_limit': 60.0},
                      log_level='debug') as node:
        probe = ros.node('client')
        status = ros.collect(probe, String, 'adaptation/status', qos.LATCHED)
        scene = probe.create_publisher(MarkerArray, 'scene/obstacles', qos.LATCHED)
        scene.publish(obstacles_msg(scenario()[0].obstacles))
        pubs = [probe.create_publisher(JointTrajectory, f'imitation/{part}', qos.LATCHED)
                for part in ('trajectory', 'std')]
        for pub, msg in zip(pubs, _imitation_pair()):
            assert ros.wait_for_subscribers(pub, timeout=30.0)
            pub.publish(msg)
        assert ros.spin_until(lambda: any(s.get('n_obstacles') == 1
                                          for s in statuses(status)), timeout=60.0)
        assert node.wait_for_log('qp_solves', timeout=10.0), node.log()
        log = node.log()
    line = next(line for line in log.splitlines()
                if '[DEBUG]' in line and '[adaptation_node]: adaptation (' in line)
    assert 'qp_solves' in line and 'total' in line and 'obstacle' in line


def test_imitation_answers_an_early_request_and_its_readiness_is_latched(ros, demos):
    probe = ros.node('client')
    requests = probe.create_publisher(JointTrajectory, 'task/request', qos.TRAJECTORY)
    replies = ros.collect(probe, String, 'imitation/status', qos.STATUS)
    with node_process('imitation_node', params={'demonstrations': [str(demos)]}) as node:
        # sent as soon as the node subscribes, which it does before it learns the ProMP
        assert ros.wait_for_subscribers(requests, timeout=30.0), node.log()
        _, start, goal = scenario()
        requests.publish(request(start, goal))
        assert ros.spin_until(lambda: any(r['status'] == 'ok' for r in statuses(replies)),
                              timeout=30.0), node.log()
        late = ros.collect(ros.node('late'), String, 'imitation/status', qos.LATCHED)
        assert ros.spin_until(lambda: len(late), timeout=10.0)
        latched = json.loads(late.last.data)
        assert latched['ready'] is True and latched['status'] == 'ok'
