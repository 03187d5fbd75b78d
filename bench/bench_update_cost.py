"""Where one checked update's time goes: its re-adaptations by kind, count and CPU time.

The scenario's situation is adapted under the initial weights, a human-like correction is
drawn (:mod:`coadapt_ros.human_corrections`, seeded as ``bench_learning_curve.py`` seeds
its curves) and given ``--updates`` times, re-adapting after each update (the paper's
protocol). Every re-adaptation of the learner is timed (CPU) and sorted by kind: a trial
(the training situation) or a check (a moved situation), and whether it succeeded. Prints
one markdown table per update. All corrections are synthetic.

Run: ``.venv/bin/python bench/bench_update_cost.py [--scenario leaking_bottle] [--seed 0]
[--updates 2] [--option key=value ...]`` (``--option`` sets a
:class:`coadapt_ros.learning.CoactiveLearner` keyword, e.g. ``--option memo=0``).
About 30 s per bottle update, a few seconds per knife update.
"""

import argparse
import collections
import sys
import tempfile
import time

import numpy as np

from coadapt_ros import adaptation, experiments, learning, simulated_user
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


def print_update(number, report, calls, seconds):
    """Print one update's table: per kind and outcome, the runs and their CPU time."""
    totals = collections.defaultdict(lambda: [0, 0.0])
    for kind, outcome, cpu in calls:
        totals[(kind, outcome)][0] += 1
        totals[(kind, outcome)][1] += cpu
    print(f'\nUpdate {number}: {seconds:.1f} s of CPU, {report.adaptations} adaptations, '
          f'{report.reused} answered by the memo, e {report.error_before:.3f} -> '
          f'{report.error_after if report.error_after is None else round(report.error_after, 3)}'
          '\n\n| re-adaptation | outcome | runs | CPU (s) | per run (s) |\n|---|---|---|---|---|')
    for (kind, outcome), (runs, cpu) in sorted(totals.items()):
        print(f'| {kind} | {outcome} | {runs} | {cpu:.1f} | {cpu / runs:.2f} |')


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
            learning.WeightStore(f'{folder}/weights.yaml'), adapter=adapter,
            imitation_model=pipeline.imitation, **args.option)
        y = pipeline.adapt(situation, learner.weights_for(scene))
        feedback = experiments.correction('human', pipeline, user, y, situation,
                                          np.random.default_rng(args.seed))
        print(f'{args.scenario}, seed {args.seed}: the human-like correction given '
              f'{args.updates} times (e over 7 joints)')
        for number in range(1, args.updates + 1):
            adapter.calls.clear()
            began = time.process_time()
            new, report = learner.update(y, feedback, situation.y_D, situation.var_D, scene,
                                         kin)
            print_update(number, report, adapter.calls, time.process_time() - began)
            y = pipeline.adapt(situation, new)


if __name__ == '__main__':
    main()
