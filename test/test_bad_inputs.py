"""Bad input a real user could send, node by node, beyond what the node tests already send.

The project's standard for each: the node does not crash, the arm does not move, the reason
names the problem (on the node's status topic, as that node reports), the next good input is
still answered and nothing learned is lost. In-process nodes on the private context (``ros``):
an exception escaping a callback would escape the test's spin and fail the test.
"""

import pytest
from std_msgs.msg import String

from coadapt_ros.nodes import conversions
from node_fixtures import statuses
import test_adaptation_node as adaptation

pytestmark = pytest.mark.ros


# ------------------------------------------------------------------ conversions

@pytest.mark.parametrize('text', ['[' * 100_000, '{"a": ' * 50_000 + '1' + '}' * 50_000])
def test_json_nested_too_deeply_is_a_value_error(text):
    with pytest.raises(ValueError, match='nested too deeply'):
        conversions.json_from_msg(String(data=text))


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
