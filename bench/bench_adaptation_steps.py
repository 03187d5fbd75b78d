"""Benchmark: whole-arm adaptation cost against the samples kept per MPC window (``step``).

Run: ``.venv/bin/python bench/bench_adaptation_steps.py [--scenes 10] [--steps 1,2,3,4]
[--repeat 2]``. The scenes of ``bench_adaptation.py`` (the two shipped scenarios and
``--scenes`` seeded random ones, all synthetic); each scene is solved ``--repeat`` times per
step and the fastest CPU time counts. Prints one markdown row per step: the median CPU time,
the verified successes, and how the result compares with step 1 (the scenes whose reward is
within 0.01% of step 1's, and the largest joint difference on the others).
"""

import argparse
import os
import time

import numpy as np

from bench_adaptation import tasks
from coadapt_ros.adaptation import adapt, AdaptationConfig
from coadapt_ros.demonstrations import load_demonstrations
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.promp import ProMP


def fastest(task, kin, config, repeat):
    """Return (CPU seconds of the fastest run, its result) of one scene."""
    best = None
    for _ in range(repeat):
        began = time.process_time()
        result = adapt(task[2], task[3], task[1], task[4], kin, config)
        seconds = time.process_time() - began
        if best is None or seconds < best[0]:
            best = (seconds, result)
    return best


def main():
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenes', type=int, default=10, help='random scenes (seeded)')
    parser.add_argument('--steps', default='1,2,3,4', help='comma-separated; 1 comes first')
    parser.add_argument('--repeat', type=int, default=2, help='runs per scene; the fastest')
    args = parser.parse_args()
    steps = [int(step) for step in args.steps.split(',')]
    kin = ArmKinematics.baxter_left()
    scenes = list(tasks(kin, ProMP().fit(load_demonstrations()), args.scenes))
    print(f'{len(scenes)} scenes, whole arm, CPU time, {os.cpu_count()} CPUs')
    print()
    print('| step | median CPU | verified | reward within 0.01% of step 1 | '
          'largest joint difference elsewhere (rad) |')
    print('|---|---|---|---|---|')
    reference = None
    for step in steps:
        runs = [fastest(task, kin, AdaptationConfig(step=step), args.repeat)
                for task in scenes]
        seconds = np.array([run[0] for run in runs])
        results = [run[1] for run in runs]
        verified = sum(result.success for result in results)
        if reference is None:
            reference = results
            same, apart = '–', '–'
        else:
            close = [abs(r.reward - ref.reward) <= 1e-4 * abs(ref.reward)
                     for r, ref in zip(results, reference)]
            gaps = [float(np.abs(r.trajectory - ref.trajectory).max())
                    for r, ref, ok in zip(results, reference, close) if not ok]
            same = f'{sum(close)} of {len(close)}'
            apart = f'{max(gaps):.3f}' if gaps else '–'
        print(f'| {step} | {1e3 * np.median(seconds):.0f} ms | {verified}/{len(results)} | '
              f'{same} | {apart} |', flush=True)


if __name__ == '__main__':
    main()
