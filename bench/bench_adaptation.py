"""Benchmark: movement adaptation with OSQP (MPC, whole trajectory) against the SLSQP reference.

Run: ``.venv/bin/python bench/bench_adaptation.py [--scenes 50] [--slsqp-scenes 6]
[--repeat 3] [--arm-only | --skip-arm] [--qp-solvers]``.

Scenes: the two shipped scenarios plus ``--scenes`` seeded random ones. Every imitation is the
ProMP learned from ``data/demonstrations`` conditioned on the scene's start and goal (200
samples, 10 s). Random scenes draw a table-top transfer (start x in [0.6, 0.9], y in [0.4,
0.65]; goal y in [-0.05, 0.1]; tool 2 cm above the table), one to three obstacles on the
imitation path (so it collides) and, for half of them, random response weights inside box C
(the other half keep the paper's initial weights). SLSQP, far slower, runs on the first
``--slsqp-scenes`` scenes only; speed and objective ratios are paired on that subset. The
row "OSQP for every QP" turns the active-set rounds off (``active_set_rounds=0``), to show
what they save; the row "samples only" plans without the chord rows and the end ramp (no
segment rows, full speed allowed at the ends), judged by the same verification (which checks
the chords between the samples).
Every solver runs each scene ``--repeat`` times back to back, and its time for the scene is
the fastest run (the usual way to time code on a shared machine: slower runs measure waiting
for a core); the median over all runs is printed too. Prints markdown tables.

Whole arm. Every row but "tool only" keeps each collision sphere of the arm out of the
objects' bodies (``whole_arm``, the default; random objects get the default body, 0.75 d_k,
and tasks whose start or goal already puts a link in a body are drawn again); the "tool
only" row is the paper's constraints alone, in the same process, for the cost of the
whole-arm rows (without the whole-trajectory fallback: the verification checks the whole arm,
so the tool-only plans it rejects would otherwise add fallback runs, also rejected, to the
cost of the paper's planner). Then the paper's four scenes (the demo's: both scenarios,
training and new situation, bodies 0.1 m and 0.07 m) and scenes where a tool-only plan makes
a link collide (an object where the wrist passes, one beside the forearm, a tall object
beside the path) are solved tool-only and whole-arm side by side: success, tool clearance,
body clearance and the clearance of the link skeleton (joint origins joined by segments).

The whole-arm tables give, per scene, the path that solved it (the guided MPC, or the
whole-trajectory fallback), the time of each stage (the coarse guide, the MPC, an unguided
MPC, the whole trajectory) and the reward's gap to the whole-trajectory optimum
(``mode='whole'``); ``--qp-solvers`` adds the QP solvers side by side on the paper and link
scenes (the MPC windows' DAQP against the hand-written active-set rounds; the whole
trajectory's ADMM against Clarabel), and the random scenes' first row is listed per scene.

``bench/compare_adaptation_refactor.py`` runs these scenes and rows side by side against the
single-module adaptation of a git revision (the same numbers, and the time of each).
"""

import argparse
import os
import time

import numpy as np

from coadapt_ros.adaptation import adapt, AdaptationConfig, body_check
from coadapt_ros.demonstrations import load_demonstrations
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.promp import ProMP
from coadapt_ros.rewards import RewardWeights
from coadapt_ros.scene import load_scenario, Obstacle, Scene

SOLVERS = {
    'OSQP-MPC (step 1)': AdaptationConfig(),
    'OSQP-MPC (step 1, tool only: whole_arm=False, whole_fallback=False)': AdaptationConfig(
        whole_arm=False, whole_fallback=False),
    'OSQP-MPC (step 1, OSQP for every QP)': AdaptationConfig(active_set_rounds=0),
    'OSQP-MPC (step 1, samples only: segment_rows=False, end_ramp=0)': AdaptationConfig(
        segment_rows=False, end_ramp=0.0),
    'OSQP-MPC (step = T_p)': AdaptationConfig(step=11),
    'OSQP whole trajectory': AdaptationConfig(mode='whole'),
    'SLSQP-MPC (step 1, reference)': AdaptationConfig(solver='slsqp', time_limit=600.0),
}
REFERENCE = 'SLSQP-MPC (step 1, reference)'
KINDS = ('bowl', 'cup', 'duck')


def ends_in_a_body(y_D, scene, kin):
    """Return whether the start or the goal puts a link in an object's body (each alone)."""
    return any(body_check(y_D[[t]], scene, kin).problems for t in (0, -1))


def random_task(kin, promp, rng):
    """Return (name, scene, y_D, var_D, weights) of one random collision scene, or None."""
    # ends 3 cm above the table, as in the shipped scenarios: 1 cm above the 2 cm table margin
    start_xyz = [rng.uniform(0.6, 0.9), rng.uniform(0.4, 0.65), -0.07]
    goal_xyz = [rng.uniform(0.6, 0.9), rng.uniform(-0.05, 0.1), -0.07]
    rest = np.array([-0.6, -0.3, -0.1, 0.9, 0.1, 0.95, 0.0])
    start, ok_start = kin.inverse(np.array(start_xyz), rest, tool_axis=(0, 0, -1))
    goal, ok_goal = kin.inverse(np.array(goal_xyz), start, tool_axis=(0, 0, -1))
    if not (ok_start and ok_goal):
        return None
    margin = 0.05  # IK solutions pressed against a joint limit make poor tasks
    if not np.all(kin.within_limits(np.array([start, goal]) + margin)
                  & kin.within_limits(np.array([start, goal]) - margin)):
        return None
    conditioned = promp.condition(start, goal)
    y_D, var_D = conditioned.mean(), conditioned.variance()
    path = kin.fk(y_D)
    obstacles = []
    for _ in range(rng.integers(1, 4)):
        t = int(rng.uniform(0.3, 0.7) * len(path))
        radius = rng.uniform(0.06, 0.13)
        offset = rng.normal(0.0, 0.4 * radius, 3)
        center = path[t] + offset
        center[2] = max(center[2], -0.1)
        ends = np.linalg.norm(path[[0, -1]] - center, axis=1)
        if np.all(ends > radius + 0.02):
            obstacles.append(Obstacle(center, radius, KINDS[rng.integers(len(KINDS))]))
    if not obstacles:
        return None
    scene = Scene(obstacles=tuple(obstacles), manipulated='leaking_bottle')
    if ends_in_a_body(y_D, scene, kin):
        return None   # a link of the start or goal in a body: no feasible trajectory
    weights = RewardWeights.initial(scene.obstacle_kinds())
    if rng.random() < 0.5:
        blocks = {kind: np.concatenate([[rng.uniform(0, 20)], rng.uniform(-50, 50, 3)])
                  for kind in scene.obstacle_kinds()}
        weights = RewardWeights(weights.w_D, weights.w_C, blocks, rng.uniform(0, 10),
                                rng.uniform(0, 10))
    return 'random', scene, y_D, var_D, weights


def tasks(kin, promp, count, seed=7):
    """Yield (name, scene, y_D, var_D, weights): the shipped scenarios, then random ones."""
    for name in ('leaking_bottle_bowl', 'knife_duck'):
        scene, start, goal = load_scenario(name)
        conditioned = promp.condition(start, goal)
        yield (name, scene, conditioned.mean(), conditioned.variance(),
               RewardWeights.initial(scene.obstacle_kinds()))
    rng = np.random.default_rng(seed)
    made = 0
    while made < count:
        task = random_task(kin, promp, rng)
        if task is not None:
            made += 1
            yield (f'random {made}',) + task[1:]


def paper_scenes(kin):
    """Yield (name, scene, y_D, var_D, weights): the demo's four scenes (training and new)."""
    from coadapt_ros.apps import demo

    imitation = demo.local_imitation()
    for spec in demo.scenario_specs(list(demo.SCENARIOS), kin, imitation):
        for situation in ('training', 'new'):
            scene, start, goal = spec[situation]
            y_D, var_D = imitation(start, goal)
            yield (f'{spec["name"]} ({situation})', scene, y_D, var_D,
                   RewardWeights.initial(scene.obstacle_kinds()))


def arm_scenes(kin, base_tasks):
    """Yield scenes where a tool-only plan makes a link collide, built on ``base_tasks``.

    Per task, at mid-trajectory of the imitation: a small object where the wrist (the w1
    joint) passes, the tool ~0.25 m below; an object beside the forearm (4 cm off its
    middle, level with it); a tall object (a column of spheres 8 cm apart from the table up
    to the forearm's height) 5 cm beside the forearm's middle.
    """
    for name, scene, y_D, var_D, _ in base_tasks:
        t = y_D.shape[0] // 2
        joints = kin.skeleton(y_D[t])
        forearm = 0.5 * (joints[3] + joints[5])          # the e1 and w1 joint origins
        along = joints[5] - joints[3]
        side = np.cross(along, [0.0, 0.0, 1.0])
        side /= max(np.linalg.norm(side), 1e-9)
        table = scene.table.surface_height
        made = {
            'wrist over the path': [Obstacle(joints[5], 0.06, 'cup', body_radius=0.04)],
            'beside the forearm': [Obstacle(forearm + 0.04 * side, 0.06, 'cup',
                                            body_radius=0.045)],
            'tall object beside': [Obstacle(np.r_[forearm[:2] + 0.05 * side[:2], z], 0.06,
                                            'bottle', body_radius=0.045)
                                   for z in np.arange(table + 0.05, forearm[2] + 0.03, 0.08)],
        }
        for label, obstacles in made.items():
            moved = scene.with_obstacles(obstacles)
            if ends_in_a_body(y_D, moved, kin):
                continue   # the start or goal already touches it
            yield (f'{name}: {label}', moved, y_D, var_D,
                   RewardWeights.initial(moved.obstacle_kinds()))


def skeleton_clearance(kin, trajectory, scene):
    """Return the smallest distance (m) of the link skeleton to an object's body surface."""
    if not scene.obstacles:
        return float('inf')
    joints = kin.skeleton(trajectory)                                   # (T, n + 1, 3)
    share = np.linspace(0.0, 1.0, 21)[:, None, None, None]
    points = joints[None, :, :-1] * (1 - share) + joints[None, :, 1:] * share
    centers, _ = scene.obstacle_arrays()
    dist = np.linalg.norm(points[..., None, :] - centers, axis=-1) - scene.body_radii()
    return float(dist.min())


def path_and_stages(result):
    """Return the path that solved a result and its stage times (ms, as text).

    The path: 'mpc' (guided), 'mpc unguided' (after a guided run that did not verify),
    'whole fallback', 'whole' (``mode='whole'``) or 'none' (unverified).
    """
    stages_run = result.stage_times
    if not result.success:
        path = 'none'
    elif result.mode == 'whole':
        path = 'whole fallback' if 'mpc' in stages_run else 'whole'
    else:
        path = 'mpc unguided' if 'mpc unguided' in stages_run else 'mpc'
    stages = ' + '.join(f'{name} {seconds * 1e3:.0f}'
                        for name, seconds in result.stage_times.items())
    return path, stages


def side_by_side(kin, tasks_list, repeat):
    """Print tool-only against whole-arm for each scene; return the whole-arm times (s).

    The whole-arm columns add the path that solved the scene, the time of each stage, the
    reward and its gap to the whole-trajectory optimum (``mode='whole'``, where verified).
    """
    print('| scene | tool only: success | tool clearance (m) | body clearance (m) '
          '| whole arm: success | tool clearance (m) | body clearance (m) '
          '| skeleton clearance (m) | lowest link above table (m) | whole-arm time (ms) '
          '| path | stages (ms) | reward | whole-trajectory optimum | gap (%) |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|')
    times, successes, gaps, fallbacks = [], [], [], 0
    for label, scene, y_D, var_D, weights in tasks_list:
        row = [label]
        for whole in (False, True):
            config = AdaptationConfig(whole_arm=whole)
            runs = [adapt(y_D, var_D, scene, weights, kin, config) for _ in range(repeat)]
            result = min(runs, key=lambda run: run.total_time)
            tool = min(result.min_clearance.values(), default=float('inf'))
            row += ['yes' if result.success else f'no ({result.status})', f'{tool:+.4f}',
                    f'{result.body_clearance:+.4f}']
            if whole:
                optimum = adapt(y_D, var_D, scene, weights, kin,
                                AdaptationConfig(mode='whole', time_limit=60.0))
                path, stages = path_and_stages(result)
                gap = (100 * (result.reward - optimum.reward) / abs(optimum.reward)
                       if optimum.success else float('nan'))
                row += [f'{skeleton_clearance(kin, result.trajectory, scene):+.4f}',
                        f'{result.body_table_clearance:+.4f}',
                        f'{result.total_time * 1e3:.0f}', path, stages,
                        f'{result.reward:.3f}',
                        f'{optimum.reward:.3f}' if optimum.success else 'unverified',
                        f'{gap:+.2f}']
                times.append(result.total_time)
                successes.append(result.success)
                gaps.append(gap)
                fallbacks += path == 'whole fallback'
        print('| ' + ' | '.join(row) + ' |')
    print()
    print(f'Whole arm: {sum(successes)}/{len(successes)} verified; median adapt '
          f'{np.median(times) * 1e3:.0f} ms, max {np.max(times) * 1e3:.0f} ms (fastest of '
          f'{repeat} runs each); {fallbacks} solved by the whole-trajectory fallback; largest '
          f'reward gap to the whole-trajectory optimum {np.nanmin(gaps):+.2f}%.')
    print()
    return times


class _QPTimer:
    """Add up the wall time of a QP solver class's ``solve`` calls (patched in place)."""

    def __init__(self, cls):
        self.cls, self.seconds, self.calls = cls, 0.0, 0
        self._solve = cls.solve
        timer = self

        def timed(solver, *args, **kwargs):
            tic = time.perf_counter()
            try:
                return timer._solve(solver, *args, **kwargs)
            finally:
                timer.seconds += time.perf_counter() - tic
                timer.calls += 1

        cls.solve = timed

    def take(self):
        """Return (seconds, calls) since the last take, and reset them."""
        found = (self.seconds, self.calls)
        self.seconds, self.calls = 0.0, 0
        return found


def qp_solver_tables(kin, tasks_list, repeat):
    """Print the QP solvers side by side on the same scenes (times: fastest of ``repeat``).

    The MPC windows' first solver, DAQP against the hand-written active-set rounds
    (``window_qp_solver``), on the receding horizon; and the whole trajectory's QP solver,
    OSQP's ADMM against Clarabel's interior point (``whole_qp_solver``), on ``mode='whole'``
    and on the coarse guide (``guide_samples`` samples). Each pair runs interleaved, scene by
    scene, in one process.
    """
    from coadapt_ros.adaptation import qp_solvers

    timers = {cls: _QPTimer(cls) for cls in (qp_solvers.ActiveSetRounds, qp_solvers.DAQPSolver,
                                             qp_solvers.OSQPSolver, qp_solvers.ClarabelSolver)}
    pairs = {
        'window QP (MPC)': [('ours: active-set rounds', AdaptationConfig(
            window_qp_solver='active_set')), ('DAQP', AdaptationConfig(window_qp_solver='daqp'))],
        'whole-trajectory QP (mode=whole)': [
            ('OSQP (ADMM)', AdaptationConfig(mode='whole', whole_qp_solver='osqp',
                                             time_limit=60.0)),
            ('Clarabel', AdaptationConfig(mode='whole', whole_qp_solver='clarabel',
                                          time_limit=60.0))],
    }
    for title, rows in pairs.items():
        print(f'QP solvers side by side, {title}: adapt time (ms), time inside the named '
              'solver (ms) and its QPs, OSQP after it (ms) where it left a QP to OSQP; '
              f'fastest of {repeat} runs.')
        print()
        header = ' | '.join(f'{name}: adapt | solver (QPs) | OSQP after | verified'
                            for name, _ in rows)
        print(f'| scene | {header} |')
        print('|---|' + '---|---|---|---|' * len(rows))
        totals = {name: [] for name, _ in rows}
        for label, scene, y_D, var_D, weights in tasks_list:
            cells = [label]
            for name, config in rows:
                best = None
                for _ in range(repeat):
                    for timer in timers.values():
                        timer.take()
                    result = adapt(y_D, var_D, scene, weights, kin, config)
                    taken = {cls: timer.take() for cls, timer in timers.items()}
                    if best is None or result.total_time < best[0].total_time:
                        best = (result, taken)
                result, taken = best
                solver = next(cls for cls in (qp_solvers.DAQPSolver, qp_solvers.ActiveSetRounds,
                                              qp_solvers.ClarabelSolver, qp_solvers.OSQPSolver)
                              if taken[cls][1])
                seconds, calls = taken[solver]
                after = taken[qp_solvers.OSQPSolver][0] if solver is not qp_solvers.OSQPSolver \
                    else 0.0
                cells += [f'{result.total_time * 1e3:.0f}', f'{seconds * 1e3:.0f} ({calls})',
                          f'{after * 1e3:.0f}', 'yes' if result.success else 'no']
                totals[name].append((result.total_time, seconds + after))
            print('| ' + ' | '.join(cells) + ' |')
        print()
        for name, values in totals.items():
            adapt_ms = np.median([v[0] for v in values]) * 1e3
            qp_ms = np.median([v[1] for v in values]) * 1e3
            print(f'- {name}: median adapt {adapt_ms:.0f} ms, median QP time {qp_ms:.0f} ms')
        print()
    for timer in timers.values():
        timer.cls.solve = timer._solve


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else float('nan')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenes', type=int, default=50, help='random scenes (seeded)')
    parser.add_argument('--slsqp-scenes', type=int, default=6,
                        help='scenes (from the first) that the slow SLSQP reference solves')
    parser.add_argument('--repeat', type=int, default=3,
                        help='runs per scene and solver; the fastest counts')
    parser.add_argument('--solvers', default='',
                        help='only the solver rows whose name contains this text (e.g. '
                        '"step 1": the step-1 rows, tool only, OSQP-only and SLSQP)')
    parser.add_argument('--arm-only', action='store_true',
                        help='only the whole-arm tables (paper scenes and link-collision '
                        'scenes), not the solver comparison')
    parser.add_argument('--skip-arm', action='store_true',
                        help='only the solver comparison on the random scenes')
    parser.add_argument('--qp-solvers', action='store_true',
                        help='also the QP solvers side by side on the paper and link scenes: '
                        'DAQP against the active-set rounds, ADMM against Clarabel')
    args = parser.parse_args()
    kin = ArmKinematics.baxter_left()
    promp = ProMP().fit(load_demonstrations())
    all_tasks = list(tasks(kin, promp, args.scenes))
    paper = list(paper_scenes(kin))
    adapt(*paper[0][2:4], paper[0][1], paper[0][4], kin)   # warm-up
    if not args.skip_arm:
        print(f'The paper\'s four scenes (bodies: bowl 0.1 m, duck 0.07 m), tool only against '
              f'whole arm. {os.cpu_count()} CPUs.')
        print()
        side_by_side(kin, paper, args.repeat)
        print('Scenes where a tool-only plan makes a link collide (on the paper\'s scenes and '
              'the first random ones):')
        print()
        link_scenes = list(arm_scenes(kin, paper + all_tasks[2:5]))
        side_by_side(kin, link_scenes, args.repeat)
        if args.qp_solvers:
            qp_solver_tables(kin, paper + link_scenes, args.repeat)
    if args.arm_only:
        return
    solvers = {name: config for name, config in SOLVERS.items() if args.solvers in name}
    for name, config in solvers.items():  # warm-up: imports, first OSQP setups
        if name != REFERENCE:
            adapt(*all_tasks[0][2:4], all_tasks[0][1], all_tasks[0][4], kin, config)
    records = {name: [] for name in solvers}
    first_row, per_scene = next(iter(solvers), None), []
    for index, (label, scene, y_D, var_D, weights) in enumerate(all_tasks):
        for name, config in solvers.items():
            if name == REFERENCE and index >= args.slsqp_scenes:
                continue
            runs, cpus = [], []
            for _ in range(args.repeat):
                cpu = time.process_time()
                runs.append(adapt(y_D, var_D, scene, weights, kin, config))
                cpus.append(time.process_time() - cpu)
            result = min(runs, key=lambda run: run.total_time)  # the same result: deterministic
            if name == first_row:
                path, stages = path_and_stages(result)
                per_scene.append(f'| {label} | {"yes" if result.success else result.status} '
                                 f'| {path} | {result.total_time * 1e3:.0f} | {stages} |')
            records[name].append(dict(task=index, label=label, time=result.total_time,
                                      all_times=[run.total_time for run in runs], cpu=min(cpus),
                                      step=result.mean_step_time, reward=result.reward,
                                      success=result.success, status=result.status,
                                      windows=result.step_times.size,
                                      qps=result.qp_solves,
                                      fallback=config.mode == 'mpc' and result.mode == 'whole'))
    feasible = {r['task'] for rows in records.values() for r in rows if r['success']}
    print(f'{len(all_tasks)} scenes (2 shipped + {args.scenes} random, seed 7), T = 200; '
          f'{len(feasible)} with a verified solution from some solver; SLSQP on the first '
          f'{min(args.slsqp_scenes, len(all_tasks))}. {os.cpu_count()} CPUs; times: fastest of '
          f'{args.repeat} runs per scene (CPU time: this process only).')
    print()
    print('| solver | scenes | median total (ms) | p95 total (ms) | median of all runs (ms) '
          '| median CPU (ms) | median per window (ms) | windows | median objective f '
          '| verified success (feasible scenes) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name, rows in records.items():
        if not rows:
            continue
        times = [r['time'] * 1e3 for r in rows]
        steps = [r['step'] * 1e3 for r in rows]
        ok = [r for r in rows if r['task'] in feasible]
        rate = sum(r['success'] for r in ok) / max(len(ok), 1)
        cpu = [r['cpu'] * 1e3 for r in rows]
        windows = int(np.median([r['windows'] for r in rows]))
        every = [t * 1e3 for r in rows for t in r['all_times']]
        print(f'| {name} | {len(rows)} | {np.median(times):.1f} | {percentile(times, 95):.1f} '
              f'| {np.median(every):.1f} | {np.median(cpu):.1f} | {np.median(steps):.2f} '
              f'| {windows} '
              f'| {np.median([r["reward"] for r in rows]):.4g} '
              f'| {100 * rate:.0f}% ({sum(r["success"] for r in ok)}/{len(ok)}) |')
    print()
    if per_scene:
        print(f'{first_row}, per scene: the path that solved it, its time and the time of '
              'each stage (ms).')
        print()
        print('| scene | verified | path | time (ms) | stages (ms) |')
        print('|---|---|---|---|---|')
        print('\n'.join(per_scene))
        print()
    reference = {r['task']: r for r in records.get(REFERENCE, [])}
    if not reference:
        return
    print(f'Paired with the reference on its {len(reference)} scenes (objective f is maximised; '
          'gap > 0: better than SLSQP):')
    print()
    print('| solver | median speed-up vs SLSQP | min speed-up | median objective gap (%) '
          '| worst objective gap (%) |')
    print('|---|---|---|---|---|')
    for name, rows in records.items():
        if name == REFERENCE:
            continue
        pairs = [(r, reference[r['task']]) for r in rows if r['task'] in reference]
        speed = [ref['time'] / r['time'] for r, ref in pairs]
        gap = [100 * (r['reward'] - ref['reward']) / max(abs(ref['reward']), 1e-9)
               for r, ref in pairs]
        print(f'| {name} | {np.median(speed):.0f}x | {np.min(speed):.0f}x '
              f'| {np.median(gap):+.3f} | {np.min(gap):+.3f} |')
    fallbacks = [(name, r) for name, rows in records.items() for r in rows if r['fallback']]
    if fallbacks:
        print()
        names = '; '.join(f'{name} on {r["label"]}' for name, r in fallbacks)
        print('Solved by the whole-trajectory fallback after the MPC failed (counted in the MPC '
              f'rows, time included): {names}')
    failures = [(name, r) for name, rows in records.items() for r in rows if not r['success']]
    if failures:
        print()
        print('Unverified results: ' + '; '.join(
            f'{name} on {r["label"]}: {r["status"]}' for name, r in failures))


if __name__ == '__main__':
    main()
