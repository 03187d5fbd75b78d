"""Side by side: the adaptation package against an older single-module adaptation, one process.

Run: ``.venv/bin/python bench/compare_adaptation_refactor.py [--old PATH | --rev REV]
[--scenes 12] [--repeat 3] [--slsqp-scenes 2]``.

The older code is ``git show REV:coadapt_ros/adaptation.py`` (default ``8960542``, the last
single module; or a file given with ``--old``), imported as a module of its own beside
:mod:`coadapt_ros.adaptation`; settings added since (:data:`ADDED_SINCE`) are set so that
both solve the same problem. Both solve the bench scenes of ``bench/bench_adaptation.py`` (the
shipped scenarios, the first ``--scenes`` random ones, the paper's four scenes and the
link-collision scenes) with the bench's solver rows (``--solvers``), interleaved (old, new,
new, old, ... ``--repeat`` times per scene and row; the fastest run counts). Prints the largest
trajectory and reward differences over the scenes where neither run reached its time limit,
and, per row, the median times and their ratio. The solver differs from the single module's
(the certificate covers body rows, degenerate QPs are polished by active-set rounds, a
rejected step shrinks the trust region below itself, six body slots and three spheres per
rigid body), so the differences are not 0 even on its problem: what this compares is time.
"""

import argparse
import importlib.util
import os
import subprocess
import tempfile
import time

import numpy as np

from coadapt_ros import adaptation as new
from coadapt_ros.demonstrations import load_demonstrations
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.promp import ProMP


def _module(name, path):
    """Import the Python file ``path`` as a module called ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench = _module('bench_adaptation', os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 'bench_adaptation.py'))


def load_old(path, rev):
    """Import the older adaptation module from ``path`` or from git revision ``rev``."""
    if path is None:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        text = subprocess.run(['git', 'show', f'{rev}:coadapt_ros/adaptation.py'], cwd=root,
                              check=True, capture_output=True, text=True).stdout
        handle = tempfile.NamedTemporaryFile('w', suffix='_old_adaptation.py', delete=False)
        with handle:
            handle.write(text)
        path = handle.name
    return _module('old_adaptation', path)


#: Settings the package has and the single module had not, at the values that pose its problem
#: (no segment rows, no end ramp), so that both solve the same problem.
ADDED_SINCE = {'segment_rows': False, 'end_ramp': 0.0}


def configs(module, time_limit=None, older=None):
    """Return the bench's solver rows as configs of ``module`` (maybe another time limit).

    Fields ``module`` lacks are left out; with ``older`` (the other module), the fields of
    :data:`ADDED_SINCE` that it lacks take the values that pose its problem.
    """
    known = module.AdaptationConfig.__dataclass_fields__
    rows = {}
    for name, config in bench.SOLVERS.items():
        fields = {f: getattr(config, f) for f in config.__dataclass_fields__ if f in known}
        if older is not None:
            fields.update({f: value for f, value in ADDED_SINCE.items()
                           if f in known and f not in older.AdaptationConfig.__dataclass_fields__})
        if time_limit is not None:
            fields['time_limit'] = time_limit
        rows[name] = module.AdaptationConfig(**fields)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--old', default=None, help='path of the older adaptation.py')
    parser.add_argument('--rev', default='8960542', help='git revision of the older module')
    parser.add_argument('--scenes', type=int, default=12, help='random bench scenes')
    parser.add_argument('--repeat', type=int, default=3, help='interleaved runs per scene')
    parser.add_argument('--slsqp-scenes', type=int, default=1,
                        help='scenes the slow SLSQP reference solves')
    parser.add_argument('--time-limit', type=float, default=None,
                        help='time_limit (s) of every row (default: the bench\'s); a run '
                        'that reaches it depends on the machine\'s speed, not on the code')
    parser.add_argument('--solvers', default='', help='only rows whose name contains this')
    parser.add_argument('--skip', default=None, help='no rows whose name contains this')
    args = parser.parse_args()
    old = load_old(args.old, args.rev)
    kin = ArmKinematics.baxter_left()
    promp = ProMP().fit(load_demonstrations())
    scenes = list(bench.tasks(kin, promp, args.scenes))
    paper = list(bench.paper_scenes(kin))
    scenes += paper + list(bench.arm_scenes(kin, paper + scenes[2:5]))
    rows = {name: (configs(old, args.time_limit)[name],
                   configs(new, args.time_limit, older=old)[name])
            for name in bench.SOLVERS
            if args.solvers in name and not (args.skip and args.skip in name)}
    for old_config, new_config in rows.values():   # warm-up: imports, first OSQP setups
        if old_config.solver == 'osqp':
            task = scenes[0]
            old.adapt(task[2], task[3], task[1], task[4], kin, old_config)
            new.adapt(task[2], task[3], task[1], task[4], kin, new_config)
    print(f'{len(scenes)} bench scenes; old: git {args.rev if args.old is None else args.old}; '
          f'fastest of {args.repeat} interleaved runs')
    print()
    print('| solver | scenes | max abs trajectory diff (rad) | max abs reward diff '
          '| same status | timed out | old median (ms) | new median (ms) | new / old '
          '| old median CPU (ms) | new median CPU (ms) | new / old CPU |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    for name, (old_config, new_config) in rows.items():
        count = args.slsqp_scenes if old_config.solver == 'slsqp' else len(scenes)
        if not count:
            continue
        worst_y = worst_r = 0.0
        same = timed_out = 0
        times = {'old': [], 'new': []}
        cpus = {'old': [], 'new': []}
        differing = []
        for label, scene, y_D, var_D, weights in scenes[:count]:
            best = {'old': np.inf, 'new': np.inf}
            cpu = {'old': np.inf, 'new': np.inf}
            results = {}
            for repeat in range(args.repeat):
                runs = (('old', old, old_config), ('new', new, new_config))
                for label, module, config in runs[::1 if repeat % 2 == 0 else -1]:
                    started = time.process_time()
                    result = module.adapt(y_D, var_D, scene, weights, kin, config)
                    cpu[label] = min(cpu[label], time.process_time() - started)
                    best[label] = min(best[label], result.total_time)
                    results[label] = result
            a, b = results['old'], results['new']
            for label in best:
                times[label].append(best[label] * 1e3)
                cpus[label].append(cpu[label] * 1e3)
            if 'time_limit' in (a.status, b.status):
                timed_out += 1   # where the clock stopped it: not comparable
                continue
            diff = float(np.max(np.abs(a.trajectory - b.trajectory)))
            if diff > 1e-9:
                differing.append(f'{label} ({a.status}/{a.mode} vs {b.status}/{b.mode})')
            worst_y = max(worst_y, diff)
            worst_r = max(worst_r, abs(a.reward - b.reward))
            same += (a.status, a.success, a.mode) == (b.status, b.success, b.mode)
        old_ms, new_ms = np.median(times['old']), np.median(times['new'])
        old_cpu, new_cpu = np.median(cpus['old']), np.median(cpus['new'])
        print(f'| {name} | {count} | {worst_y:.1e} | {worst_r:.1e} | {same}/{count - timed_out} '
              f'| {timed_out} | {old_ms:.1f} | {new_ms:.1f} | {new_ms / old_ms:.3f} '
              f'| {old_cpu:.1f} | {new_cpu:.1f} | {new_cpu / old_cpu:.3f} |')
        if differing:   # e.g. a whole-trajectory fallback that the clock cut short
            print(f'|   differing: {"; ".join(differing)} | | | | | | | | | | | |')


if __name__ == '__main__':
    main()
