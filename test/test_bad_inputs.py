"""Bad input a real user could send, node by node, beyond what the node tests already send.

The project's standard for each: the node does not crash, the arm does not move, the reason
names the problem (on the node's status topic, as that node reports), the next good input is
still answered and nothing learned is lost. In-process nodes on the private context (``ros``):
an exception escaping a callback would escape the test's spin and fail the test.
"""

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from coadapt_ros.nodes import conversions
from node_fixtures import JOINTS, statuses
import test_adaptation_node as adaptation
import test_learning_node as learning

pytestmark = pytest.mark.ros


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


# ------------------------------------------------------------------ learning_node

def test_a_bad_adapted_trajectory_is_named_when_feedback_comes(ros, tmp_path):
    """The reason named a NaN 'point 20 positions' as if it were the feedback's."""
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
