"""The Jazzy ``main()`` of every node: init, spin, clean shutdown, one line for a bad start."""

import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from coadapt_ros.util.blas import one_blas_thread

#: How often (s) the spin looks whether a signal asked it to stop.
STOP_POLL = 0.1


def run_node(node_cls, args=None, *, multithreaded=False):
    """Run a node class the Jazzy way; return the process exit status.

    ``rclpy.init(args)``, build the node, spin until SIGINT, SIGTERM or an external shutdown,
    then ``destroy_node`` (nodes release files and publish their last reports there) and
    ``try_shutdown``. A node that cannot start because of a bad parameter or file prints one
    clear line on stderr and the process exits with status 2. BLAS runs on one thread
    meanwhile (:mod:`coadapt_ros.util.blas`: the nodes share the robot's computer, and BLAS
    threads only stall on small matrices).

    Signals are handled here, not by rclpy: the first ends the spin between two callbacks,
    with the context still up for ``destroy_node``; a second raises KeyboardInterrupt at once.
    rclpy's own handler raises KeyboardInterrupt wherever the main thread is, and inside a
    message's conversion (``take_message``) that surfaces as a RuntimeError ("Unable to
    convert call argument") while the context is still up: an exit status of 1 on a plain
    Ctrl-C.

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
        stop = _SignalStop()
        try:
            return _run(node_cls, args, multithreaded, stop)
        finally:
            stop.restore()


class _SignalStop:
    """SIGINT and SIGTERM handlers that ask a spin to stop (:func:`run_node`)."""

    def __init__(self):
        self.requested = False
        self._previous = {number: signal.signal(number, self._handle)
                          for number in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, number, frame):
        """Ask the spin to stop; a second signal raises KeyboardInterrupt."""
        if self.requested:
            raise KeyboardInterrupt(signal.Signals(number).name)
        self.requested = True

    def restore(self):
        """Put the previous handlers back."""
        for number, handler in self._previous.items():
            signal.signal(number, handler)


def _run(node_cls, args, multithreaded, stop):
    """Run the node (:func:`run_node`, BLAS already on one thread, ``stop`` a _SignalStop)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        node = node_cls()
        executor = MultiThreadedExecutor() if multithreaded else SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.requested and executor.context.ok():
            executor.spin_once(timeout_sec=STOP_POLL)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # rclpy's known shutdown race (ros2/rclpy#398, ros2cli#854): an external shutdown
        # takes the context down while the executor builds its wait set, raising RCLError
        # instead of ExternalShutdownException. Only that case is a normal exit.
        if rclpy.ok():
            raise
    except (ParameterException, ValueError, OSError) as exc:
        if node is not None:  # a failure while running is a bug: keep the traceback
            raise
        name = getattr(node_cls, '__name__', str(node_cls))
        print(f'{name} cannot start: {exc}{_hint(exc)}', file=sys.stderr, flush=True)
        status = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _hint(error):
    """Return a hint for a start-up error a user often makes, or ''."""
    text = str(error)
    if "of type 'INTEGER', expecting type 'DOUBLE'" in text:
        # ROS 2 parameters are typed: -p duration:=5 is an integer, 5.0 a double
        return ' (a floating-point parameter: write the value with a decimal point, e.g. 5.0)'
    return ''
