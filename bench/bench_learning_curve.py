"""Fixed-feedback learning curves (the paper's Fig. 5b protocol) on human-like corrections.

For each seed and scenario, :func:`coadapt_ros.apps.experiments.learning_curve` adapts the
scenario's situation under the initial weights, draws one human-like correction
(:mod:`coadapt_ros.synthetic.human_corrections`, seeded as ``coadapt-experiments --seed S`` seeds
its curves) and gives it ten times, re-adapting after each update. Prints one markdown row per
seed and scenario: e(0), e(10), e(10)/e(0), the largest rise of e by one update as a share of
e(0), e3 (s0, s1, e0) at 0 and 10, the adaptations the updates cost and the seconds.

All corrections are synthetic. About 15-30 s per knife curve and 1-2 minutes per bottle curve
on one core.

Run: ``.venv/bin/python bench/bench_learning_curve.py [--seeds 0,1] [--scenarios
leaking_bottle,knife] [--kind human] [--rule checked] [--iterations 10] [--option key=value
...]`` (``--option`` sets a :class:`coadapt_ros.learning.CoactiveLearner` keyword of the
checked rule, e.g. ``--option imitation=never``; values are read as YAML).

A recorded correction: ``--correction FILE`` (a Baxter joint-recorder CSV or a rosbag2 of
sensor_msgs/JointState with the left arm's joints, as the demonstrations are read) is the
fixed feedback instead, on the one scenario ``--scenarios`` names (a shipped scenario or a
scenario YAML file: the scene the person corrected in, with the robot's start and goal). It is
prepared as the paper's authors did (resampled by time to T = 200, the first and last samples
replaced by the start and goal); ``--demos`` gives the demonstrations of the robot's imitation
(the shipped ones by default). Prints how the recording differs from the imitation beside
a real Baxter correction of the bowl task, the curve, and the targets for a real bowl
correction (no update raises e by more than 2% of e(0), e(10)/e(0) <= 0.5, e3(10) <= 0.438,
the paper authors' own end point). For example
``.venv/bin/python bench/bench_learning_curve.py --correction recording.csv --scenarios
leaking_bottle`` (``--rule paper`` for the paper's update).
"""

import argparse
import sys
import tempfile
import time

import numpy as np

from coadapt_ros import demonstrations
from coadapt_ros.apps import experiments
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.scene import load_scenario

#: A real kinesthetic correction of the bowl task (leaking bottle, Baxter, 100 Hz), as measured
#: off the recording (not in the repository): what a recorded correction is compared with.
REAL_RECORDING = {'duration': '~30', 'rate': '100', 'start_offset': '0.74',
                  'goal_offset': '0.47', 'rms': '0.56 0.11 0.54 0.18 0.68 0.13 0.28',
                  'error': '~1.2', 'tool_mean': '0.14', 'tool_max': '0.43', 'clearance': '0.01'}
#: Targets for a real bowl correction: largest rise (share of e(0)), e(10)/e(0), e3(10).
BARS = {'largest_rise': 0.02, 'ratio': 0.5, 'error_3': 0.438}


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
    parser.add_argument('--correction', default=None,
                        help='a recorded correction (CSV or rosbag2) as the fixed feedback, '
                        'on the one scenario --scenarios names (name or YAML file)')
    parser.add_argument('--demos', default=None,
                        help='demonstrations (folder or file) of the imitation; default the '
                        'shipped ones')
    args = parser.parse_args(argv)
    args.seeds = [int(seed) for seed in args.seeds.split(',')]
    args.scenarios = args.scenarios.split(',')
    args.option = dict(args.option)
    if args.correction is not None and len(args.scenarios) != 1:
        parser.error('--correction needs one scenario in --scenarios: the scene it was '
                     f'recorded in (got {len(args.scenarios)})')
    return args


def scenario_file(name):
    """Return what ``load_scenario`` reads for a scenario: a shipped name's file, or ``name``."""
    return experiments.EXPERIMENTS[name].file if name in experiments.EXPERIMENTS else name


def print_statistics(stats):
    """Print the recording's statistics beside the real bowl correction's."""
    print('| statistic | this recording | real bowl correction |')
    print('|---|---|---|')
    rows = (('duration (s)', 'duration', '{:.1f}'), ('rate (Hz)', 'rate', '{:.0f}'),
            ('start from the robot\'s start, norm over s0, e0, w0 (rad)', 'start_offset',
             '{:.2f}'),
            ('end from the goal, norm over s0, e0, w0 (rad)', 'goal_offset', '{:.2f}'),
            ('RMS against the imitation, s0 s1 e0 e1 w0 w1 w2 (rad)', 'rms', None),
            ('e against the imitation (rad^2)', 'error', '{:.2f}'),
            ('tool path from the imitation\'s, mean (m)', 'tool_mean', '{:.2f}'),
            ('tool path from the imitation\'s, max (m)', 'tool_max', '{:.2f}'),
            ('closest to a safety sphere (m)', 'clearance', '{:.3f}'))
    for label, key, form in rows:
        value = (' '.join(f'{x:.2f}' for x in stats[key]) if form is None
                 else form.format(stats[key]))
        print(f'| {label} | {value} | {REAL_RECORDING[key]} |')
    print()


def recorded_curve(args, pipeline):
    """Print the statistics, the curve and the bars of the recorded correction."""
    name = args.scenarios[0]
    scene, start, goal = load_scenario(scenario_file(name))
    situation = pipeline.situation(scene, start, goal)
    times, joints = demonstrations.load_recording(args.correction)
    began = time.monotonic()
    with tempfile.TemporaryDirectory() as folder:
        statistics, curve = experiments.recorded_learning_curve(
            pipeline, situation, times, joints, args.rule, args.iterations, folder)
    print_statistics(statistics)
    print_header(args.iterations)
    print_row('recorded', name, curve, began)
    e, e3 = curve['errors'], curve['errors_3']
    print()
    print('e(i), 7 joints: ' + ' '.join(f'{x:.3f}' for x in e))
    print('e3(i), s0 s1 e0: ' + ' '.join(f'{x:.3f}' for x in e3))
    if curve['stopped']:
        print(f'stopped: {curve["stopped"]}')
    print()
    print('| target (real bowl correction) | measured | met |')
    print('|---|---|---|')
    for label, value, bar, form in (
            ('no update raises e by more than 2% of e(0)', curve['largest_rise'],
             BARS['largest_rise'], '{:+.1%}'),
            (f'e({len(e) - 1})/e(0) <= 0.5', curve['ratio'], BARS['ratio'], '{:.3f}'),
            (f'e3({len(e) - 1}) <= 0.438', e3[-1], BARS['error_3'], '{:.3f}')):
        print(f'| {label} | {form.format(value)} | {"yes" if value <= bar else "no"} |')


def print_header(iterations):
    """Print the curve table's header."""
    print(f'| seed | scenario | e(0) | e({iterations}) | ratio | largest rise | '
          'e3(0) | e3(last) | adaptations | s |')
    print('|---|---|---|---|---|---|---|---|---|---|')


def print_row(seed, name, curve, began):
    """Print one curve's row (``began``: its ``time.monotonic()`` start)."""
    e, e3 = curve['errors'], curve['errors_3']
    stopped = ' (stopped)' if curve['stopped'] else ''
    print(f'| {seed} | {name} | {e[0]:.3f} | {e[-1]:.3f}{stopped} | '
          f'{curve["ratio"]:.3f} | {curve["largest_rise"]:+.1%} | {e3[0]:.3f} | '
          f'{e3[-1]:.3f} | {sum(curve["adaptations"])} | '
          f'{time.monotonic() - began:.0f} |', flush=True)


def main(argv=None):
    """Print the learning-curve table."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    kin = ArmKinematics.baxter_left()
    pipeline = experiments.Pipeline(
        kin, experiments.promp_imitation(demonstrations_dir=args.demos))
    experiments.LEARNER_OPTIONS = args.option
    if args.correction is not None:
        recorded_curve(args, pipeline)
        return
    print_header(args.iterations)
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
                                                   np.random.default_rng(seed), person=seed)
            print_row(seed, name, curve, began)
            print(f'[curve] seed {seed} {name}: e = '
                  + ' '.join(f'{x:.3f}' for x in curve['errors']), file=sys.stderr,
                  flush=True)


if __name__ == '__main__':
    main()
