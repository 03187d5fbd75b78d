"""Benchmark: adaptation requests through adaptation_node: latency, bursts, throughput, memory.

The node runs as its own process (the console-script entry point); this script plays the
imitation node: it publishes the leaking-bottle scene once, then

- closed loop: ``--count`` imitation pairs (ProMP means learned from the shipped
  demonstrations, conditioned on jittered starts and goals), each after the previous one's
  ``adaptation/status``; latency = publish -> status (the adapted trajectory is published
  just before it), p50 and p95; the node's resident memory from /proc before and after;
- bursts: ``--bursts`` times, ``--burst`` pairs published back to back; every request must
  get an answer on ``adaptation/status`` (adapted, or ``superseded`` when a newer one replaced
  it before it started: the node adapts the latest); p50 / p95 of the time to each answer.

Run: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=58 .venv/bin/python
bench/bench_adaptation_node.py [--count 200] [--steps 200] [--burst 10] [--bursts 5]
[--no-obstacles] [--no-joint-states]``. Prints a markdown table. joint_states are published
at 100 Hz meanwhile (as sim_node does), since the node reads them.
"""

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time

from builtin_interfaces.msg import Time
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.demonstrations import load_demonstrations
from coadapt_ros.kinematics import ArmKinematics, BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.promp import ProMP
from coadapt_ros.scene import load_scenario

WARM_UP = 20  # the first adaptations grow allocator arenas and caches: not a leak


def rss_mib(pid):
    """Return the resident set size (MiB) of process ``pid``."""
    with open(f'/proc/{pid}/status') as handle:
        for line in handle:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for process {pid}')


def jittered(q, kin, rng, lowest=-0.075):
    """Return ``q`` plus small joint noise with the tool still above ``lowest`` (m)."""
    while True:
        candidate = q + rng.normal(0.0, 0.02, 7)
        if kin.fk(candidate)[2] >= lowest and kin.within_limits(candidate):
            return candidate


def imitations(count, steps, seed=0):
    """Yield (y_D, std) of ``count`` conditioned ProMPs with jittered start and goal."""
    model = ProMP(n_steps=steps).fit(load_demonstrations())
    _, start, goal = load_scenario('leaking_bottle_bowl')
    kin = ArmKinematics.baxter_left()
    rng = np.random.default_rng(seed)
    for _ in range(count):
        conditioned = model.condition(jittered(start, kin, rng), jittered(goal, kin, rng))
        yield conditioned.mean(), np.sqrt(np.clip(conditioned.variance(), 0.0, None))


def start_node():
    """Start adaptation_node as a subprocess; return the Popen."""
    command = shutil.which('adaptation_node', path=os.path.dirname(sys.executable))
    if command is None:
        raise SystemExit('adaptation_node entry point not found: pip install -e . first')
    return subprocess.Popen([command, '--ros-args', '-p', 'time_limit:=60.0',
                             '--log-level', 'warn'], stdin=subprocess.DEVNULL)


class Imitator:
    """Publishes imitation pairs and waits for each adaptation/status."""

    def __init__(self, context, joint_states=True):
        self.node = rclpy.create_node('bench_imitator', context=context)
        if joint_states:  # as sim_node or the robot does: 100 Hz, which the node reads
            states = self.node.create_publisher(JointState, 'joint_states', qos.JOINT_STATES)
            _, start, _ = load_scenario('leaking_bottle_bowl')
            self.node.create_timer(0.01, lambda: states.publish(conversions.joint_state_msg(
                start, BAXTER_LEFT_JOINTS, velocities=np.zeros(7))))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.statuses = []
        self.arrivals = []
        # latched like the contract, deep enough to keep every answer of a burst
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, 'adaptation/status', self._on_status, deep)
        self.pubs = {topic: self.node.create_publisher(kind, topic, qos.topic_qos(topic))
                     for topic, kind in (('imitation/trajectory', JointTrajectory),
                                         ('imitation/std', JointTrajectory),
                                         ('scene/obstacles', MarkerArray))}

    def _on_status(self, msg):
        self.statuses.append(json.loads(msg.data))
        self.arrivals.append(time.perf_counter())

    def spin_until(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def wait_for_node(self, timeout=60.0):
        if not self.spin_until(lambda: all(p.get_subscription_count() for p in
                                           self.pubs.values()), timeout):
            raise SystemExit('adaptation_node did not come up')

    def publish(self, index, y_d, std, duration=10.0):
        """Publish one imitation pair stamped ``index`` seconds; return the publish time."""
        times = np.linspace(0.0, duration, len(y_d))
        stamp = Time(sec=1 + index)
        began = time.perf_counter()
        self.pubs['imitation/trajectory'].publish(conversions.trajectory_msg(
            y_d, BAXTER_LEFT_JOINTS, times=times, stamp=stamp))
        self.pubs['imitation/std'].publish(conversions.std_msg(
            std, BAXTER_LEFT_JOINTS, times=times, stamp=stamp))
        return began

    def answer(self, index):
        """Return (status, arrival time) of the answer to request ``index``, or None."""
        for status, arrival in zip(self.statuses, self.arrivals):
            if status.get('imitation_stamp') == 1 + index and status.get('status') != 'stale':
                return status, arrival
        return None

    def adapt(self, index, y_d, std, duration=10.0):
        """Publish one imitation pair; return its status and the round-trip time (s)."""
        began = self.publish(index, y_d, std, duration)
        if not self.spin_until(lambda: self.answer(index) is not None, 120.0):
            return {'success': False, 'reason': 'no status within 120 s'}, 120.0
        status, arrival = self.answer(index)
        return status, arrival - began

    def burst(self, first, pairs, timeout=120.0):
        """Publish ``pairs`` back to back from stamp ``first``; return the answers' data.

        Returns
        -------
        latencies : list of float
            Publish -> answer (s) of every answered request.
        kinds : list of str
            The answers' statuses.
        unanswered : int
        """
        sent = [(first + i, self.publish(first + i, y_d, std)) for i, (y_d, std) in
                enumerate(pairs)]
        self.spin_until(lambda: all(self.answer(i) is not None for i, _ in sent), timeout)
        latencies, kinds, unanswered = [], [], 0
        for index, began in sent:
            found = self.answer(index)
            if found is None:
                unanswered += 1
                continue
            latencies.append(found[1] - began)
            kinds.append(found[0].get('status'))
        return latencies, kinds, unanswered


def _p(values, q):
    return float(np.percentile(values, q)) if len(values) else float('nan')


def run(count, steps, obstacles, burst=10, bursts=5, joint_states=True):
    """Run the benchmark; return the table rows."""
    context = Context()
    rclpy.init(context=context)
    node_process = start_node()
    try:
        imitator = Imitator(context, joint_states)
        imitator.wait_for_node()
        scene, _, _ = load_scenario('leaking_bottle_bowl')
        imitator.pubs['scene/obstacles'].publish(
            conversions.obstacle_markers(scene.obstacles if obstacles else []))
        imitator.spin_until(lambda: False, 0.5)
        latencies, solve_times, failures = [], [], []
        rss_before = None
        began = None
        for index, (y_d, std) in enumerate(imitations(count + WARM_UP, steps)):
            if index == WARM_UP:
                rss_before, began = rss_mib(node_process.pid), time.perf_counter()
            status, latency = imitator.adapt(index, y_d, std)
            if index >= WARM_UP and (index - WARM_UP + 1) % 100 == 0:
                print(f'{index - WARM_UP + 1} requests: node RSS '
                      f'{rss_mib(node_process.pid) - rss_before:+.1f} MiB', flush=True)
            if index >= WARM_UP:
                latencies.append(latency)
                solve_times.append(status.get('timings', {}).get('total', float('nan')))
                if not (status.get('success') and status.get('published')):
                    failures.append(status.get('reason'))
        elapsed = time.perf_counter() - began
        rss_after = rss_mib(node_process.pid)
        burst_latencies, burst_kinds, unanswered = [], [], 0
        pairs = list(imitations(burst, steps, seed=1))
        for round_ in range(bursts):
            got = imitator.burst(10_000 + round_ * burst, pairs)
            burst_latencies += got[0]
            burst_kinds += got[1]
            unanswered += got[2]
    finally:
        node_process.send_signal(signal.SIGINT)
        node_process.wait(timeout=20.0)
        rclpy.try_shutdown(context=context)
    return [('requests (after %d warm-up)' % WARM_UP, f'{count}'),
            ('trajectory length T', f'{steps}'),
            ('obstacles', '1 bowl' if obstacles else 'none'),
            ('joint_states at 100 Hz', 'yes' if joint_states else 'no'),
            ('failures', f'{len(failures)}' + (f' (first: {failures[0]})' if failures else '')),
            ('failure kinds', ', '.join(sorted({str(f).split(':')[0] for f in failures}))
             or '-'),
            ('throughput (requests/s)', f'{count / elapsed:.2f}'),
            ('closed loop: request -> adapted p50 / p95 / max (s)',
             f'{_p(latencies, 50):.3f} / {_p(latencies, 95):.3f} / {max(latencies):.3f}'),
            (f'bursts: {bursts} x {burst} requests back to back, answered',
             f'{len(burst_kinds)} of {bursts * burst} ({unanswered} unanswered; '
             + ', '.join(f'{burst_kinds.count(k)} {k}' for k in sorted(set(burst_kinds)))
             + ')'),
            ('bursts: request -> answer p50 / p95 (s)',
             f'{_p(burst_latencies, 50):.3f} / {_p(burst_latencies, 95):.3f}'),
            ('adapt() median (s)', f'{np.nanmedian(solve_times):.3f}'),
            ('node RSS before / after (MiB)', f'{rss_before:.1f} / {rss_after:.1f}'),
            ('node RSS growth (MiB)', f'{rss_after - rss_before:+.1f}')]


def main():
    """Parse the options, run, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--count', type=int, default=200)
    parser.add_argument('--steps', type=int, default=200)
    parser.add_argument('--burst', type=int, default=10, help='requests per burst')
    parser.add_argument('--bursts', type=int, default=5)
    parser.add_argument('--no-obstacles', action='store_true')
    parser.add_argument('--no-joint-states', action='store_true',
                        help='do not publish joint_states at 100 Hz meanwhile')
    options = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # stop the node on SIGTERM too
    rows = run(options.count, options.steps, not options.no_obstacles, options.burst,
               options.bursts, not options.no_joint_states)
    print('| adaptation_node benchmark | value |\n|---|---|')
    for name, value in rows:
        print(f'| {name} | {value} |')


if __name__ == '__main__':
    main()
