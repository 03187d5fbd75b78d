"""The Jazzy ``main()`` of every node: init, spin, clean shutdown, one line for a bad start."""

import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

from coadapt_ros.blas import one_blas_thread


def run_node(node_cls, args=None, *, multithreaded=False):
    """Run a node class the Jazzy way; return the process exit status.

    ``rclpy.init(args)``, build the node, spin until Ctrl-C or an external shutdown (rclpy's
    SIGINT/SIGTERM handler), then ``destroy_node`` (nodes release files there) and
    ``try_shutdown``. A node that cannot start because of a bad parameter or file prints one
    clear line on stderr and the process exits with status 2. BLAS runs on one thread
    meanwhile (:mod:`coadapt_ros.blas`: the nodes share the robot's computer, and BLAS
    threads only stall on small matrices).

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
    with one_blas_thread():
        return _run(node_cls, args, multithreaded)


def _run(node_cls, args, multithreaded):
    """Run the node (:func:`run_node`, BLAS already on one thread)."""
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
