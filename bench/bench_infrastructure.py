"""Benchmark: message conversions, the PyBullet simulator and bag_recorder throughput.

Run: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=57 .venv/bin/python
bench/bench_infrastructure.py``. Prints markdown tables.
"""

import argparse
import os
from pathlib import Path
import tempfile
import time

from _timing import best_of
from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions as cv
from coadapt_ros.nodes.bag_recorder import BagRecorder
from coadapt_ros.nodes.pybullet_sim import ArmSimulator
from coadapt_ros.util.resources import share_path
from coadapt_ros.scene import Obstacle
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from trajectory_msgs.msg import JointTrajectory

NAMES = list(BAXTER_LEFT_JOINTS)


def conversions_table():
    """Print the cost of the trajectory and marker conversions."""
    positions = np.random.default_rng(0).uniform(-1, 1, (100, 7))
    msg = cv.trajectory_msg(positions, NAMES, 10.0)
    markers = cv.obstacle_markers([Obstacle(center=[0.7, 0.1 * k, 0.0], radius=0.05,
                                            kind='bowl') for k in range(5)])
    rows = [('trajectory_msg (100 x 7)', lambda: cv.trajectory_msg(positions, NAMES, 10.0)),
            ('trajectory_from_msg (100 x 7)', lambda: cv.trajectory_from_msg(msg, NAMES)),
            ('ObstacleTracker.apply (DELETEALL + 5)', lambda: cv.ObstacleTracker().apply(
                markers))]
    print('| conversion | median (ms) | best (ms) |')
    print('|---|---|---|')
    for name, fn in rows:
        median, best = best_of(fn, 200)
        print(f'| {name} | {median * 1e3:.3f} | {best * 1e3:.3f} |')


def simulator_table():
    """Print physics step, contact query and TinyRenderer costs."""
    sim = ArmSimulator(share_path('urdf', 'baxter_left_arm.urdf'),
                       share_path('urdf', 'table.urdf'), NAMES)
    sim.set_obstacles({('bowl', k): Obstacle(center=[0.7, 0.1 * k, 0.0], radius=0.05,
                                             kind='bowl') for k in range(5)})
    rows = [('stepSimulation (1/400 s)', lambda: sim.step(1), 500),
            ('control tick at rtf 1 (4 steps + command + state)', lambda: (
                sim.command(sim.positions(), np.zeros(7)), sim.step(4), sim.velocities()), 300),
            ('contacts (table + 5 spheres)', lambda: sim.contacts(), 300),
            ('render 640 x 480 TinyRenderer', lambda: sim.render(640, 480), 10)]
    print('\n| simulator call | median (ms) | best (ms) |')
    print('|---|---|---|')
    for name, fn, repeats in rows:
        median, best = best_of(fn, repeats)
        print(f'| {name} | {median * 1e3:.3f} | {best * 1e3:.3f} |')
    sim.close()


def recorder_table(count=5000):
    """Print how fast bag_recorder (in-process) records JointTrajectory messages."""
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    folder = Path(tempfile.mkdtemp())
    print('\n| bag_recorder storage | messages | recorded | msgs/s (publish+record) |')
    print('|---|---|---|---|')
    for storage in ('mcap', 'sqlite3'):
        recorder = BagRecorder(context=context, parameter_overrides=[
            Parameter('output', value=str(folder / storage)),
            Parameter('storage', value=storage),
            Parameter('topics', value=['feedback/trajectory']),
            Parameter('queue_depth', value=count)])
        publisher_node = rclpy.create_node('bench_pub', context=context)
        publisher = publisher_node.create_publisher(
            JointTrajectory, 'feedback/trajectory',
            QoSProfile(depth=count, reliability=ReliabilityPolicy.RELIABLE))
        executor.add_node(recorder)
        executor.add_node(publisher_node)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        msg = cv.trajectory_msg(np.zeros((100, 7)), NAMES, 10.0)
        start = time.perf_counter()
        for _ in range(count):
            publisher.publish(msg)
            executor.spin_once(timeout_sec=0.0)
        while recorder.counts.get('/feedback/trajectory', 0) < count and (
                time.perf_counter() - start < 30.0):
            executor.spin_once(timeout_sec=0.01)
        elapsed = time.perf_counter() - start
        recorded = recorder.counts.get('/feedback/trajectory', 0)
        executor.remove_node(recorder)
        executor.remove_node(publisher_node)
        recorder.destroy_node()
        publisher_node.destroy_node()
        with Reader(folder / storage) as reader:
            in_bag = reader.message_count
        print(f'| {storage} | {count} | {recorded} (bag: {in_bag}) | {count / elapsed:.0f} |')
    rclpy.try_shutdown(context=context)


def main():
    # no options: --help says what the bench does instead of running it
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    conversions_table()
    simulator_table()
    recorder_table()


if __name__ == '__main__':
    main()
