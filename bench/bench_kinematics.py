"""Benchmark: batch forward kinematics and Jacobian of 200 configurations (one trajectory).

Run: ``.venv/bin/python bench/bench_kinematics.py``. Prints a markdown table.
"""

import argparse

from _timing import best_of
from coadapt_ros.kinematics import ArmKinematics
import numpy as np


def main():
    # no options: --help says what the bench does instead of running it
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    kin = ArmKinematics.baxter_left()
    q = np.random.default_rng(0).uniform(kin.lower, kin.upper, (200, 7))
    rows = [('fk (200 x 7)', lambda: kin.fk(q)),
            ('jacobian (200 x 7)', lambda: kin.jacobian(q)),
            ('fk_and_jacobian (200 x 7)', lambda: kin.fk_and_jacobian(q)),
            ('pose (200 x 7)', lambda: kin.pose(q)),
            ('fk (1 x 7)', lambda: kin.fk(q[0]))]
    print('| call | median (ms) | best (ms) |')
    print('|---|---|---|')
    for name, fn in rows:
        fn()
        median, best = best_of(fn, 300)
        print(f'| {name} | {median * 1e3:.3f} | {best * 1e3:.3f} |')


if __name__ == '__main__':
    main()
