"""QoS profiles, the topic contract, parameter declaration and the Jazzy main() of every node.

QoS of the contract: trajectories and requests are reliable (volatile, depth 10); the latest
state of something (obstacles, context, weights, the latest imitation and adaptation) is reliable
+ transient_local with depth 1, so a late subscriber still gets it ("latched"). A latched topic
needs a transient_local subscriber to receive the stored sample: use :data:`LATCHED` on both
sides. The state inputs that come from outside the package (:data:`STATE_INPUTS`) are read
with a transient_local and a volatile subscription (``state_input.StateSubscription``), so
publishers with the default QoS (reliable, volatile) are heard as well.
"""

import sys

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from coadapt_ros.nodes import parameters

#: Trajectories, requests, feedback: every message counts, none is replayed to late joiners.
TRAJECTORY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: The latest state of something (obstacles, context, weights, latest results): latched.
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Status reports, contacts, errors.
STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
#: joint_states at 100 Hz: reliable like joint_state_publisher, so reliable readers can match.
JOINT_STATES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: /clock, as rclcpp's ClockQoS (best effort, depth 1); rclpy's time source matches it.
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                   reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.VOLATILE)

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


def _range_descriptor(descriptor, default, value_range):
    """Add an integer or floating-point range to ``descriptor`` (step 0: any value)."""
    low, high = value_range
    if isinstance(default, bool):
        raise ValueError('a bool parameter cannot have a range')
    if isinstance(default, int):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                 step=1)]
    else:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high), step=0.0)]


def declare(node, name, default, description, *, value_range=None, read_only=False,
            constraints='', array_type=None, check=None, on_change=None, at_use=False):
    """Declare a parameter with a descriptor and return its (possibly overridden) value.

    A parameter that is not read-only must say how a change takes effect: ``on_change`` or
    ``at_use`` (see :mod:`coadapt_ros.nodes.parameters`); ``check`` validates the start-up
    value and every change (a bad change is refused with the reason).

    Parameters
    ----------
    node : rclpy.node.Node
    name : str
    default : bool, int, float, str or list
        Default value; its type is the parameter's type (an int stays an int).
    description : str
        Shown by ``ros2 param describe``.
    value_range : (low, high), optional
        Inclusive range for int/float parameters, enforced by rclpy.
    read_only : bool
        Reject changes after start-up.
    constraints : str
        Free text describing further constraints.
    array_type : rclpy.parameter.Parameter.Type, optional
        Type of an array parameter whose default is an empty list (rclpy cannot infer it).
    check : callable, optional
        ``check(value)`` raises ValueError naming what is wrong with a value.
    on_change : callable, optional
        ``on_change(value)`` applies an accepted new value.
    at_use : bool
        The node reads the parameter with ``get_parameter`` at each use.

    Returns
    -------
    The parameter value.

    Raises
    ------
    ValueError
        If ``check`` rejects the start-up value.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if value_range is not None:
        _range_descriptor(descriptor, default, value_range)
    if isinstance(default, (list, tuple)) and not default:
        if array_type is None:
            raise ValueError(f'parameter {name!r}: give array_type for an empty-list default')
        parameter = node.declare_parameter(name, array_type, descriptor)
        value = [] if parameter.type_ == Parameter.Type.NOT_SET else list(parameter.value)
    else:
        parameter = node.declare_parameter(
            name, list(default) if isinstance(default, tuple) else default, descriptor)
        value = list(parameter.value) if isinstance(default, (list, tuple)) else parameter.value
    parameters.register(node, name, value, read_only=read_only, check=check,
                        on_change=on_change, at_use=at_use)
    return value


def run_node(node_cls, args=None, *, multithreaded=False):
    """Run a node class the Jazzy way; return the process exit status.

    ``rclpy.init(args)``, build the node, spin until Ctrl-C or an external shutdown (rclpy's
    SIGINT/SIGTERM handler), then ``destroy_node`` (nodes release files there) and
    ``try_shutdown``. A node that cannot start because of a bad parameter or file prints one
    clear line on stderr and the process exits with status 2.

    Parameters
    ----------
    node_cls : callable
        Builds the node: ``node_cls()``.
    args : list of str, optional
        Command-line arguments (``sys.argv`` when None).
    multithreaded : bool
        Spin a MultiThreadedExecutor (for nodes with blocking callbacks).

    Returns
    -------
    int
        0 on a normal shutdown, 2 if the node could not start.
    """
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = node_cls()
        if multithreaded:
            executor = MultiThreadedExecutor()
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # rclpy's known shutdown race (ros2/rclpy#398, ros2cli#854): a signal shuts the
        # context down while the executor builds its wait set, raising RCLError instead of
        # ExternalShutdownException. Only that case is a normal exit.
        if rclpy.ok():
            raise
    except (ParameterException, ValueError, OSError) as exc:
        if node is not None:  # a failure while running is a bug: keep the traceback
            raise
        name = getattr(node_cls, '__name__', str(node_cls))
        print(f'{name} cannot start: {exc}', file=sys.stderr, flush=True)
        status = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
