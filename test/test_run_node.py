"""runtime.run_node: the Jazzy main() pattern, its signal handling and rclpy's shutdown race."""

import os
import signal
import sys
import threading
import time

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from coadapt_ros.nodes.runtime import run_node
from ros_utils import node_process, RosHarness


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
def test_a_signal_keeps_the_context_up_until_destroy_node(ros_domain_id, sig):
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
    assert run_node(Reporting, []) == 0
    assert seen and seen[0][1] and seen[0][0] >= 3
    assert not rclpy.ok() and signal.getsignal(sig) is before


FLOODED_NODE = '''import sys
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory
from coadapt_ros.nodes.runtime import run_node


class Flooded(Node):
    def __init__(self):
        super().__init__('flooded')
        self.create_subscription(JointTrajectory, 'flood', lambda msg: None, 100)
        print('ready', flush=True)


sys.exit(run_node(Flooded, None))
'''


def test_ctrl_c_while_messages_are_taken_exits_0(ros_domain_id, tmp_path):
    """A SIGINT amid large messages ends the node cleanly (never inside their conversion)."""
    script = tmp_path / 'flooded_node.py'
    script.write_text(f'#!{sys.executable}\n' + FLOODED_NODE)
    script.chmod(0o755)
    points = [JointTrajectoryPoint(positions=[0.0] * 7) for _ in range(200)]
    message = JointTrajectory(joint_names=['j'] * 7, points=points)
    with RosHarness() as harness:
        publisher = harness.node('flooder').create_publisher(JointTrajectory, 'flood', 100)
        flooding = threading.Event()

        def flood():
            while flooding.is_set():
                publisher.publish(message)
        for round_ in range(6):
            with node_process(str(script)) as node:
                assert node.wait_for_log('ready', timeout=30.0), node.log()
                assert harness.wait_for_subscribers(publisher, timeout=20.0), node.log()
                flooding.set()
                flooder = threading.Thread(target=flood)
                flooder.start()
                time.sleep(0.05 * round_)   # the signal lands at a different moment each time
                try:
                    assert node.stop() == 0, node.log()
                finally:
                    flooding.clear()
                    flooder.join()
