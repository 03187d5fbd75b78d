"""Benchmark the imitation: held-out prediction of settings chosen from the data vs fixed ones.

Leave-one-out over the recordings, every row on the same folds: fit on the others, condition on
the held-out demonstration's first and last joint state, compare the conditioned mean with it
(joint RMSE in rad, tool-point RMSE in mm), next to a straight joint-space line.

1. Covariance regularisation, on demonstrations trimmed by the caller
   (``load_demonstrations`` defaults): ``ProMP()`` (shrinkage and ridge chosen inside the
   training folds, so the held-out demo never takes part in the choice) against fixed
   settings: the Schaefer-Strimmer estimate (the default before), no shrinkage, diagonal.
2. The whole pipeline from recordings, each row trimming the held-out recording its own way:
   ``learn_imitation`` (trimming and regularisation chosen inside the training folds), the
   ``load_demonstrations`` default trimming, and the naive fixed 0.02 rad/s threshold.

Then the timings: fit with selection on 50 demonstrations (targets <= 2 s), the whole
``learn_imitation`` on 50 recordings, and ``condition`` (< 1 ms).

Run: ``.venv/bin/python bench/bench_promp.py [--demos FOLDER]`` (prints markdown tables).
"""

import argparse
import collections
import time

import numpy as np

from coadapt_ros.demonstrations import learn_imitation, load_recordings, REST_SPEED_FRACTION, \
    trim_all
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.promp import ProMP
from coadapt_ros.util.resampling import resample

NAIVE_THRESHOLD = 0.02          # rad/s: the fixed rest threshold used before


def straight_line(start, goal, n_steps):
    """Joint-space line from ``start`` to ``goal``: (n_steps, d)."""
    return start + np.outer(np.linspace(0.0, 1.0, n_steps), goal - start)


def score(model, held_out, kin):
    """Return (promp rad, line rad, promp mm, line mm) of one held-out demonstration."""
    truth = resample(held_out, model.n_steps)
    predicted = model.condition(truth[0], truth[-1]).mean()
    line = straight_line(truth[0], truth[-1], model.n_steps)
    tool = kin.fk(truth)
    return [np.sqrt(np.mean((predicted - truth) ** 2)),
            np.sqrt(np.mean((line - truth) ** 2)),
            1e3 * np.sqrt(np.mean(np.sum((kin.fk(predicted) - tool) ** 2, axis=1))),
            1e3 * np.sqrt(np.mean(np.sum((kin.fk(line) - tool) ** 2, axis=1)))]


def leave_one_out(demos, kin, **settings):
    """Per-demo scores (N, 4) of ``ProMP(**settings)`` and the fitted models' settings."""
    rows, chosen = [], []
    for i in range(len(demos)):
        model = ProMP(**settings).fit(demos[:i] + demos[i + 1:])
        rows.append(score(model, demos[i], kin))
        chosen.append((model.shrinkage_used, model.covariance_ridge_used))
    return np.array(rows), chosen


def pipeline_leave_one_out(recordings, kin, trim=None, **settings):
    """Leave-one-out of a pipeline from recordings; ``trim=None`` is ``learn_imitation``.

    Returns the scores (N, 4) and, per fold, the chosen (fraction, shrinkage, ridge).
    """
    rows, chosen = [], []
    for i in range(len(recordings)):
        train = recordings[:i] + recordings[i + 1:]
        if trim is None:
            model = learn_imitation(recordings=train, **settings)
            fraction = model.selection['rest_speed_fraction']
            held_out = trim_all([recordings[i]], speed_fraction=fraction)[0]
        else:
            model = ProMP(**settings).fit(trim_all(train, **trim))
            fraction = trim.get('speed_fraction', trim.get('speed_threshold'))
            held_out = trim_all([recordings[i]], **trim)[0]
        rows.append(score(model, held_out, kin))
        chosen.append((fraction, model.shrinkage_used, model.covariance_ridge_used))
    return np.array(rows), chosen


def describe(values, fmt='{:g}'):
    """Most frequent value and range of a list of numbers, as text."""
    counts = collections.Counter(values)
    common, times = counts.most_common(1)[0]
    text = fmt.format(common)
    if len(counts) > 1:
        text += f' ({times}/{len(values)}; {fmt.format(min(values))}-{fmt.format(max(values))})'
    return text


def table_row(label, settings, rows, line_wins=True):
    wins = int(np.sum(rows[:, 0] < rows[:, 1]))
    return (f'| {label} | {settings} | {rows[:, 0].mean():.4f} | {np.median(rows[:, 0]):.4f} | '
            f'{rows[:, 0].max():.4f} | {rows[:, 2].mean():.1f} | '
            + (f'{wins}/{len(rows)} |' if line_wins else '- |'))


def line_row(rows):
    return (f'| straight joint-space line | - | {rows[:, 1].mean():.4f} | '
            f'{np.median(rows[:, 1]):.4f} | {rows[:, 1].max():.4f} | '
            f'{rows[:, 3].mean():.1f} | - |')


HEADER = ('| model | settings (most folds; range) | joint RMSE mean (rad) | median | worst '
          '| tool RMSE mean (mm) | beats line |\n|---|---|---|---|---|---|---|')


def best_of(func, repeats, number):
    """Return the best mean time (s) of ``number`` calls over ``repeats`` rounds."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def regularisation_table(demos, kin):
    print(f'## 1. Covariance regularisation: leave-one-out on {len(demos)} demonstrations '
          '(load_demonstrations trimming; 10 bases, 200 steps, noise 1e-6 rad^2)\n')
    print(HEADER)
    rows, chosen = leave_one_out(demos, kin)
    settings = (f'shrinkage {describe([c[0] for c in chosen], "{:.3g}")}, ridge '
                f'{describe([c[1] for c in chosen], "{:.0e}")}')
    print(table_row('ProMP() default: selected by inner LOO', settings, rows))
    rows, chosen = leave_one_out(demos, kin, shrinkage='estimate', covariance_ridge=0.0)
    print(table_row('Schaefer-Strimmer estimate (the default before)',
                    f'shrinkage {np.mean([c[0] for c in chosen]):.3f} (mean)', rows))
    rows, _ = leave_one_out(demos, kin, shrinkage=0.0, covariance_ridge=0.0)
    print(table_row('no shrinkage (ML + jitter)', 'shrinkage 0', rows))
    rows, _ = leave_one_out(demos, kin, shrinkage=1.0, covariance_ridge=0.0)
    print(table_row('diagonal Sigma_w', 'shrinkage 1', rows))
    print(line_row(rows))


def pipeline_table(recordings, kin):
    print(f'\n## 2. From recordings: leave-one-out on {len(recordings)} recordings, each row '
          'trimming the held-out recording its own way\n')
    print(HEADER)
    rows, chosen = pipeline_leave_one_out(recordings, kin)
    settings = (f'trim {describe([c[0] for c in chosen])} of peak speed, shrinkage '
                f'{describe([c[1] for c in chosen], "{:.3g}")}, ridge '
                f'{describe([c[2] for c in chosen], "{:.0e}")}')
    print(table_row('learn_imitation (all selected by inner LOO)', settings, rows))
    print(line_row(rows))
    rows, _ = pipeline_leave_one_out(recordings, kin, trim={})
    print(table_row('load_demonstrations default + ProMP()',
                    f'trim {REST_SPEED_FRACTION} of peak speed', rows))
    print(line_row(rows))
    naive = {'speed_threshold': NAIVE_THRESHOLD}
    rows, chosen = pipeline_leave_one_out(recordings, kin, trim=naive, shrinkage='estimate',
                                          covariance_ridge=0.0)
    print(table_row('naive trim + estimated shrinkage (the pipeline before)',
                    f'trim {NAIVE_THRESHOLD} rad/s, shrinkage '
                    f'{np.mean([c[1] for c in chosen]):.3f} (mean)', rows))
    rows, _ = pipeline_leave_one_out(recordings, kin, trim=naive)
    print(table_row('naive trim + ProMP()', f'trim {NAIVE_THRESHOLD} rad/s', rows))
    print(line_row(rows))


def timing_table(recordings, demos):
    fifty_recordings = [recordings[i % len(recordings)] for i in range(50)]
    fifty = [demos[i % len(demos)] for i in range(50)]
    # a repeated demonstration would be its own perfect predictor: perturb the copies a little
    rng = np.random.default_rng(0)
    fifty = [d + (i >= len(demos)) * rng.normal(0.0, 0.01, d.shape[1]) for i, d in
             enumerate(fifty)]
    model = ProMP().fit(fifty)
    start, goal = resample(demos[0], 200)[[0, -1]]
    fit_s = best_of(lambda: ProMP().fit(fifty), repeats=3, number=2)
    fixed_s = best_of(lambda: ProMP(shrinkage='estimate', covariance_ridge=0.0).fit(fifty),
                      repeats=3, number=2)
    learn_s = best_of(lambda: learn_imitation(recordings=fifty_recordings), repeats=2,
                      number=1)
    cond_s = best_of(lambda: model.condition(start, goal), repeats=5, number=300)

    def condition_and_read():
        out = model.condition(start, goal)
        return out.mean(), out.variance()

    full_s = best_of(condition_and_read, repeats=5, number=300)
    print('\n## Timing (best of several rounds)\n')
    print('| operation | time | target |')
    print('|---|---|---|')
    print(f'| `ProMP().fit`, 50 demonstrations, with selection ({model.selection["folds"]} '
          f'folds x {model.selection["candidates"]} settings) | {1e3 * fit_s:.0f} ms | <= 2 s |')
    print(f'| `ProMP(shrinkage=\'estimate\')` fit, 50 demonstrations, no selection | '
          f'{1e3 * fixed_s:.1f} ms | - |')
    print(f'| `learn_imitation`, 50 recordings in memory (5 trimmings x selection) | '
          f'{1e3 * learn_s:.0f} ms | - |')
    print(f'| condition on start and goal | {1e6 * cond_s:.0f} us | < 1 ms |')
    print(f'| condition, then mean() and variance() | {1e6 * full_s:.0f} us | - |')


def main(argv=None):
    """Print the leave-one-out and timing tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--demos', default=None, help='recording folder (default shipped)')
    parser.add_argument('--skip-pipeline', action='store_true',
                        help='only the regularisation and timing tables (quicker)')
    args = parser.parse_args(argv)
    kin = ArmKinematics.baxter_left()
    recordings = load_recordings(args.demos)
    demos = trim_all(recordings)
    full = learn_imitation(recordings=recordings)
    sel = full.selection
    print(f'Chosen on all {len(recordings)} recordings by learn_imitation: rest trim at '
          f'{sel["rest_speed_fraction"]} of peak speed, shrinkage {sel["shrinkage"]:.3g}, '
          f'ridge {sel["covariance_ridge"]:g}; LOO median {sel["cv_error_median"]:.4f} rad '
          f'(mean {sel["cv_error_mean"]:.4f}); Schaefer-Strimmer estimate '
          f'{sel["estimated_shrinkage"]:.3f} would give {sel["cv_error_estimated"]:.4f}. '
          'Median by trim fraction: ' +
          ', '.join(f'{k}: {v:.4f}' for k, v in sel['cv_error_by_fraction'].items()) + '\n')
    regularisation_table(demos, kin)
    if not args.skip_pipeline:
        pipeline_table(recordings, kin)
    timing_table(recordings, demos)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
