"""Subscriptions to "latest state" inputs that hear latched and default-QoS publishers alike.

The state of the world (``scene/obstacles``, ``task/context``) comes from other people's code:
some publish it latched (reliable + transient_local), as this package's contract says, but most
perception and user code publishes with the default QoS (reliable + volatile). A
transient_local subscription does not match a volatile publisher (rclpy only warns), and a
volatile subscription matches both but never receives the latched history. So a
:class:`StateSubscription` is two subscriptions on one topic:

- reliable + volatile, depth 10: matches every reliable publisher, volatile or latched;
- reliable + transient_local, depth 10, created once a latched publisher appears in the graph
  (so default-QoS publishers alone never meet an incompatible subscription and never warn):
  matches latched publishers and receives their history (the scene published before this
  node started).

A message of a latched publisher reaches both; it is handed to the callback once (the second
copy has the same source timestamp and publication sequence number). Each subscription keeps
its publishers' order, so the first copies arrive in publication order.

It never lets a node plan as if the scene were empty while the scene is unknown:
:meth:`StateSubscription.problem` names what is wrong, and the node refuses to use the input:

- a publisher that cannot be matched (best effort, or another incompatible policy): the
  volatile subscription reports it through rclpy's ``incompatible_qos`` event, and the graph
  is checked with ``rclpy.qos.qos_check_compatible``;
- a volatile publisher from which nothing has been received yet: what it sent before this
  node subscribed is lost (volatile means no history), so the state is unknown until it
  publishes again.
"""

from collections import deque
import threading

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSPolicyKind
from rclpy.qos import qos_check_compatible, QoSProfile, ReliabilityPolicy

#: Depth of both subscriptions: incremental MarkerArrays of a latched publisher with more
#: history are replayed in order; a burst of default-QoS updates is not dropped.
DEPTH = 10
#: How many (source timestamp, sequence number) keys are remembered to drop second copies.
SEEN_KEPT = 64

LATCHED_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
VOLATILE_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

#: What :meth:`StateSubscription.problem` says the moment it finds a new latched publisher.
HISTORY_COMING = 'a latched publisher appeared; its history is on its way'


def policy_name(kind):
    """Return the name of an rclpy QoSPolicyKind value, e.g. ``'RELIABILITY'``."""
    try:
        return QoSPolicyKind(int(kind)).name
    except ValueError:
        return str(kind)


def profile_text(profile):
    """Return ``'best_effort, volatile'`` for a QoS profile (what a log line should show)."""
    return f'{profile.reliability.name.lower()}, {profile.durability.name.lower()}'


def incompatible_publishers(node, topic, reader=VOLATILE_READER):
    """Return the QoS texts of the publishers of ``topic`` that ``reader`` cannot match.

    Parameters
    ----------
    node : rclpy.node.Node
    topic : str
        Topic name (relative names resolve in the node's namespace).
    reader : rclpy.qos.QoSProfile
        The subscription profile to check against.

    Returns
    -------
    list of str
        One ``'best_effort, volatile (RELIABILITY)'`` text per publisher that cannot match.
    """
    found = []
    for info in node.get_publishers_info_by_topic(node.resolve_topic_name(topic)):
        compatibility, reason = qos_check_compatible(info.qos_profile, reader)
        if compatibility == QoSCompatibility.ERROR:
            found.append(f'{profile_text(info.qos_profile)} ({reason.strip()})')
    return found


class StateSubscription:
    """Two subscriptions (transient_local and volatile) on one state topic, one callback.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type : type
        Message class.
    topic : str
        Topic name (relative names resolve in the node's namespace).
    callback : callable
        ``callback(msg)``, called once per message whichever subscription took it first.
    on_problem : callable, optional
        ``on_problem(reason)``, called (on the executor thread) when a publisher that cannot
        be matched appears; the node should report it as an error on its status topic.
    **kwargs
        Passed to ``create_subscription`` (e.g. ``callback_group``).
    """

    def __init__(self, node, msg_type, topic, callback, on_problem=None, **kwargs):
        self.node = node
        self.topic = topic
        self.received = 0
        self.incompatible_events = 0
        self._callback = callback
        self._on_problem = on_problem
        self._seen = deque(maxlen=SEEN_KEPT)
        self._lock = threading.Lock()
        self._make = lambda qos, events: node.create_subscription(
            msg_type, topic, self._take, qos, event_callbacks=events, **kwargs)
        self.subscriptions = [self._make(VOLATILE_READER, SubscriptionEventCallbacks(
            incompatible_qos=self._incompatible, matched=lambda event: self._maybe_latch()))]
        self.latched = None
        # the transient_local reader exists only once a latched publisher does, so a node that
        # only ever meets default-QoS publishers does not make them warn about an
        # incompatible (transient_local) subscription; the matched event of the volatile
        # reader creates it (problem() looks again, as a fallback)
        self._maybe_latch()

    def _maybe_latch(self):
        """Create the transient_local reader once a latched publisher shows up.

        Returns True when it was created by this call (its history is still on its way).
        """
        with self._lock:
            if self.latched is not None:
                return False
            resolved = self.node.resolve_topic_name(self.topic)
            if not any(info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                       for info in self.node.get_publishers_info_by_topic(resolved)):
                return False
            self.latched = self._make(LATCHED_READER, SubscriptionEventCallbacks(
                incompatible_qos=self._latched_incompatible))
            self.subscriptions.append(self.latched)
        self.node.get_logger().debug(f'{self.topic}: a latched publisher: reading its history')
        return True

    def _take(self, msg, info):
        """Hand ``msg`` to the callback unless it is the second copy of one already taken."""
        key = (info.get('source_timestamp'), info.get('publication_sequence_number'))
        with self._lock:
            if key[0] and key[1] is not None:
                if key in self._seen:
                    return
                self._seen.append(key)
            self.received += 1
        self._callback(msg)

    def _latched_incompatible(self, event):
        """Log (debug) a volatile publisher the transient_local reader cannot match: expected."""
        self.node.get_logger().debug(
            f'{self.topic}: the transient_local reader does not match a publisher '
            f'({policy_name(event.last_policy_kind)}); the volatile reader takes it')

    def _incompatible(self, event):
        """Report a publisher that not even the volatile reader matches."""
        self.incompatible_events += 1
        reason = (f'{self.topic}: a publisher offers a QoS this node cannot match (policy '
                  f'{policy_name(event.last_policy_kind)}); its messages are not received. '
                  'Publish it reliable (volatile or transient_local).')
        self.node.get_logger().error(reason)
        if self._on_problem is not None:
            self._on_problem(reason)

    def problem(self):
        """Return why this input cannot be trusted now, or None when it can.

        Looks at the ROS graph: a publisher that cannot be matched, or a volatile publisher
        while nothing has been received on the topic (its earlier messages are lost).
        """
        if self._maybe_latch():  # only now: the matched event did not come (yet)
            return f'{self.topic}: {HISTORY_COMING}'
        bad = incompatible_publishers(self.node, self.topic)
        if bad:
            return (f'{self.topic}: {len(bad)} publisher(s) with a QoS this node cannot match: '
                    f'{"; ".join(bad)}. Publish it reliable (volatile or transient_local).')
        if self.received == 0:
            resolved = self.node.resolve_topic_name(self.topic)
            volatile = [info for info in self.node.get_publishers_info_by_topic(resolved)
                        if info.qos_profile.durability == DurabilityPolicy.VOLATILE]
            if volatile:
                return (f'{self.topic}: {len(volatile)} volatile publisher(s) but no message '
                        'received yet (what a volatile publisher sent before this node '
                        'subscribed is lost): publish it again, or latch it (transient_local)')
        return None

    def destroy(self):
        """Destroy the subscriptions."""
        for subscription in self.subscriptions:
            self.node.destroy_subscription(subscription)
        self.subscriptions = []
