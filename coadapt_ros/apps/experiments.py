"""The paper's rewards-learning experiments (Section V-B), with two kinds of synthetic feedback.

Run ``coadapt-experiments --output out/experiments`` (``--quick`` for a short smoke run). It
writes PNG plots, ``summary.md`` (the table below) and ``results.json``.

Two kinds of feedback (:data:`FEEDBACK_KINDS`): the simulated user (alpha-informative, drawn
from the reward model under hidden weights, :mod:`coadapt_ros.synthetic.simulated_user`) and
human-like corrections (waypoints around or above the object, another arm posture, rests and uneven
timing; no reward model, :mod:`coadapt_ros.synthetic.human_corrections`) in the same user's manner.

1. Learning curves under a fixed feedback (the paper's Fig. 5b): the user gives one feedback
   ``ybar`` for the adaptation under the initial weights; the robot then adapts and updates
   against that same ``ybar`` ten times, recording ``e(i) = (1/T) sum ||ybar - y^(i)||^2``
   over all 7 joints and over the paper's s0, s1, e0 (:data:`CURVES`: the simulated user on
   the leaking bottle, human-like corrections on both scenarios).
2. Leaking bottle: the imitation collides with the bowl, the initial weights clear it by going
   above; the user (go around bowls) gives up to ``--feedbacks`` feedbacks on training
   situations; the learned weights are tested on held-out situations.
3. Knife: the same with a duck toy and a user who wants the knife above it.

Held-out situations (``--situations``, seeded) move the start, the goal and the obstacle. For
each, before and after learning: the share of adaptations that are verified collision-free
(exact forward kinematics) *and* follow the user's manner (decided geometrically, see
:func:`coadapt_ros.synthetic.simulated_user.follows_manner`); the regret ``f*(y*) - f*(y)`` under
the true weights, summed over situations and normalised by the initial regret; and ``cos(w, w*)``.
Success is reported after the first correction and after all of them. Every (feedback kind,
rule) pair of :data:`RUNS` runs on the same situations: ``checked`` (the default: the paper's
direction in each feature's units, its length re-adapted) and ``paper`` (Algorithm 1), see
:mod:`coadapt_ros.learning`.
"""

import argparse
import json
from pathlib import Path
import sys
import tempfile
import time
import zlib

import numpy as np

from coadapt_ros import learning, rewards
from coadapt_ros.synthetic import simulated_user
from coadapt_ros.util.jsonable import to_plain
from coadapt_ros.learning import CoactiveLearner, WeightStore

from coadapt_ros.apps.experiment_pipeline import (  # noqa: F401 (the experiments' public names)
    evaluate, EXPERIMENTS, held_out_situations, OFFSET_SPREAD, ORACLE_TIME_LIMIT, Pipeline,
    promp_imitation, weight_cosines)


# --------------------------------------------------------------------------- experiments
#: Joints of the paper's Fig. 5b after its first point (s0, s1, e0; see the README).
PAPER_JOINTS = (0, 1, 2)
#: Feedback kinds: the simulated user (alpha-informative, from the reward model) and the
#: human-like corrections of :mod:`coadapt_ros.synthetic.human_corrections` (no reward model).
FEEDBACK_KINDS = ('simulated', 'human')


def error_3(feedback, adapted):
    """Return e over the paper's three joints s0, s1, e0 only (rad^2)."""
    diff = np.asarray(feedback)[:, PAPER_JOINTS] - np.asarray(adapted)[:, PAPER_JOINTS]
    return float(np.mean(np.sum(diff ** 2, axis=1)))


#: Keyword arguments of :class:`CoactiveLearner` that the experiments' checked learners get on
#: top of the defaults (empty: the defaults; the benches set it to compare settings).
LEARNER_OPTIONS = {}


def learner_option(pair):
    """Return a ``key=value`` string as ``(key, value)`` for :data:`LEARNER_OPTIONS`.

    The value is read as YAML; the benches' ``--option`` type (``dict`` of the pairs).
    Raises ValueError naming a pair without ``=`` or without a key.
    """
    import yaml   # late: only the benches' command lines need it
    key, sep, value = pair.partition('=')
    if not sep or not key:
        raise ValueError(f'a learner option needs key=value, got {pair!r}')
    return key, yaml.safe_load(value)


def make_learner(pipeline, store, rule):
    """Return a CoactiveLearner whose checked rule re-adapts through ``pipeline``.

    A checked learner also gets :data:`LEARNER_OPTIONS`.
    """
    options = dict(LEARNER_OPTIONS) if rule == 'checked' else {}
    return CoactiveLearner(store, rule=rule, adapter=pipeline.learner_adapter, **options)


def correction(kind, pipeline, user, y, situation, rng, person=0):
    """Return one feedback trajectory (T, 7) of ``kind`` for the robot's ``y``, or None.

    ``'simulated'``: the simulated user's (None when it is satisfied); ``'human'``: a
    human-like correction in the user's manner, resampled with its ends eased onto the
    robot's; ``person`` (a seed) and the task draw the posture they hold, the same in every
    situation of the task (:func:`coadapt_ros.synthetic.human_corrections.person_posture`).
    """
    if kind == 'simulated':
        return user.feedback(y, situation.y_D, situation.var_D, situation.scene,
                             pipeline.kin).trajectory
    from coadapt_ros.synthetic import human_corrections
    context = user.context(situation.scene)
    task = zlib.crc32(situation.scene.manipulated.encode())
    posture = human_corrections.person_posture(np.random.default_rng([person, task]))
    return human_corrections.human_correction(
        y, situation.scene, pipeline.kin, context.manner, rng=rng,
        kinds=context.obstacle_kinds, posture=posture).prepared


def learning_curve(pipeline, user, situation, rule, iterations, folder, kind='simulated',
                   rng=None, feedback=None, person=0):
    """Return e(0..iterations) under one fixed feedback (the paper's Fig. 5b protocol).

    ``errors`` are over the 7 joints, ``errors_3`` over s0, s1 and e0; ``rises`` the increase
    of e (7 joints) of each update as a share of e(0) (negative: it fell). The curve ends at
    the last verified adaptation: an update whose re-adaptation fails (the robot would not
    move) or that the learner refuses stops it (``stopped``: the update, why, the status).
    The fixed feedback is ``kind``'s :func:`correction` of the first adaptation, or
    ``feedback`` (T, 7) if given (e.g. a recorded one, prepared with the situation's ends:
    :func:`coadapt_ros.synthetic.human_corrections.prepare`; ``user`` and ``rng`` are then unused);
    ``person`` as in :func:`correction`.
    """
    store = WeightStore(Path(folder) / f'curve_{kind}_{situation.scene.manipulated}_{rule}_'
                        f'T{len(situation.y_D)}.yaml')
    learner = make_learner(pipeline, store, rule)
    y = pipeline.adapt(situation, learner.weights_for(situation.scene))
    if feedback is None:
        fixed = correction(kind, pipeline, user, y, situation, rng, person)
    else:
        fixed = rewards.check_trajectory(feedback, 'feedback', len(y))
    if fixed is None:
        raise RuntimeError('the user is satisfied with the initial adaptation: no curve')
    errors, errors_3, clipped, largest, adaptations, stopped = [], [], [], [], [], None
    for i in range(iterations + 1):
        errors.append(learning.learning_error(fixed, y))
        errors_3.append(error_3(fixed, y))
        if i == iterations:
            break
        try:
            _, report = learner.update(y, fixed, situation.y_D, situation.var_D,
                                       situation.scene, pipeline.kin)
        except ValueError as error:  # the adaptation failed (e.g. missed the goal)
            stopped = {'iteration': i, 'reason': str(error),
                       'adaptation_status': pipeline.last_status}
            break
        kinds = report.obstacle_kinds
        width = (report.new_weights.upper_bounds(kinds)
                 - report.new_weights.lower_bounds(kinds))
        change = report.new_weights.vector(kinds) - report.old_weights.vector(kinds)
        clipped.append(report.clipped)
        largest.append(float(np.max(np.abs(change) / width)))
        adaptations.append(report.adaptations)
        result = pipeline.result(situation.y_D, situation.var_D, situation.scene,
                                 learner.weights_for(situation.scene), pipeline.kin)
        if not getattr(result, 'success', True):   # a custom adapter gives a bare trajectory
            stopped = {'iteration': i + 1, 'reason': f'the adaptation after update {i + 1} '
                       f'failed: {result.reason}', 'adaptation_status': result.status}
            break   # e of a trajectory the robot would not run is no point of the curve
        y = pipeline.trajectory(result)
    rises = (np.diff(errors) / errors[0]).tolist() if errors[0] > 0 else []
    return {'errors': errors, 'errors_3': errors_3,
            'ratio': errors[-1] / errors[0] if errors[0] > 0 else 0.0,
            'feedback': fixed, 'clipped': clipped, 'largest_step': largest,
            'adaptations': adaptations, 'largest_rise': max(rises) if rises else 0.0,
            'stopped': stopped}


def recorded_learning_curve(pipeline, situation, times, joints, rule, iterations, folder):
    """Return the statistics and the learning curve of a recorded correction.

    The recording (``times`` (N,), ``joints`` (N, 7): a person's correction in the
    situation's scene, e.g. :func:`coadapt_ros.demonstrations.load_recording`) is prepared as
    the paper's authors did (:func:`coadapt_ros.synthetic.human_corrections.prepare`: resampled to
    T, its ends replaced by the situation's start and goal) and given ``iterations`` times
    (:func:`learning_curve`).

    Returns
    -------
    statistics : dict
        :func:`coadapt_ros.synthetic.human_corrections.correction_statistics` of the recording.
    curve : dict
        As :func:`learning_curve`.
    """
    from coadapt_ros.synthetic import human_corrections
    statistics = human_corrections.correction_statistics(joints, times, situation.y_D,
                                                         situation.scene, pipeline.kin)
    feedback = human_corrections.prepare(joints, times, situation.start, situation.goal,
                                         len(situation.y_D))
    curve = learning_curve(pipeline, None, situation, rule, iterations, folder, 'recorded',
                           feedback=feedback)
    return statistics, curve


def train(pipeline, user, situations, rule, folder, name, kind='simulated', rng=None,
          checkpoints=(), person=0):
    """Give one feedback per training situation (skipped where the user is satisfied).

    Parameters
    ----------
    kind : {'simulated', 'human'}
        Who corrects (see :func:`correction`).
    checkpoints : iterable of int
        After this many training situations, the weights are copied into ``snapshots``.
    person : int
        Seed of the human-like corrector (see :func:`correction`).

    Returns
    -------
    learner : CoactiveLearner
    log : list of dict
        Per training situation: whether feedback was given, its error, alpha, clipping.
    first : dict
        Trajectories of the first training situation (for the figures).
    snapshots : dict
        Checkpoint -> {context (manipulated kind): RewardWeights of the scene}.
    """
    store = WeightStore(Path(folder) / f'{name}_{kind}_{rule}.yaml')
    learner = make_learner(pipeline, store, rule)
    log, first, snapshots = [], {}, {}
    for index, situation in enumerate(situations):
        y = pipeline.adapt(situation, learner.weights_for(situation.scene))
        status = pipeline.last_status
        try:
            regret = (user.feedback(y, situation.y_D, situation.var_D, situation.scene,
                                    pipeline.kin) if kind == 'simulated' else None)
            feedback = (regret.trajectory if regret is not None
                        else correction(kind, pipeline, user, y, situation, rng, person))
            if index == 0:
                first = {'adapted': y, 'feedback': feedback}
            if feedback is None:
                log.append({'feedback': False, 'regret': regret.optimal_gain})
            else:
                _, report = learner.update(y, feedback, situation.y_D, situation.var_D,
                                           situation.scene, pipeline.kin)
                entry = {'feedback': True, 'error': report.error,
                         'error_after': report.error_after, 'alpha': report.alpha,
                         'clipped': report.clipped, 'adaptations': report.adaptations,
                         'accepted': report.accepted}
                if regret is not None:
                    entry.update(regret=regret.optimal_gain, blend=regret.blend,
                                 informativeness=regret.informativeness,
                                 noise_scale=regret.noise_scale)
                log.append(entry)
        except ValueError as error:  # no feedback possible, or the adaptation missed the goal
            first = first or {'adapted': y, 'feedback': None}
            log.append({'feedback': False, 'failed': str(error), 'adaptation_status': status})
        if index + 1 in set(checkpoints):
            snapshots[index + 1] = learner.weights_for(situation.scene)
    return learner, log, first, snapshots


#: (feedback kind, learning rule) pairs of the held-out experiments.
RUNS = (('simulated', 'checked'), ('simulated', 'paper'), ('human', 'checked'),
        ('human', 'paper'))


def run_context(name, pipeline, user, args, rng, folder, progress):
    """Run experiment 2 or 3 for one context, for every feedback kind and rule of RUNS."""
    from coadapt_ros.scene import load_scenario

    scene, start, goal = load_scenario(EXPERIMENTS[name].file)
    placement = EXPERIMENTS[name].placement
    base = pipeline.situation(scene, start, goal)
    training = [base] + held_out_situations(pipeline, scene, start, goal,
                                            max(args.feedbacks - 1, 0), rng, placement)
    training = training[:args.feedbacks]
    held_out = held_out_situations(pipeline, scene, start, goal, args.situations, rng,
                                   placement)
    progress(f'{name}: {len(held_out)} held-out situations; computing y* and the baseline')
    truth_of = user.true_weights
    reference = []
    for situation in held_out:
        optimal = user.optimal(situation.y_D, situation.var_D, situation.scene, pipeline.kin)
        reference.append({'optimal': optimal, 'f_star': user.true_reward(
            optimal, situation.y_D, situation.var_D, situation.scene, pipeline.kin)})
    initial = rewards.RewardWeights.initial()
    before = evaluate(pipeline, user, held_out, lambda s: initial.for_kinds(s.obstacle_kinds()),
                      reference)
    imitation_hits = sum(simulated_user.clearance(pipeline.kin.fk(s.y_D), s.scene) < 0
                         for s in held_out) / max(len(held_out), 1)
    kinds = scene.obstacle_kinds()
    result = {'before': _public(before), 'imitation_collides': imitation_hits,
              'cos_before': weight_cosines(initial.for_kinds(kinds), truth_of(scene), kinds),
              'rules': {}}
    trajectories = {'base': base, 'before_base': None}
    for kind, rule in RUNS:
        label = f'{kind}, {rule}'
        progress(f'{name}: {kind} feedback, {rule} rule ({len(training)} feedbacks)')
        human_rng = np.random.default_rng([args.seed, len(name)])
        learner, log, first, snapshots = train(pipeline, user, training, rule, folder, name,
                                               kind, human_rng, checkpoints=(1,),
                                               person=args.seed)
        after = evaluate(pipeline, user, held_out, learner.weights_for, reference)
        after_1 = (evaluate(pipeline, user, held_out, lambda _, w=snapshots[1]: w, reference)
                   if len(training) > 1 and 1 in snapshots else after)
        learned = learner.weights_for(scene)
        result['rules'][label] = {
            'kind': kind, 'rule': rule,
            'after': _public(after), 'after_1': _public(after_1), 'training': log,
            'feedbacks': sum(entry['feedback'] for entry in log),
            'adaptations': sum(entry.get('adaptations', 0) for entry in log),
            'normalized_regret': (after['regret'] / before['regret']
                                  if before['regret'] > 0 else float('nan')),
            'cos_after': weight_cosines(learned, truth_of(scene), kinds),
            'weights': learned.to_dict()}
        trajectories[label] = {'first': first, 'after_held_out': after['trajectories'][0],
                               'learned_base': pipeline.adapt(base, learned)}
        progress(f'{name} [{label}]: success {before["success"]:.0%} -> '
                 f'{after_1["success"]:.0%} after 1, {after["success"]:.0%} after '
                 f'{len(training)}; regret ratio '
                 f'{result["rules"][label]["normalized_regret"]:.2f}')
    trajectories['before_held_out'] = before['trajectories'][0]
    trajectories['optimal_held_out'] = reference[0]['optimal'] if reference else None
    trajectories['held_out'] = held_out[0] if held_out else None
    return result, trajectories


def _public(evaluation):
    """Drop the trajectories from an evaluation (they do not go into the JSON)."""
    return {k: v for k, v in evaluation.items() if k != 'trajectories'}


# --------------------------------------------------------------------------- outputs
def write_figures(pipeline, name, trajectories, folder, rule):
    """Write the 3D tool paths and joint trajectories of one context."""
    from coadapt_ros.plots import learning as plots
    from coadapt_ros.plots.tool_paths import plot_tool_paths

    kin = pipeline.kin
    base = trajectories['base']
    first = trajectories[rule]['first']
    paths = {'imitation': kin.fk(base.y_D),
             'adapted (initial weights)': kin.fk(first['adapted'])}
    if first.get('feedback') is not None:
        paths['feedback'] = kin.fk(first['feedback'])
    paths['adapted (learned weights)'] = kin.fk(trajectories[rule]['learned_base'])
    written = [plot_tool_paths(paths, base.scene, Path(folder) / f'{name}_paths.png',
                               f'{EXPERIMENTS[name].short_title}: training situation '
                               f'({rule} rule)')]
    held = trajectories['held_out']
    if held is not None:
        written.append(plot_tool_paths(
            {'imitation': kin.fk(held.y_D),
             'adapted (initial weights)': kin.fk(trajectories['before_held_out']),
             'adapted (learned weights)': kin.fk(trajectories[rule]['after_held_out']),
             'optimal (true weights)': kin.fk(trajectories['optimal_held_out'])},
            held.scene, Path(folder) / f'{name}_held_out_paths.png',
            f'{EXPERIMENTS[name].short_title}: a held-out situation ({rule} rule)'))
    joint_sets = {'adapted (initial weights)': first['adapted'],
                  'adapted (learned weights)': trajectories[rule]['learned_base']}
    if first.get('feedback') is not None:
        joint_sets['feedback'] = first['feedback']
    written.append(plots.plot_joint_trajectories(
        base.y_D, base.var_D, joint_sets, Path(folder) / f'{name}_joints.png',
        kin.joint_names,
        f'{EXPERIMENTS[name].short_title}: joints with the ProMP +-2 sigma band'))
    return written


def summary_markdown(results, command):
    """Return the summary table of all experiments as markdown."""
    lines = ['# Rewards learning experiments', '', f'Command: `{command}`', '']
    curve = results['learning_curve']
    lines += ['## Learning curves under a fixed feedback (the paper\'s Fig. 5b protocol)', '',
              'e over all 7 joints, e3 over s0, s1, e0 only; largest rise: the largest '
              'increase of e of one update as a share of e(0) (negative: it always fell); '
              'adaptations: re-adaptations the updates cost in all; largest step: the '
              "largest weight change of one update, as a share of that weight's box width.", '',
              '| feedback | scenario | rule | T | e(0) | e(1) | e(3) | e(last) | e(last)/e(0) | '
              'largest rise | e3(0) | e3(last) | adaptations | largest step |',
              '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']

    def point(e, i):   # a curve that stopped before update i has no e(i)
        return f'{e[i]:.4f}' if i < len(e) else '–'

    for data in curve.values():
        e = data['errors']
        steps = data['largest_step'] or [float('nan')]
        stopped = (f' (stopped at i = {data["stopped"]["iteration"]}: the adaptation '
                   f'{data["stopped"]["adaptation_status"]})' if data['stopped'] else '')
        lines.append(f'| {data.get("kind", "simulated")} | {data.get("scenario", "")} | '
                     f'{data["rule"]} | {data["T"]} | {e[0]:.4f} | {point(e, 1)} | '
                     f'{point(e, 3)} | {e[-1]:.4f}{stopped} | '
                     f'{data["ratio"]:.3f} | {data.get("largest_rise", float("nan")):+.1%} | '
                     f'{data.get("errors_3", [float("nan")])[0]:.4f} | '
                     f'{data.get("errors_3", [float("nan")])[-1]:.4f} | '
                     f'{sum(data.get("adaptations", []))} | {max(steps):.0%} |')
    lines += ['', '## Held-out situations', '',
              'success = verified collision-free and in the user\'s manner, after 1 and after '
              'all training corrections; regret normalised by the initial weights\' regret '
              '(under the simulated user\'s hidden weights); cos over all weights / obstacle '
              'weights only.', '',
              '| context | feedback, rule | feedbacks | imitation collides | around / above '
              'before | around / above after | success before | success after 1 | '
              'success after all | collision-free after | regret after/before | cos before | '
              'cos after |',
              '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for name, data in results['contexts'].items():
        for label, rule_data in data['rules'].items():
            after_1 = rule_data.get('after_1', rule_data['after'])
            lines.append(
                f'| {name} | {label} | {rule_data["feedbacks"]} | '
                f'{data["imitation_collides"]:.0%} | '
                f'{data["before"]["around"]:.0%} / {data["before"]["above"]:.0%} | '
                f'{rule_data["after"]["around"]:.0%} / {rule_data["after"]["above"]:.0%} | '
                f'{data["before"]["success"]:.0%} | {after_1["success"]:.0%} | '
                f'{rule_data["after"]["success"]:.0%} | '
                f'{rule_data["after"]["collision_free"]:.0%} | '
                f'{rule_data["normalized_regret"]:.3f} | '
                f'{data["cos_before"]["all"]:.2f} / {data["cos_before"]["obstacle"]:.2f} | '
                f'{rule_data["cos_after"]["all"]:.2f} / '
                f'{rule_data["cos_after"]["obstacle"]:.2f} |')
    statuses = ', '.join(f'{k} {v}' for k, v in sorted(results['adapt_statuses'].items()))
    lines += ['', f'{results["situations"]} held-out situations per context, seed '
              f'{results["seed"]}; {results["adapt_calls"]} adaptations ({statuses}) in '
              f'{results["adapt_seconds"]:.0f} s of {results["seconds"]:.0f} s.', '']
    return '\n'.join(lines)


#: Learning curves: (feedback kind, scenario, rules). The simulated user's runs on the
#: leaking bottle (the paper's Fig. 5b); human-like corrections on both scenarios.
CURVES = (('simulated', 'leaking_bottle', learning.LEARNING_RULES),
          ('human', 'leaking_bottle', ('checked', 'paper')),
          ('human', 'knife', ('checked', 'paper')))


def run(args, pipeline=None, progress=print, stress=None):
    """Run all experiments with parsed ``args``; return the results dict.

    ``pipeline`` defaults to the ProMP on the shipped demonstrations and the MPC adaptation;
    ``stress`` (the same at ``args.stress_steps`` samples, built by default when that is > 0)
    repeats the simulated user's learning curve at a higher sampling rate, where the features,
    sums over the samples, are larger and the paper's step is worse conditioned.
    """
    from coadapt_ros.kinematics import ArmKinematics
    from coadapt_ros.scene import load_scenario

    began = time.perf_counter()
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    if pipeline is None:
        pipeline = Pipeline(ArmKinematics.baxter_left(), promp_imitation())
        if args.stress_steps:
            stress = Pipeline(pipeline.kin, promp_imitation(args.stress_steps))
    user = simulated_user.SimulatedUser(alpha=args.alpha, noise=args.noise, seed=args.seed,
                                        adapter=pipeline.oracle)
    rng = np.random.default_rng(args.seed)
    results = {'seed': args.seed, 'situations': args.situations, 'contexts': {},
               'learning_curve': {}}
    with tempfile.TemporaryDirectory(prefix='coadapt_experiments_') as folder:
        curves = {}
        runs = [(pipeline, kind, name, rules) for kind, name, rules in CURVES]
        if stress:
            runs.append((stress, 'simulated', 'leaking_bottle', ('paper',)))
        for pipe, kind, name, rules in runs:
            scene, start, goal = load_scenario(EXPERIMENTS[name].file)
            situation = pipe.situation(scene, start, goal)
            steps = len(situation.y_D)
            for rule in rules:
                progress(f'learning curve ({kind} feedback, {name}, {rule} rule, T = {steps}, '
                         f'{args.iterations} iterations)')
                curve = learning_curve(pipe, user, situation, rule, args.iterations, folder,
                                       kind, np.random.default_rng(args.seed),
                                       person=args.seed)
                key = f'{kind}, {name}, {rule}, T = {steps}'
                if pipe is pipeline:
                    curves.setdefault(f'{kind}, {name}', {})[rule] = curve
                results['learning_curve'][key] = {
                    'kind': kind, 'scenario': name, 'rule': rule, 'T': steps,
                    'errors': curve['errors'], 'errors_3': curve['errors_3'],
                    'ratio': curve['ratio'], 'clipped': curve['clipped'],
                    'largest_step': curve['largest_step'], 'largest_rise': curve['largest_rise'],
                    'adaptations': curve['adaptations'], 'stopped': curve['stopped']}
                if curve['stopped']:
                    progress(f'  stopped at iteration {curve["stopped"]["iteration"]}: '
                             f'{curve["stopped"]["reason"]}')
                progress(f'  e(0) = {curve["errors"][0]:.4f}, e({len(curve["errors"]) - 1}) = '
                         f'{curve["errors"][-1]:.4f}, ratio {curve["ratio"]:.3f}, largest '
                         f'rise {curve["largest_rise"]:+.1%} of e(0), e3 '
                         f'{curve["errors_3"][0]:.3f} -> {curve["errors_3"][-1]:.3f}')
        from coadapt_ros.plots import learning as plots
        plots.plot_learning_curves(curves, output / 'learning_curve.png')
        for name in EXPERIMENTS:
            result, trajectories = run_context(name, pipeline, user, args, rng, folder,
                                               progress)
            results['contexts'][name] = result
            write_figures(pipeline, name, trajectories, output,
                          f'{args.figure_kind}, {args.figure_rule}')
    pipes = [pipeline] + ([stress] if stress else [])
    results['adapt_calls'] = sum(p.adapt_calls for p in pipes)
    results['adapt_seconds'] = sum(p.adapt_seconds for p in pipes)
    results['adapt_statuses'] = {}
    for pipe in pipes:
        for status, count in pipe.statuses.items():
            results['adapt_statuses'][status] = results['adapt_statuses'].get(status, 0) + count
    results['seconds'] = time.perf_counter() - began
    command = 'coadapt-experiments ' + ' '.join(args.argv)
    (output / 'summary.md').write_text(summary_markdown(results, command.strip()))
    (output / 'results.json').write_text(json.dumps(to_plain(results), indent=1))
    progress(f'wrote {output}/summary.md, results.json and the PNG plots')
    return results


def parse_args(argv=None):
    """Parse the command line of ``coadapt-experiments``."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--output', default='out/experiments', help='folder for the results')
    parser.add_argument('--situations', type=int, default=20,
                        help='held-out situations per experiment')
    parser.add_argument('--feedbacks', type=int, default=3,
                        help='feedback iterations (training situations) per experiment')
    parser.add_argument('--iterations', type=int, default=10,
                        help='iterations of the fixed-feedback learning curve')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--alpha', type=float, default=0.5,
                        help='informativeness of the simulated user')
    parser.add_argument('--noise', type=float, default=0.0,
                        help='amplitude (rad) of the simulated user\'s feedback noise')
    parser.add_argument('--stress-steps', type=int, default=600,
                        help='samples T of the extra learning curve at a higher sampling rate '
                             '(0: skip it)')
    parser.add_argument('--figure-rule', default='checked', choices=learning.LEARNING_RULES,
                        help='learning rule whose trajectories the figures show')
    parser.add_argument('--figure-kind', default='human', choices=FEEDBACK_KINDS,
                        help='feedback kind whose trajectories the figures show')
    parser.add_argument('--quick', action='store_true',
                        help='smoke run: 3 situations, 3 curve iterations')
    raw = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(raw)
    if args.quick:
        args.situations = min(args.situations, 3)
        args.iterations = min(args.iterations, 3)
    if (args.figure_kind, args.figure_rule) not in RUNS:
        parser.error(f'--figure-kind/--figure-rule must be one of {RUNS}')
    if args.situations < 1 or args.feedbacks < 1 or args.iterations < 1:
        parser.error('--situations, --feedbacks and --iterations must be >= 1')
    args.argv = raw
    return args


def main(argv=None):
    """Entry point of ``coadapt-experiments``."""
    args = parse_args(argv)
    started = time.perf_counter()
    run(args, progress=lambda line: print(f'[{time.perf_counter() - started:6.1f} s] {line}',
                                          flush=True))
    return 0


if __name__ == '__main__':
    sys.exit(main())
