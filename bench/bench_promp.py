"""Benchmark the ProMP: leave-one-out prediction against a straight line, and its timing.

For each shipped demonstration: fit on the others, condition on its first and last joint
state, compare the conditioned mean with the held-out demonstration (joint RMSE in rad and
tool-point RMSE in mm), next to a straight line in joint space from start to goal. Then time
``fit`` on 50 demonstrations and ``condition`` (targets: well under 100 ms and 1 ms).

Run: ``.venv/bin/python bench/bench_promp.py`` (prints markdown tables).
"""

import argparse
import time

import numpy as np

from coadapt_ros.demonstrations import load_demonstrations
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.promp import ProMP, resample


def straight_line(start, goal, n_steps):
    """Joint-space line from ``start`` to ``goal``: (n_steps, d)."""
    return start + np.outer(np.linspace(0.0, 1.0, n_steps), goal - start)


def leave_one_out(demos, kin, **settings):
    """Return per-demo (promp rad, line rad, promp mm, line mm) RMSEs and the shrinkage."""
    rows, shrinkages = [], []
    for i in range(len(demos)):
        model = ProMP(**settings).fit(demos[:i] + demos[i + 1:])
        truth = resample(demos[i], model.n_steps)
        predicted = model.condition(truth[0], truth[-1]).mean()
        line = straight_line(truth[0], truth[-1], model.n_steps)
        tool = kin.fk(truth)
        rows.append([np.sqrt(np.mean((predicted - truth) ** 2)),
                     np.sqrt(np.mean((line - truth) ** 2)),
                     1e3 * np.sqrt(np.mean(np.sum((kin.fk(predicted) - tool) ** 2, axis=1))),
                     1e3 * np.sqrt(np.mean(np.sum((kin.fk(line) - tool) ** 2, axis=1)))])
        shrinkages.append(model.shrinkage_used)
    return np.array(rows), float(np.mean(shrinkages))


def best_of(func, repeats, number):
    """Return the best mean time (s) of ``number`` calls over ``repeats`` rounds."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def main(argv=None):
    """Print the leave-one-out and timing tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--demos', default=None, help='demonstration folder (default shipped)')
    args = parser.parse_args(argv)
    kin = ArmKinematics.baxter_left()
    demos = load_demonstrations(args.demos)
    print(f'## ProMP leave-one-out on {len(demos)} demonstrations '
          f'(10 basis functions, 200 steps, noise 1e-6 rad^2)\n')
    print('| model | joint RMSE mean (rad) | median | worst | tool RMSE mean (mm) '
          '| ProMP beats line |')
    print('|---|---|---|---|---|---|')
    line_rows = None
    for label, settings in (('ProMP, auto shrinkage', {}),
                            ('ProMP, no shrinkage (ML + jitter)', {'shrinkage': 0.0}),
                            ('ProMP, diagonal (shrinkage 1)', {'shrinkage': 1.0})):
        rows, shrink = leave_one_out(demos, kin, **settings)
        line_rows = rows
        wins = int(np.sum(rows[:, 0] < rows[:, 1]))
        name = f'{label} (mean intensity {shrink:.2f})' if not settings else label
        print(f'| {name} | {rows[:, 0].mean():.4f} | {np.median(rows[:, 0]):.4f} | '
              f'{rows[:, 0].max():.4f} | {rows[:, 2].mean():.1f} | {wins}/{len(rows)} |')
    print(f'| straight joint-space line | {line_rows[:, 1].mean():.4f} | '
          f'{np.median(line_rows[:, 1]):.4f} | {line_rows[:, 1].max():.4f} | '
          f'{line_rows[:, 3].mean():.1f} | - |')

    fifty = [demos[i % len(demos)] for i in range(50)]
    model = ProMP().fit(fifty)
    start, goal = resample(demos[0], 200)[[0, -1]]
    fit_s = best_of(lambda: ProMP().fit(fifty), repeats=5, number=3)
    cond_s = best_of(lambda: model.condition(start, goal), repeats=5, number=300)
    conditioned = model.condition(start, goal)

    def condition_and_read():
        out = model.condition(start, goal)
        return out.mean(), out.variance()

    full_s = best_of(condition_and_read, repeats=5, number=300)
    mean_s = best_of(conditioned.mean, repeats=5, number=1000)
    var_s = best_of(conditioned.variance, repeats=5, number=1000)
    print('\n## ProMP timing (best of 5 rounds)\n')
    print('| operation | time | target |')
    print('|---|---|---|')
    print(f'| fit, 50 demonstrations (lengths {min(len(d) for d in fifty)}-'
          f'{max(len(d) for d in fifty)} samples) | {1e3 * fit_s:.1f} ms | < 100 ms |')
    print(f'| condition on start and goal | {1e6 * cond_s:.0f} us | < 1 ms |')
    print(f'| mean() | {1e6 * mean_s:.0f} us | - |')
    print(f'| variance() | {1e6 * var_s:.0f} us | - |')
    print(f'| condition, then mean() and variance() | {1e6 * full_s:.0f} us | - |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
