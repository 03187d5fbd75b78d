"""What one checked update costs, against one adaptation of the same run.

The scenario's situation is adapted under the initial weights, a human-like correction is
drawn (:mod:`coadapt_ros.synthetic.human_corrections`, seeded as ``bench_learning_curve.py`` seeds
its curves) and given ``--updates`` times, re-adapting after each update (the paper's
protocol). Prints one row per update: its CPU time, its re-adaptations (trials, and which
failed) and its cost in units of the plain adaptation that follows it (the robot's next
move), then the median of that ratio. All corrections are synthetic.

Run: ``.venv/bin/python bench/bench_update_cost.py [--scenario leaking_bottle] [--seed 0]
[--updates 10] [--option key=value ...]`` (``--option`` sets a
:class:`coadapt_ros.learning.CoactiveLearner` keyword, e.g. ``--option lengths=[1.0]``).
"""

import argparse
import sys
import tempfile
import time

import numpy as np

from coadapt_ros import adaptation, learning
from coadapt_ros.apps import experiments
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.scene import load_scenario


def parse_args(argv):
    """Return the command line's scenario, seed, updates and learner options."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='leaking_bottle',
                        choices=sorted(experiments.EXPERIMENTS))
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--updates', type=int, default=2)
    parser.add_argument('--option', action='append', default=[],
                        type=experiments.learner_option,
                        help='CoactiveLearner keyword=value (YAML value)')
    args = parser.parse_args(argv)
    args.option = dict(args.option)
    return args


class TimedAdapter:
    """The learner's adapter: :func:`coadapt_ros.adaptation.adapt`, each call timed."""

    def __init__(self, situation):
        self.situation = situation
        self.calls = []   # (kind, outcome, CPU s)

    def __call__(self, y_D, var_D, scene, weights, kin, config=None):
        began = time.process_time()
        result = adaptation.adapt(y_D, var_D, scene, weights, kin, config)
        training = scene is self.situation.scene and y_D is self.situation.y_D
        self.calls.append(('trial' if training else 'check',
                           'succeeded' if result.success else result.status,
                           time.process_time() - began))
        return result


def print_update(number, report, calls, seconds, adaptation_seconds):
    """Print one update's row: CPU time, re-adaptations and cost in adaptations."""
    failed = sum(outcome != 'succeeded' for _, outcome, _ in calls)
    after = 'none' if report.error_after is None else f'{report.error_after:.3f}'
    print(f'| {number} | {seconds:.2f} | {len(calls)} ({failed} failed) | '
          f'{adaptation_seconds:.2f} | {seconds / adaptation_seconds:.1f} | '
          f'{report.error_before:.3f} -> {after} |')


def main(argv=None):
    """Run the updates and print where their time goes."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    user = simulated_user.SimulatedUser(alpha=0.5, noise=0.0, seed=args.seed,
                                        adapter=pipeline.oracle)
    scene, start, goal = load_scenario(experiments.EXPERIMENTS[args.scenario].file)
    situation = pipeline.situation(scene, start, goal)
    adapter = TimedAdapter(situation)
    with tempfile.TemporaryDirectory() as folder:
        learner = learning.CoactiveLearner(
            learning.WeightStore(f'{folder}/weights.yaml'), adapter=adapter, **args.option)
        y = pipeline.adapt(situation, learner.weights_for(scene))
        feedback = experiments.correction('human', pipeline, user, y, situation,
                                          np.random.default_rng(args.seed), args.seed)
        print(f'{args.scenario}, seed {args.seed}: the human-like correction given '
              f'{args.updates} times (e over 7 joints)\n\n| update | CPU (s) | '
              're-adaptations | next adaptation (s) | update / adaptation | e |\n'
              '|---|---|---|---|---|---|')
        ratios = []
        for number in range(1, args.updates + 1):
            adapter.calls.clear()
            began = time.process_time()
            new, report = learner.update(y, feedback, situation.y_D, situation.var_D, scene,
                                         kin)
            seconds = time.process_time() - began
            began = time.process_time()
            y = pipeline.adapt(situation, new)
            plain = time.process_time() - began
            print_update(number, report, list(adapter.calls), seconds, plain)
            ratios.append(seconds / plain)
        print(f'\nmedian update / adaptation: {np.median(ratios):.1f}')


if __name__ == '__main__':
    main()
