"""Launch-free helpers for ROS 2 tests: in-process executors and node subprocesses.

In-process (see rclpy's own tests)::

    from ros_utils import ros_fixture     # noqa: F401 - provides the fixture ``ros``

    def test_x(ros):                      # needs conftest's ros_domain_id
        node = ros.node('probe')          # a plain rclpy Node on the private context
        got = ros.collect(node, String, 'chatter', LATCHED)
        ros.add(SimNode(context=ros.context))
        assert ros.spin_until(lambda: got.messages, timeout=5.0)

Every wait is on a condition or an event, never on the clock alone: a message or status that
arrives, a subscription count, a service that becomes ready, or the two events that order
messages between nodes:

- :meth:`RosHarness.wait_delivered`: every reader matched to a publisher has acknowledged
  what it sent (reliable QoS), so the message is in the node's queue before the test sends the
  next one;
- :meth:`RosHarness.drain`: an in-process node has taken every message already in its queues
  (its callbacks ran), e.g. the scene before the request, or nothing left in flight before a
  test asserts that something did *not* arrive (:meth:`RosHarness.settle`).

Subprocesses (the console-script entry points of the venv)::

    with node_process('sim_node', params={'gui': False}) as sim:
        ...                               # stopped with SIGINT on exit, log in sim.log()

Every wait takes a timeout; nothing here blocks forever. The tests importing this module must
request the ``ros_domain_id`` fixture (conftest) so DDS stays on loopback and on a private domain.
"""

import os
from pathlib import Path
import time

from coadapt_ros.clients.launch import NodeProcess, ros_environment
from coadapt_ros.clients.scripted_user import Inbox
import pytest
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.subscription import Subscription

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------
# In-process
# --------------------------------------------------------------------------------------------

class RosHarness:
    """A private rclpy context with one executor that spins nodes under the test's control.

    Parameters
    ----------
    multithreaded : bool
        Use a MultiThreadedExecutor instead of a SingleThreadedExecutor.
    args : list of str, optional
        Arguments for ``rclpy.init`` (e.g. ``['--ros-args', '-p', 'x:=1']``).
    """

    def __init__(self, multithreaded=False, args=None):
        self.context = Context()
        rclpy.init(context=self.context, args=args)
        if multithreaded:
            self.executor = MultiThreadedExecutor(context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes = []

    def add(self, node):
        """Add a node (built with ``context=harness.context``) to the executor; return it."""
        self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def node(self, name, **kwargs):
        """Create, add and return a plain Node on the private context."""
        return self.add(Node(name, context=self.context, **kwargs))

    def collect(self, node, msg_type, topic, qos, raw=False):
        """Subscribe ``node`` to ``topic``; return the :class:`Inbox` it fills."""
        collected = Inbox()
        collected.node = node
        collected.subscription = node.create_subscription(msg_type, topic, collected, qos,
                                                          raw=raw)
        return collected

    def spin_for(self, seconds):
        """Spin the executor for ``seconds``.

        Only the pause between the tries of a loop that checks a condition; never a way to
        order messages (see :meth:`wait_delivered` and :meth:`drain`).
        """
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0)))

    def spin_until(self, predicate, timeout=5.0):
        """Spin until ``predicate()`` is true; return whether it became true in time."""
        deadline = time.monotonic() + timeout
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return bool(predicate())
            self.executor.spin_once(timeout_sec=min(0.05, remaining))
        return True

    def spin_until_future(self, future, timeout=5.0):
        """Spin until ``future`` is done; return its result (raise TimeoutError otherwise)."""
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            raise TimeoutError(f'future not done after {timeout} s')
        return future.result()

    def call(self, client, request, timeout=5.0):
        """Call a service once it is available; return the response."""
        if not self.spin_until(client.service_is_ready, timeout):
            raise TimeoutError(f'service {client.srv_name} not available after {timeout} s')
        return self.spin_until_future(client.call_async(request), timeout)

    def wait_for_subscribers(self, publisher, count=1, timeout=5.0):
        """Spin until ``publisher`` has ``count`` matched subscriptions; return success."""
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def wait_for_publishers(self, subscription_node, topic, count=1, timeout=5.0):
        """Spin until ``topic`` has ``count`` publishers (as seen by the node); return success."""
        return self.spin_until(
            lambda: subscription_node.count_publishers(topic) >= count, timeout)

    def wait_delivered(self, *publishers, timeout=10.0):
        """Wait until every matched reader has acknowledged all that ``publishers`` sent.

        Then each message is in its readers' queues: a node takes it before anything the test
        publishes afterwards on a subscription it created later (rclpy takes the ready
        subscriptions of a node in creation order), and :meth:`drain` can take it at once.
        Readers must be matched first (e.g. :meth:`wait_for_subscribers`): unmatched ones are
        not waited for. Best-effort publishers return at once.

        A latched (transient_local) publisher that has a volatile reader in this process is
        not waited for: Fast DDS never acknowledges in-process to such a reader once the
        publisher kept a message from before the reader matched. In-process readers have the
        message when ``publish`` returns anyway; :meth:`drain` takes it.

        Raises
        ------
        TimeoutError
            If a reader has not acknowledged within ``timeout`` s.
        """
        for publisher in publishers:
            if self._volatile_reader_here(publisher):
                continue
            if not publisher.wait_for_all_acked(Duration(seconds=timeout)):
                raise TimeoutError(f'{publisher.topic_name}: not acknowledged by every reader '
                                   f'after {timeout} s')

    def _volatile_reader_here(self, publisher):
        """Return whether a latched ``publisher`` has a volatile reader on a node of ours."""
        if publisher.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL or not self._nodes:
            return False
        ours = {(node.get_name(), node.get_namespace()) for node in self._nodes}
        infos = self._nodes[0].get_subscriptions_info_by_topic(publisher.topic_name)
        return any(info.qos_profile.durability == DurabilityPolicy.VOLATILE
                   and (info.node_name, info.node_namespace) in ours for info in infos)

    def drain(self, node, timeout=10.0):
        """Spin until ``node`` has taken every message already waiting in its subscriptions.

        A message delivered before the call (see :meth:`wait_delivered`) has been handed to
        ``node``'s callback when this returns. How: a guard condition of ``node`` is triggered
        and waited for, in rounds, until a round in which no subscription of ``node`` took a
        message; the executor takes a node's ready subscriptions before its guard conditions,
        so such a round means nothing was waiting. Only for the single-threaded harness.

        Raises
        ------
        TimeoutError
            If the rounds do not end within ``timeout`` s.
        """
        if not isinstance(self.executor, SingleThreadedExecutor):
            raise ValueError('drain needs the single-threaded executor (callbacks in order)')
        taken, fired = [0], [0]
        originals = {sub: sub.callback for sub in node.subscriptions}
        for sub, callback in originals.items():
            sub.callback = _counting(callback, taken, sub._callback_type)
        guard = node.create_guard_condition(lambda: fired.__setitem__(0, fired[0] + 1))
        deadline = time.monotonic() + timeout
        try:
            while True:
                before, rounds = taken[0], fired[0]
                guard.trigger()
                if not self.spin_until(lambda: fired[0] > rounds,
                                       max(deadline - time.monotonic(), 0.0)):
                    raise TimeoutError(f'{node.get_name()} still taking messages after '
                                       f'{timeout} s')
                if taken[0] == before:
                    return
        finally:
            node.destroy_guard_condition(guard)
            for sub, callback in originals.items():
                sub.callback = callback

    def settle(self, sender, receiver, timeout=10.0):
        """Make sure ``receiver`` has taken all that ``sender`` published to it so far.

        ``sender`` is an in-process node (its publishers are waited on, see
        :meth:`wait_delivered`), ``receiver`` a node of this harness (drained, see
        :meth:`drain`). Afterwards a message that has not arrived was never sent: the way to
        assert that something did *not* happen without waiting for a while.
        """
        topics = {sub.topic_name for sub in receiver.subscriptions}
        self.wait_delivered(*(pub for pub in sender.publishers if pub.topic_name in topics),
                            timeout=timeout)
        self.drain(receiver, timeout)

    def deliver(self, publisher, msg, *nodes, subscribers=1, timeout=10.0):
        """Publish ``msg`` once ``publisher`` has readers; return once it is delivered.

        Delivered means acknowledged by every matched reader (:meth:`wait_delivered`) and
        taken by each in-process node of ``nodes`` (:meth:`drain`; None entries are skipped,
        for nodes that run as subprocesses).
        """
        if not self.wait_for_subscribers(publisher, subscribers, timeout):
            raise TimeoutError(f'{publisher.topic_name}: fewer than {subscribers} subscriber(s) '
                               f'after {timeout} s')
        publisher.publish(msg)
        self.wait_delivered(publisher, timeout=timeout)
        for node in nodes:
            if node is not None:
                self.drain(node, timeout)

    def close(self):
        """Destroy every node, shut the executor and the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        for node in reversed(self._nodes):
            node.destroy_node()
        self._nodes.clear()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        """Return the harness."""
        return self

    def __exit__(self, *exc):
        """Close the harness."""
        self.close()


def _counting(callback, counter, callback_type):
    """Return ``callback`` wrapped to add 1 to ``counter[0]`` per message (same arguments)."""
    if callback_type is Subscription.CallbackType.WithMessageInfo:
        def counted(msg, info):
            counter[0] += 1
            return callback(msg, info)
    else:
        def counted(msg):
            counter[0] += 1
            return callback(msg)
    return counted


@pytest.fixture(name='ros')
def ros_fixture(ros_domain_id):
    """Give the test a :class:`RosHarness` (fixture ``ros``) on its own ROS domain.

    Import ``ros_fixture`` into the test module (``# noqa: F401``) and request ``ros``.
    """
    harness = RosHarness()
    yield harness
    harness.close()


# --------------------------------------------------------------------------------------------
# Subprocesses
# --------------------------------------------------------------------------------------------

#: The Fast DDS profile conftest gives the test process (its writers' heartbeats).
TEST_PROFILE = Path(__file__).with_name('fastdds_test_writers.xml')


def node_env():
    """Return the environment for a node or demo process: the test's, less its DDS profile.

    The profile only speeds up the acknowledgements the test process waits for; the nodes
    under test run on Fast DDS's defaults, as on a user's machine (a profile the user set
    themselves is passed on).
    """
    env = dict(os.environ)
    profile = env.get('FASTRTPS_DEFAULT_PROFILES_FILE')
    if profile and Path(profile).resolve() == TEST_PROFILE.resolve():
        del env['FASTRTPS_DEFAULT_PROFILES_FILE']
    return env


def node_process(name, env=None, **options):
    """Return a :class:`~coadapt_ros.clients.launch.NodeProcess` for a node under test.

    Its environment is the test's less the test process's DDS profile (:func:`node_env`),
    plus ``env``; ``options`` are NodeProcess's.
    """
    return NodeProcess(name, env={**ros_environment(node_env()), **(env or {})}, **options)
