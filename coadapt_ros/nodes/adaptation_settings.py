"""Adaptation parameters shared by adaptation_node and learning_node.

learning_node's checked update re-adapts every trial, so it must plan exactly as
adaptation_node does: the same parameter names, defaults and ranges, declared here once. Each
is read where it is used, so a change applies from the next adaptation.
"""

from coadapt_ros.adaptation import AdaptationConfig, MODES
from coadapt_ros.nodes import parameters

#: Least seconds shutdown waits for a worker thread's running adaptation (see stop_timeout).
STOP_TIMEOUT = 30.0


def declare_adaptation_parameters(node):
    """Declare ``time_limit``, ``horizon``, ``velocity_scale`` and ``mode`` on ``node``."""
    declare = parameters.declare
    declare(node, 'time_limit', AdaptationConfig.time_limit,
            'wall-clock budget of one adaptation (s); over it the result is a failure and '
            'nothing is published', value_range=(1e-4, 600.0), at_use=True)
    declare(node, 'horizon', 11, 'MPC prediction horizon T_p (samples)',
            value_range=(1, 1000), at_use=True)
    declare(node, 'velocity_scale', 1.0,
            'share of the URDF velocity limits the adapted trajectory may use (headroom '
            "for the controller's tracking)", value_range=(0.05, 1.0), at_use=True)
    declare(node, 'mode', 'mpc', 'adaptation mode: "mpc" (receding horizon) or '
            '"whole" (one SQP over the whole trajectory)',
            constraints='one of: ' + ', '.join(MODES), check=parameters.one_of(MODES),
            at_use=True)


def adaptation_config(node, duration):
    """Return the :class:`AdaptationConfig` of ``node``'s current parameters.

    Parameters
    ----------
    node : rclpy.node.Node
        A node on which :func:`declare_adaptation_parameters` was called.
    duration : float
        Duration (s) of the trajectory to adapt; 0 turns the velocity limits off.
    """
    duration = float(duration)
    return AdaptationConfig(time_limit=node.get_parameter('time_limit').value,
                            horizon=node.get_parameter('horizon').value,
                            mode=node.get_parameter('mode').value,
                            velocity_scale=node.get_parameter('velocity_scale').value,
                            velocity_limits=duration > 0.0,
                            duration=duration if duration > 0.0 else 1.0)


def join_timeout(time_limit):
    """Return how long (s) shutdown waits for a worker adapting within ``time_limit`` s.

    ``max(STOP_TIMEOUT, 2 x time_limit)``: an adaptation ends within its ``time_limit``; a
    thread still in OSQP when Python exits aborts the process ('terminate called without an
    active exception', status -6).
    """
    return max(STOP_TIMEOUT, 2.0 * float(time_limit))


def stop_timeout(node):
    """Return how long (s) shutdown waits for ``node``'s worker (:func:`join_timeout`)."""
    return join_timeout(node.get_parameter('time_limit').value)
