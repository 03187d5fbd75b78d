"""Fixed-feedback learning curves (the paper's Fig. 5b protocol) on human-like corrections.

For each seed and scenario, :func:`coadapt_ros.experiments.learning_curve` adapts the
scenario's situation under the initial weights, draws one human-like correction
(:mod:`coadapt_ros.human_corrections`, seeded as ``coadapt-experiments --seed S`` seeds its
curves) and gives it ten times, re-adapting after each update. Prints one markdown row per
seed and scenario: e(0), e(10), e(10)/e(0), the largest rise of e by one update as a share of
e(0), e3 (s0, s1, e0) at 0 and 10, the adaptations the updates cost and the seconds.

All corrections are synthetic. About 1 minute per knife curve and 5-10 per bottle curve
(the bottle's moved-situation checks) on one core.

Run: ``.venv/bin/python bench/bench_learning_curve.py [--seeds 0,1] [--scenarios
leaking_bottle,knife] [--kind human] [--rule checked] [--iterations 10] [--option key=value
...]`` (``--option`` sets a :class:`coadapt_ros.learning.CoactiveLearner` keyword of the
checked rule, e.g. ``--option imitation=never``; values are read as YAML).
"""

import argparse
import sys
import tempfile
import time

import numpy as np

from coadapt_ros import experiments, simulated_user
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.scene import load_scenario


def parse_args(argv):
    """Return the command line's seeds, scenarios, kind, rule, iterations and options."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', default='0,1', help='comma-separated seeds')
    parser.add_argument('--scenarios', default='leaking_bottle,knife',
                        help=f'comma-separated, of {", ".join(experiments.EXPERIMENTS)}')
    parser.add_argument('--kind', default='human', choices=experiments.FEEDBACK_KINDS)
    parser.add_argument('--rule', default='checked')
    parser.add_argument('--iterations', type=int, default=10)
    parser.add_argument('--option', action='append', default=[],
                        type=experiments.learner_option,
                        help='CoactiveLearner keyword of the checked rule, key=value')
    args = parser.parse_args(argv)
    args.seeds = [int(seed) for seed in args.seeds.split(',')]
    args.scenarios = args.scenarios.split(',')
    args.option = dict(args.option)
    return args


def main(argv=None):
    """Print the learning-curve table."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    experiments.LEARNER_OPTIONS = args.option
    print(f'| seed | scenario | e(0) | e({args.iterations}) | ratio | largest rise | '
          'e3(0) | e3(last) | adaptations | s |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for seed in args.seeds:
        user = simulated_user.SimulatedUser(alpha=0.5, noise=0.0, seed=seed,
                                            adapter=pipeline.oracle)
        for name in args.scenarios:
            scene, start, goal = load_scenario(experiments.EXPERIMENTS[name].file)
            situation = pipeline.situation(scene, start, goal)
            began = time.monotonic()
            with tempfile.TemporaryDirectory() as folder:
                curve = experiments.learning_curve(pipeline, user, situation, args.rule,
                                                   args.iterations, folder, args.kind,
                                                   np.random.default_rng(seed))
            e, e3 = curve['errors'], curve['errors_3']
            stopped = ' (stopped)' if curve['stopped'] else ''
            print(f'| {seed} | {name} | {e[0]:.3f} | {e[-1]:.3f}{stopped} | '
                  f'{curve["ratio"]:.3f} | {curve["largest_rise"]:+.1%} | {e3[0]:.3f} | '
                  f'{e3[-1]:.3f} | {sum(curve["adaptations"])} | '
                  f'{time.monotonic() - began:.0f} |', flush=True)
            print(f'[curve] seed {seed} {name}: e = '
                  + ' '.join(f'{x:.3f}' for x in e), file=sys.stderr, flush=True)


if __name__ == '__main__':
    main()
