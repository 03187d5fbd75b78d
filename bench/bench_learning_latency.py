"""Latency of a correction over ROS: ``feedback/trajectory`` in, ``reward/weights`` out.

feedback_node and learning_node (the checked rule, its default parameters) run in this
process on one executor; this script plays the other nodes. Per scenario and seed it publishes
the context, the scene, the imitation (the ProMP of the shipped demonstrations) and the robot's
adaptation under the current weights, then a human-like correction as a person records it (20-30
s at 100 Hz, :mod:`coadapt_ros.synthetic.human_corrections`, its ends eased onto the robot's start
and goal) on ``feedback/trajectory``, and times until the learned weights appear on
``reward/weights``. The correction is given ``--repeats`` times (the robot re-adapted under
the new weights each time). Prints a markdown table. All corrections are synthetic.

Run: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=58 .venv/bin/python
bench/bench_learning_latency.py [--seeds 0,1] [--repeats 3]``.
"""

import argparse
import json
import sys
import tempfile
import threading
import time

from builtin_interfaces.msg import Time
import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from coadapt_ros.apps import experiments
from coadapt_ros.synthetic import human_corrections, simulated_user
from coadapt_ros import learning
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.nodes import conversions, qos
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.nodes.learning_node import LearningNode
from coadapt_ros.scene import load_scenario

DURATION = 10.0   # s: the robot's trajectory
TIMEOUT = 60.0    # s: longest wait for one answer


def parse_args(argv):
    """Return the command line's seeds and repeats."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', default='0,1', help='comma-separated seeds')
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args(argv)
    args.seeds = [int(seed) for seed in args.seeds.split(',')]
    return args


class Others:
    """Publishes what the other nodes would and collects ``reward/weights``."""

    def __init__(self, node):
        self.node = node
        self.weights, self.feedback = [], []
        node.create_subscription(String, 'reward/weights', self.weights.append,
                                 qos.topic_qos('reward/weights'))
        node.create_subscription(String, 'feedback/status', self.feedback.append,
                                 qos.topic_qos('feedback/status'))
        self.pubs = {topic: node.create_publisher(kind, topic, qos.topic_qos(topic))
                     for topic, kind in (('imitation/trajectory', JointTrajectory),
                                         ('imitation/std', JointTrajectory),
                                         ('adaptation/trajectory', JointTrajectory),
                                         ('feedback/trajectory', JointTrajectory),
                                         ('scene/obstacles', MarkerArray),
                                         ('task/context', String))}

    def publish(self, topic, msg):
        """Publish ``msg`` once ``topic`` has a reader."""
        pub = self.pubs[topic]
        deadline = time.monotonic() + TIMEOUT
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.publish(msg)


def wait_for(predicate, timeout=TIMEOUT):
    """Return whether ``predicate()`` became true within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return False


def main(argv=None):
    """Print the latency table."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    rclpy.init()
    executor = MultiThreadedExecutor(num_threads=4)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = f'{folder}/weights.yaml'
        learner = LearningNode(parameter_overrides=[Parameter('weights_file', value=path)])
        feedback = FeedbackNode()
        others = Others(rclpy.create_node('others'))
        for node in (learner, feedback, others.node):
            executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            for name in experiments.EXPERIMENTS:
                scene, start, goal = load_scenario(experiments.EXPERIMENTS[name].file)
                situation = pipeline.situation(scene, start, goal)
                user = simulated_user.SimulatedUser(seed=0, adapter=pipeline.oracle)
                context = user.context(scene)
                for seed in args.seeds:
                    store = learning.WeightStore(path)
                    others.publish('task/context', String(data=scene.manipulated))
                    others.publish('scene/obstacles', conversions.obstacle_markers(
                        scene.obstacles))
                    wait_for(lambda: learner._task_context == scene.manipulated
                             and len(learner._tracker.obstacles) == len(scene.obstacles))
                    y = pipeline.adapt(situation, store.weights_for(
                        scene.manipulated, scene.obstacle_kinds()))
                    made = human_corrections.human_correction(
                        y, scene, kin, context.manner, rng=seed, kinds=context.obstacle_kinds,
                        posture=human_corrections.person_posture(seed))
                    recording = learning.ease_ends(made.joints, y[0], y[-1])
                    for repeat in range(args.repeats):
                        rows.append(one_correction(others, learner, situation, y, recording,
                                                   made.times, name, seed, repeat))
                        y = pipeline.adapt(situation, learning.WeightStore(path).weights_for(
                            scene.manipulated, scene.obstacle_kinds()))
        finally:
            executor.shutdown()
            for node in (learner, feedback, others.node):
                node.destroy_node()
            rclpy.try_shutdown()
    print('| scenario | seed | correction | points | feedback/trajectory -> reward/weights '
          '(s) | adaptations |\n|---|---|---|---|---|---|')
    for row in rows:
        print('| {} | {} | {} | {} | {:.2f} | {} |'.format(*row))
    learned = [row[4] for row in rows if np.isfinite(row[4])]
    if learned:
        print(f'\nlongest: {max(learned):.2f} s; median {np.median(learned):.2f} s '
              f'({len(learned)} of {len(rows)} corrections learned)')


def one_correction(others, learner, situation, y, recording, times, name, seed, repeat):
    """Publish the robot's trajectory and a correction; return the table row."""
    grid = np.linspace(0.0, DURATION, len(y))
    when = Time(sec=1000 + repeat, nanosec=seed)
    others.publish('imitation/trajectory', conversions.trajectory_msg(
        situation.y_D, learner._kin.joint_names, times=grid, stamp=when))
    others.publish('imitation/std', conversions.std_msg(
        np.sqrt(situation.var_D), learner._kin.joint_names, times=grid, stamp=when))
    others.publish('adaptation/trajectory', conversions.trajectory_msg(
        y, learner._kin.joint_names, times=grid, stamp=when))
    wait_for(lambda: learner._adapted is not None
             and learner._adapted['msg'].header.stamp == when)
    count, answers = len(others.weights), len(others.feedback)
    began = time.monotonic()
    others.publish('feedback/trajectory', conversions.trajectory_msg(
        recording, learner._kin.joint_names, times=times))

    def rejected():
        return [json.loads(m.data) for m in others.feedback[answers:]
                if json.loads(m.data).get('status') == 'rejected']
    if not wait_for(lambda: len(others.weights) > count or rejected()):
        raise RuntimeError(f'{name} seed {seed}: no reward/weights within {TIMEOUT} s')
    if rejected():
        return (name, seed, repeat + 1, len(recording), float('nan'),
                'rejected by feedback_node: ' + str(rejected()[0].get('reason')))
    latency = time.monotonic() - began
    history = learning.WeightStore(learner._path).history()
    adaptations = json.dumps(history[-1].get('report', {}).get('adaptations'))
    return (name, seed, repeat + 1, len(recording), latency, adaptations)


if __name__ == '__main__':
    main()
