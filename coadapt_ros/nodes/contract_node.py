"""A Node base class whose publishers and subscriptions take their QoS from the topic contract.

Every topic of ``coadapt_ros.nodes.qos.TOPICS`` has one QoS profile; creating endpoints through
:meth:`ContractNode.publisher` and :meth:`ContractNode.subscription` keeps both sides of each
topic on it (a latched topic needs transient_local on both ends).

The state inputs that come from outside the package (:data:`coadapt_ros.nodes.qos.STATE_INPUTS`:
``scene/obstacles``, ``task/context``) are read with a
:class:`~coadapt_ros.nodes.state_input.StateSubscription`, which hears latched and default-QoS
(volatile) publishers alike. Every subscription reports a publisher it cannot match through
:meth:`ContractNode.on_input_problem`, which nodes override to say it on their status topic.
"""

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from coadapt_ros.nodes import qos
from coadapt_ros.nodes.diagnostics import Health
from coadapt_ros.nodes.state_input import policy_name, StateSubscription


class ContractNode(Node):
    """rclpy Node with contract-QoS helpers for the relative topic names of the package.

    It also owns the node's :class:`~coadapt_ros.nodes.diagnostics.Health` on /diagnostics
    (``self.health``).
    """

    def __init__(self, node_name, **kwargs):
        super().__init__(node_name, **kwargs)
        self.health = Health(self)

    def publisher(self, msg_type, topic):
        """Create a publisher on a contract topic with its contract QoS."""
        return self.create_publisher(msg_type, topic, qos.topic_qos(topic))

    def subscription(self, msg_type, topic, callback, **kwargs):
        """Create a subscription on a contract topic with its contract QoS.

        A state input (:data:`qos.STATE_INPUTS`) gets a :class:`StateSubscription` (returned);
        any other topic one subscription whose incompatible-QoS events are reported.
        """
        if topic.lstrip('/') in qos.STATE_INPUTS:
            state = StateSubscription(self, msg_type, topic, callback,
                                      on_problem=self._input_problem, **kwargs)
            self.state_inputs[topic] = state
            return state
        events = SubscriptionEventCallbacks(
            incompatible_qos=lambda event, t=topic: self._incompatible(t, event))
        return self.create_subscription(msg_type, topic, callback, qos.topic_qos(topic),
                                        event_callbacks=events, **kwargs)

    @property
    def state_inputs(self):
        """Return the StateSubscriptions of this node by topic (a dict, filled on use)."""
        if not hasattr(self, '_state_inputs'):
            self._state_inputs = {}
        return self._state_inputs

    def input_problem(self, *topics):
        """Return why one of the state inputs ``topics`` (default: all) is unknown, or None.

        A node refuses to plan on such inputs rather than take an unheard scene for an empty
        one (see :meth:`StateSubscription.problem`).
        """
        names = topics or tuple(self.state_inputs)
        reasons = [self.state_inputs[t].problem() for t in names if t in self.state_inputs]
        reasons = [r for r in reasons if r]
        return '; '.join(reasons) if reasons else None

    def _incompatible(self, topic, event):
        reason = (f'{topic}: a publisher offers a QoS this node cannot match (policy '
                  f'{policy_name(event.last_policy_kind)}); its messages are not received. '
                  f'The contract QoS of {topic} is '
                  f'{qos.describe(qos.topic_qos(topic))}.')
        self.get_logger().error(reason)
        self._input_problem(reason)

    def _input_problem(self, reason):
        self.health.error(reason)
        self.on_input_problem(reason)

    def on_input_problem(self, reason):
        """Say that an input cannot be received; nodes override this to report it.

        Called on the executor thread when a publisher that cannot be matched appears.
        """
