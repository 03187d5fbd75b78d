"""Node parameters: every change is applied or refused, every shipped YAML key is declared.

Per node: a read-only parameter refuses a change; a bad value of a dynamic one is refused with
the reason; a good value is applied and observable. config/robot.yaml starts sim_node, and a
missing or broken URDF stops it with one clear line and exit status 2.
"""

from pathlib import Path

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
import yaml

from coadapt_ros.adaptation import AdaptationConfig
from coadapt_ros.nodes import conversions, parameters, qos
from coadapt_ros.nodes.adaptation_node import AdaptationNode
from coadapt_ros.nodes.bag_recorder import BagRecorder
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.learning_node import LearningNode
from coadapt_ros.nodes.sim_node import SimNode
from coadapt_ros.util.resources import share_dir, share_path
from node_fixtures import config_parameters, declared_parameters, JOINTS, scenario, statuses
from ros_utils import node_process, RosHarness

pytestmark = pytest.mark.ros


def _overrides(params):
    return [Parameter(k, value=v) for k, v in params.items()]


def build(ros, kind, tmp_path, demos=None, **params):
    """Build one node of the package with what it needs to start in a test."""
    if kind is ImitationNode:
        params.setdefault('demonstrations', [str(demos)])
    if kind is LearningNode:
        params.setdefault('weights_file', str(tmp_path / 'weights.yaml'))
    if kind is BagRecorder:
        params.setdefault('output', str(tmp_path / 'bag'))
    return ros.add(kind(context=ros.context, parameter_overrides=_overrides(params)))


def set_one(node, name, value):
    """Set one parameter; return the SetParametersResult."""
    return node.set_parameters([Parameter(name, value=value)])[0]


NODES = (SimNode, ImitationNode, AdaptationNode, FeedbackNode, LearningNode, BagRecorder)
#: Each node's own parameter file.
OWN_FILES = {'sim_node.yaml': 'SimNode', 'imitation_node.yaml': 'ImitationNode',
             'adaptation_node.yaml': 'AdaptationNode', 'feedback_node.yaml': 'FeedbackNode',
             'learning_node.yaml': 'LearningNode', 'bag_recorder.yaml': 'BagRecorder'}


# ------------------------------------------------------------------ every node, every YAML

def test_every_parameter_of_every_node_is_read_only_or_applied(ros, tmp_path, demos):
    for kind in NODES:
        node = build(ros, kind, tmp_path, demos)
        assert node.context is ros.context, kind.__name__  # no attribute shadows rclpy's
        assert parameters.unapplied(node) == [], kind.__name__
        for name in node.list_parameters([], 0).names:
            if name in parameters.BUILTIN:
                continue
            if node.describe_parameter(name).read_only:
                refused = set_one(node, name, node.get_parameter(name).value)
                assert not refused.successful, f'{kind.__name__}.{name} is read-only'


def test_every_shipped_yaml_key_is_declared_and_a_node_s_own_file_holds_its_defaults(
        ros, tmp_path, demos):
    declared = {}   # parameter name -> {node class name: declared default}
    for kind in NODES:
        node = build(ros, kind, tmp_path, demos)
        for name, value in declared_parameters(node).items():
            declared.setdefault(name, {})[kind.__name__] = value
    # build() gives these nodes a path of the test's own; the shipped defaults are ''
    declared['weights_file']['LearningNode'] = config_parameters('learning_node.yaml')[
        'weights_file']
    declared['output']['BagRecorder'] = config_parameters('bag_recorder.yaml')['output']
    declared['demonstrations']['ImitationNode'] = config_parameters('imitation_node.yaml')[
        'demonstrations']
    files = sorted((share_dir() / 'config').glob('*.yaml'))
    assert len(files) >= 7
    for path in files:
        keys = yaml.safe_load(path.read_text())['/**']['ros__parameters']
        missing = sorted(set(keys) - set(declared))
        assert not missing, f'{path.name}: keys no node declares: {missing}'
        if path.name in OWN_FILES:   # a node's own file holds its declared defaults
            own = OWN_FILES[path.name]
            for key, value in keys.items():
                assert value == declared[key][own], \
                    f'{path.name} {key}: {value!r}, declared {declared[key][own]!r}'
    robot = config_parameters('robot.yaml')
    for key in robot:
        assert 'SimNode' in declared[key], f'robot.yaml {key} is not a sim_node parameter'


def test_the_adaptation_time_limit_is_the_core_default_in_both_nodes_and_yamls(
        ros, tmp_path, demos):
    for kind, filename in ((AdaptationNode, 'adaptation_node.yaml'),
                           (LearningNode, 'learning_node.yaml')):
        node = build(ros, kind, tmp_path, demos)
        assert node.get_parameter('time_limit').value == AdaptationConfig.time_limit
        assert config_parameters(filename)['time_limit'] == AdaptationConfig.time_limit


def test_sim_node_starts_with_robot_yaml_and_finds_its_urdfs_in_the_share(ros_domain_id):
    robot = share_path('config', 'robot.yaml')
    with RosHarness(args=['--ros-args', '--params-file', str(robot)]) as harness:
        sim = harness.add(SimNode(context=harness.context))
        assert Path(sim.arm_urdf) == share_path('urdf', 'baxter_left_arm.urdf')
        assert Path(sim.table_urdf) == share_path('urdf', 'table.urdf')
        assert sim.get_parameter('table_urdf').value == 'table.urdf'


@pytest.mark.parametrize('params, words', [
    ({'table_urdf': 'nowhere.urdf'}, ['table_urdf', 'nowhere.urdf']),
    ({'arm_urdf': '/no/such/arm.urdf'}, ['arm_urdf', '/no/such/arm.urdf']),
    ({'arm_urdf': 'BROKEN'}, ['cannot load', 'URDF']),
])
def test_a_missing_or_broken_urdf_stops_sim_node_with_one_clear_line(
        ros_domain_id, tmp_path, params, words):
    if params.get('arm_urdf') == 'BROKEN':
        broken = tmp_path / 'broken.urdf'
        broken.write_text('<robot name="x"><link name=')
        params = {'arm_urdf': str(broken)}
    with node_process('sim_node', params=params) as node:
        assert node.wait(timeout=30.0) == 2
        log = node.log()
    assert 'Traceback' not in log, log
    lines = [line for line in log.splitlines() if 'cannot start' in line]
    assert len(lines) == 1, log
    for word in words:
        assert word in lines[0], log


# ------------------------------------------------------------------ per node

def test_sim_node_parameters(ros, tmp_path):
    sim = build(ros, SimNode, tmp_path)
    for name, value in (('gui', True), ('publish_rate', 50.0), ('arm_urdf', 'x.urdf')):
        assert not set_one(sim, name, value).successful, name           # read-only
    refused = set_one(sim, 'start_mode', 'bogus')
    assert not refused.successful and 'reject, move, teleport' in refused.reason
    assert sim.start_mode == 'reject'  # the default stays
    assert set_one(sim, 'start_mode', 'move').successful and sim.start_mode == 'move'
    refused = set_one(sim, 'snapshot_size', [8, 4800])
    assert not refused.successful and 'snapshot_size' in refused.reason
    assert not set_one(sim, 'start_positions', [0.0] * 6).successful
    assert not set_one(sim, 'snapshot_dir', str(share_path('urdf', 'table.urdf'))).successful
    assert not set_one(sim, 'goal_tolerance', -1.0).successful              # the range
    assert not set_one(sim, 'late_tolerance', -0.1).successful
    assert not set_one(sim, 'max_start_delay', 1e6).successful
    assert set_one(sim, 'late_tolerance', 1.0).successful and sim.late_tolerance == 1.0
    assert set_one(sim, 'max_start_delay', 5.0).successful and sim.max_start_delay == 5.0
    # good values are applied: the next snapshot goes to the new folder at the new size
    assert set_one(sim, 'snapshot_dir', str(tmp_path / 'shots')).successful
    assert set_one(sim, 'snapshot_size', [64, 48]).successful
    probe = ros.node('probe')
    response = ros.call(probe.create_client(Trigger, 'sim/snapshot'), Trigger.Request(),
                        timeout=20.0)
    assert response.success, response.message
    path = Path(response.message)
    assert path.parent == tmp_path / 'shots'
    data = path.read_bytes()
    assert (int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')) == (64, 48)
    # ... sim/reset goes to the new start_positions, start_mode takes the new mode
    new_start = [0.2, -0.5, 0.1, 0.8, 0.0, 1.2, 0.1]
    assert set_one(sim, 'start_positions', new_start).successful
    assert set_one(sim, 'start_mode', 'reject').successful and sim.start_mode == 'reject'
    ros.call(probe.create_client(Trigger, 'sim/reset'), Trigger.Request(), timeout=10.0)
    states = ros.collect(probe, JointState, 'joint_states', qos.JOINT_STATES)
    assert ros.spin_until(lambda: len(states) > 2, timeout=10.0)
    np.testing.assert_allclose(conversions.joint_state_positions(states.last, JOINTS),
                               new_start, atol=1e-3)


def _imitation_pair(stamp_sec=101, n=30):
    _, start, goal = scenario()
    y_d = start + (goal - start) * np.linspace(0.0, 1.0, n)[:, None]
    times = np.linspace(0.0, 10.0, n)
    stamp = Time(sec=stamp_sec)
    return (conversions.trajectory_msg(y_d, JOINTS, times=times, stamp=stamp),
            conversions.trajectory_msg(np.full_like(y_d, 0.02), JOINTS, times=times,
                                       stamp=stamp))


def test_adaptation_node_parameters(ros, tmp_path):
    node = build(ros, AdaptationNode, tmp_path, time_limit=60.0)
    assert not set_one(node, 'tool_offset', [0.0, 0.0, 0.1]).successful     # read-only
    refused = set_one(node, 'mode', 'fast')
    assert not refused.successful and 'mpc, whole' in refused.reason
    refused = set_one(node, 'context', '  ')
    assert not refused.successful and 'empty' in refused.reason
    assert not set_one(node, 'horizon', 0).successful                        # the range
    assert set_one(node, 'context', 'knife').successful
    assert set_one(node, 'mode', 'whole').successful
    probe = ros.node('probe')
    status = ros.collect(probe, String, 'adaptation/status', qos.LATCHED)
    pubs = [probe.create_publisher(JointTrajectory, f'imitation/{part}', qos.LATCHED)
            for part in ('trajectory', 'std')]
    for pub in pubs:
        assert ros.wait_for_subscribers(pub, timeout=10.0)
    for pub, msg in zip(pubs, _imitation_pair()):
        pub.publish(msg)
    assert ros.spin_until(lambda: len(status), timeout=60.0)
    assert statuses(status)[-1]['context'] == 'knife'                      # applied


def test_imitation_node_parameters(ros, tmp_path, demos):
    node = build(ros, ImitationNode, tmp_path, demos)
    for name, value in (('n_steps', 50), ('n_basis', 5), ('demonstrations', ['x'])):
        assert not set_one(node, name, value).successful, name               # read-only
    assert not set_one(node, 'condition_noise', 0.0).successful              # the range
    assert set_one(node, 'condition_noise', 1e-4).successful
    assert node._noise == pytest.approx(1e-4)                                # applied
    # duration: applied to the next request (test_imitation_node checks the trajectory)
    assert set_one(node, 'duration', 3.0).successful and node._duration == 3.0


def test_learning_node_parameters(ros, tmp_path):
    node = build(ros, LearningNode, tmp_path)
    for name, value in (('rule', 'paper'), ('weights_file', 'x.yaml'),
                        ('endpoint_tolerance', 0.1)):
        assert not set_one(node, name, value).successful, name               # read-only
    refused = set_one(node, 'context', '')
    assert not refused.successful and 'empty' in refused.reason
    assert set_one(node, 'context', 'knife').successful
    probe = ros.node('probe')
    adapted = probe.create_publisher(JointTrajectory, 'adaptation/trajectory', qos.LATCHED)
    assert ros.wait_for_subscribers(adapted, timeout=10.0)
    adapted.publish(_imitation_pair()[0])
    assert ros.spin_until(lambda: node._adapted is not None, timeout=10.0)
    assert node._adapted['scene'].manipulated == 'knife'                     # applied


def test_feedback_node_parameters(ros, tmp_path):
    node = build(ros, FeedbackNode, tmp_path)
    assert not set_one(node, 'n_steps', 1).successful                        # the range
    assert not set_one(node, 'n_steps', 'many').successful                   # the type
    assert set_one(node, 'n_steps', 20).successful
    probe = ros.node('probe')
    accepted = ros.collect(probe, JointTrajectory, 'feedback/accepted', qos.TRAJECTORY)
    feedback = probe.create_publisher(JointTrajectory, 'feedback/trajectory', qos.TRAJECTORY)
    assert ros.wait_for_subscribers(feedback, timeout=10.0)
    feedback.publish(_imitation_pair()[0])
    assert ros.spin_until(lambda: len(accepted), timeout=10.0)
    assert len(accepted.last.points) == 20                                   # applied


def test_bag_recorder_parameters_are_all_read_only(ros, tmp_path):
    node = build(ros, BagRecorder, tmp_path)
    for name, value in (('storage', 'sqlite3'), ('topics', ['x']), ('queue_depth', 5)):
        assert not set_one(node, name, value).successful, name
    assert parameters.unapplied(node) == []
