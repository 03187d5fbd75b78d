"""runtime.run_node: the Jazzy main() pattern, including rclpy's shutdown race."""

import pytest
import rclpy
from rclpy.node import Node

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
