"""A Node base class whose publishers and subscriptions take their QoS from the topic contract.

Every topic of ``coadapt_ros.nodes.qos.TOPICS`` has one QoS profile; creating endpoints through
:meth:`ContractNode.publisher` and :meth:`ContractNode.subscription` keeps both sides of each
topic on it (a latched topic needs transient_local on both ends).
"""

from rclpy.node import Node

from coadapt_ros.nodes import qos


class ContractNode(Node):
    """rclpy Node with contract-QoS helpers for the relative topic names of the package."""

    def publisher(self, msg_type, topic):
        """Create a publisher on a contract topic with its contract QoS."""
        return self.create_publisher(msg_type, topic, qos.topic_qos(topic))

    def subscription(self, msg_type, topic, callback, **kwargs):
        """Create a subscription on a contract topic with its contract QoS."""
        return self.create_subscription(msg_type, topic, callback, qos.topic_qos(topic),
                                        **kwargs)
