"""runtime.run_node: the Jazzy main() pattern, including rclpy's shutdown race."""

import os
import signal

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from coadapt_ros.nodes.runtime import run_node


def _node_raising(shutdown_first):
    """Return a node class whose first timer callback raises RuntimeError (the RCLError base).

    With ``shutdown_first`` the context is shut down before, as a SIGTERM does while the
    executor builds its wait set (ros2/rclpy#398).
    """
    class Raising(Node):
        def __init__(self):
            super().__init__('raising')
            self.create_timer(0.01, self.fire)

        def fire(self):
            if shutdown_first:
                rclpy.shutdown()
            raise RuntimeError('failed to initialize wait set: the given context is not valid')

    return Raising


def test_runtime_error_after_an_external_shutdown_is_a_normal_exit(ros_domain_id):
    assert run_node(_node_raising(shutdown_first=True), []) == 0
    assert not rclpy.ok()


def test_runtime_error_while_running_is_not_hidden(ros_domain_id):
    with pytest.raises(RuntimeError, match='wait set'):
        run_node(_node_raising(shutdown_first=False), [])
    assert not rclpy.ok()   # the context is shut down all the same


def test_a_node_runs_blas_on_one_thread(ros_domain_id):
    """run_node limits BLAS to one thread while the node lives, and restores it afterwards."""
    import threadpoolctl

    def blas_threads():
        return {pool['num_threads'] for pool in threadpoolctl.threadpool_info()
                if pool['user_api'] == 'blas'}

    seen = []

    class Recording(Node):
        def __init__(self):
            seen.append(blas_threads())
            raise ValueError('recorded')   # a bad start: run_node returns 2

    with threadpoolctl.threadpool_limits(limits=2, user_api='blas'):
        assert run_node(Recording, []) == 2
        assert blas_threads() == {2}
    assert seen == [{1}]


def test_an_integer_for_a_float_parameter_gets_a_hint(ros_domain_id, capsys):
    """-p duration:=5 is an integer to ROS 2: the one line says to write 5.0."""
    class Declaring(Node):
        def __init__(self):
            super().__init__('declaring')
            self.declare_parameter('duration', 10.0)

    assert run_node(Declaring, ['prog', '--ros-args', '-p', 'duration:=5']) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith('Declaring cannot start:') and "'duration'" in line
    assert 'e.g. 5.0' in line


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_report_on_signal_keeps_the_context_up_until_destroy_node(ros_domain_id, sig):
    """A signal ends the spin between callbacks; destroy_node can still publish."""
    seen = []

    class Reporting(Node):
        def __init__(self):
            super().__init__('reporting')
            self.publisher = self.create_publisher(String, 'last_words', 10)
            self.ticks = 0
            self.create_timer(0.01, self.tick)

        def tick(self):
            self.ticks += 1
            if self.ticks == 3:
                os.kill(os.getpid(), sig)   # handled at once, in this callback: no raise

        def destroy_node(self):
            seen.append((self.ticks, self.context.ok()))
            self.publisher.publish(String(data='bye'))   # raises if the context is down
            return super().destroy_node()

    before = signal.getsignal(sig)
    assert run_node(Reporting, [], report_on_signal=True) == 0
    assert seen and seen[0][1] and seen[0][0] >= 3
    assert not rclpy.ok() and signal.getsignal(sig) is before
