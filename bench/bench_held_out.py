"""Held-out manner success after 1 and 3 corrections, per seed, feedback kind and context.

For each seed, :func:`coadapt_ros.apps.experiments.run_context` trains on 3 corrections of the
chosen kinds (human-like and simulated-user corrections, checked rule by default) and judges
the learned weights on ``--situations`` held-out situations of each context (leaking bottle:
around the bowl; knife: above the duck). Prints one markdown row per context and kind: success
after 1 / after 3 corrections, with the collision-free share after 3 in brackets.

All corrections are synthetic (:mod:`coadapt_ros.synthetic.human_corrections`,
:mod:`coadapt_ros.synthetic.simulated_user`). About 3.5-4.5 minutes per seed (most of it the
bottle's moved-situation checks), measured beside other work on a 2-core machine.

Run: ``.venv/bin/python bench/bench_held_out.py [--seeds 0,1,2] [--situations 10]
[--runs human:checked,simulated:checked] [--option key=value ...]`` (``--option`` sets a
:class:`coadapt_ros.learning.CoactiveLearner` keyword of the checked rule, value read as YAML).
"""

import argparse
import sys
import tempfile
import time

import numpy as np

from coadapt_ros.apps import experiments
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.kinematics import ArmKinematics


def parse_args(argv):
    """Return the command line's seeds, situation count and (kind, rule) runs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', default='0,1,2', help='comma-separated seeds')
    parser.add_argument('--situations', type=int, default=10, help='held-out situations')
    parser.add_argument('--runs', default='human:checked,simulated:checked',
                        help='comma-separated feedback-kind:rule pairs')
    parser.add_argument('--option', action='append', default=[],
                        type=experiments.learner_option,
                        help='CoactiveLearner keyword of the checked rule, key=value')
    args = parser.parse_args(argv)
    args.option = dict(args.option)
    args.seeds = [int(seed) for seed in args.seeds.split(',')]
    args.runs = tuple(tuple(run.split(':')) for run in args.runs.split(','))
    return args


def main(argv=None):
    """Print the held-out table."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(kin, experiments.promp_imitation())
    experiments.RUNS = args.runs
    experiments.LEARNER_OPTIONS = args.option
    rows = {}
    for seed in args.seeds:
        options = argparse.Namespace(seed=seed, situations=args.situations, feedbacks=3)
        user = simulated_user.SimulatedUser(alpha=0.5, noise=0.0, seed=seed,
                                            adapter=pipeline.oracle)
        rng = np.random.default_rng(seed)
        with tempfile.TemporaryDirectory() as folder:
            for name in experiments.EXPERIMENTS:
                began = time.monotonic()
                result, _ = experiments.run_context(name, pipeline, user, options, rng, folder,
                                                    lambda line: None)
                for label, run in result['rules'].items():
                    rows.setdefault((name, label), {})[seed] = (
                        f"{run['after_1']['success']:.0%} / {run['after']['success']:.0%} "
                        f"({run['after']['collision_free']:.0%})")
                print(f'[held-out] seed {seed} {name}: {time.monotonic() - began:.0f} s',
                      file=sys.stderr, flush=True)
    print('| context | feedback, rule | ' + ' | '.join(f'seed {s}' for s in args.seeds) + ' |')
    print('|---|---|' + '---|' * len(args.seeds))
    for (name, label), cells in rows.items():
        print(f'| {name} | {label} | ' + ' | '.join(cells[s] for s in args.seeds) + ' |')


if __name__ == '__main__':
    main()
