"""QoS profiles and the topic contract of the nodes.

QoS of the contract: trajectories and requests are reliable (volatile, depth 10); the latest
state of something (obstacles, context, weights, the latest imitation and adaptation) is reliable
+ transient_local with depth 1, so a late subscriber still gets it ("latched"). A latched topic
needs a transient_local subscriber to receive the stored sample: use :data:`LATCHED` on both
sides. The state inputs that come from outside the package (:data:`STATE_INPUTS`) are read
with a transient_local and a volatile subscription (``state_input.StateSubscription``), so
publishers with the default QoS (reliable, volatile) are heard as well.

Parameters are declared with :func:`coadapt_ros.nodes.parameters.declare`; every node's
``main()`` is :func:`coadapt_ros.nodes.runtime.run_node`.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _profile(depth, reliability=ReliabilityPolicy.RELIABLE,
             durability=DurabilityPolicy.VOLATILE):
    """Return a keep-last QoS profile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


#: Trajectories, requests, feedback: every message counts, none is replayed to late joiners.
TRAJECTORY = _profile(10)
#: The latest state of something (obstacles, context, weights, latest results): latched.
LATCHED = _profile(1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Status reports, contacts, errors.
STATUS = _profile(10)
#: joint_states at 100 Hz: reliable like joint_state_publisher, so reliable readers can match.
JOINT_STATES = _profile(10)
#: /clock, as rclcpp's ClockQoS (best effort, depth 1); rclpy's time source matches it.
CLOCK = _profile(1, reliability=ReliabilityPolicy.BEST_EFFORT)

_TRAJ = 'trajectory_msgs/msg/JointTrajectory'
_STRING = 'std_msgs/msg/String'

#: The topic contract: relative name -> (ROS type name, QoS profile).
TOPICS = {
    'joint_states': ('sensor_msgs/msg/JointState', JOINT_STATES),
    'arm/joint_trajectory': (_TRAJ, TRAJECTORY),
    'scene/obstacles': ('visualization_msgs/msg/MarkerArray', LATCHED),
    'task/context': (_STRING, LATCHED),
    'task/request': (_TRAJ, TRAJECTORY),
    'imitation/trajectory': (_TRAJ, LATCHED),
    'imitation/std': (_TRAJ, LATCHED),
    'imitation/status': (_STRING, LATCHED),  # latched: says whether the ProMP is ready
    'adaptation/trajectory': (_TRAJ, LATCHED),
    'adaptation/status': (_STRING, LATCHED),
    'feedback/trajectory': (_TRAJ, TRAJECTORY),
    'feedback/accepted': (_TRAJ, TRAJECTORY),
    'feedback/status': (_STRING, STATUS),
    'reward/weights': (_STRING, LATCHED),
    'learning/error': ('std_msgs/msg/Float64', STATUS),
    'learning/status': (_STRING, STATUS),
    'sim/contacts': (_STRING, STATUS),
    'sim/execution': (_STRING, STATUS),
    'sim/status': (_STRING, STATUS),
    'sim/set_joints': ('sensor_msgs/msg/JointState', TRAJECTORY),
}


#: State inputs published by perception or user code, often with the default QoS (reliable,
#: volatile): the nodes hear latched and volatile publishers of these alike.
STATE_INPUTS = ('scene/obstacles', 'task/context')


def describe(profile):
    """Return a QoS profile as text, e.g. ``'reliable, transient_local, depth 1'``."""
    return (f'{profile.reliability.name.lower()}, {profile.durability.name.lower()}, '
            f'depth {profile.depth}')


def topic_qos(topic):
    """Return the QoS profile of a contract topic (relative name, e.g. 'scene/obstacles')."""
    try:
        return TOPICS[topic.lstrip('/')][1]
    except KeyError:
        raise ValueError(f'{topic!r} is not a contract topic; known: {sorted(TOPICS)}') from None


def message_class(type_name):
    """Return the Python class of a ROS message type name like 'std_msgs/msg/String'."""
    parts = type_name.split('/')
    if len(parts) == 2:  # 'std_msgs/String' shorthand
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'bad message type name {type_name!r} (expected pkg/msg/Type)')
    package, kind, name = parts
    try:
        module = __import__(f'{package}.{kind}', fromlist=[name])
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise ValueError(f'message type {type_name!r} is not installed') from None
