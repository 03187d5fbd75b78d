"""`make demo`: the project's main job, end to end: the whole co-active loop over ROS 2.

Stage 0: load the arm and show the forward kinematics of a sample trajectory; stage 1: the
imitation figures (ProMP, tool paths). Then every node runs as its own process
(:mod:`coadapt_ros.clients.demo_loop`) and a scripted user, the simulated user of
:mod:`coadapt_ros.synthetic.simulated_user`, goes through the paper's scenarios: it publishes the
scene,
the context and a request; the adapted trajectory (initial weights) runs in sim_node and so does
the imitation; the user gives feedback (feedback_node -> learning_node), the weights update and
persist (``weights.yaml`` in the output folder, fresh each run); the re-adapted trajectory runs;
a new situation (other start, goal and obstacle position) shows the learned manner. bag_recorder
records it all into ``<output>/bag``. The demo ends with PNG plots, simulator snapshots, the bag's
message counts and ``summary.md``.
"""

import argparse
import os
from pathlib import Path
import shutil
import signal
import sys
import time

import numpy as np

from coadapt_ros.synthetic import scenarios
from coadapt_ros.util.resampling import minimum_jerk

#: The scenarios of the loop (of :data:`coadapt_ros.synthetic.scenarios.SCENARIOS`) and how their
#: new situation moves start, goal and obstacle: horizontal shifts in m, after placing the obstacle
#: with the new imitation's path by the scenario's placement
#: (:func:`coadapt_ros.synthetic.scenarios.new_situation`).
SCENARIOS = {
    'leaking_bottle': {'start_shift': (0.03, 0.04), 'goal_shift': (-0.03, 0.03),
                       'obstacle_shift': (0.02, -0.02)},
    'knife': {'start_shift': (-0.03, 0.03), 'goal_shift': (0.03, -0.02),
              'obstacle_shift': (-0.005, 0.01)},
}
#: What the demo owns in its output folder (removed at start, so each run starts afresh).
OWNED = ('bag', 'snapshots', 'logs', 'params', 'weights.yaml', 'weights.yaml.bak',
         'weights.history.jsonl', 'summary.md')
DURATION = 10.0


def sample_transfer(kin, n_steps=200):
    """Return a table-top transfer (n_steps, 7) built by IK along a lifted tool path."""
    start, goal = np.array([0.75, 0.5, -0.06]), np.array([0.72, 0.02, -0.06])
    phase = np.linspace(0.0, 1.0, n_steps)
    smooth = minimum_jerk(phase)
    path = start + np.outer(smooth, goal - start)
    path[:, 2] += 0.18 * np.sin(np.pi * smooth)
    q = np.array([0.0, -0.6, -0.3, 1.6, 0.2, 0.6, 0.0])
    out = np.empty((n_steps, kin.n_joints))
    for i, target in enumerate(path):
        q, _ = kin.inverse(target, q, tool_axis=(0.0, 0.0, -1.0))
        out[i] = q
    return out


def showcase_kinematics(output):
    """Plot joint angles and the tool path of a sample transfer; return the PNG path."""
    from coadapt_ros.kinematics import ArmKinematics
    from coadapt_ros.plots._figures import plt, save_png

    kin = ArmKinematics.baxter_left()
    q = sample_transfer(kin)
    tool = kin.fk(q)
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1)
    for j, name in enumerate(kin.joint_names):
        ax.plot(q[:, j], label=name)
    ax.set_xlabel('time step')
    ax.set_ylabel('joint angle (rad)')
    ax.legend(fontsize=7, ncol=2)
    ax.set_title('Sample transfer in joint space')
    ax3 = fig.add_subplot(1, 2, 2, projection='3d')
    ax3.plot(*tool.T, color='C3')
    ax3.scatter(*tool[[0, -1]].T, color='k', marker='x')
    ax3.set_xlabel('x (m)')
    ax3.set_ylabel('y (m)')
    ax3.set_zlabel('z (m)')
    ax3.set_title('Tool path (forward kinematics)')
    fig.tight_layout()
    path = save_png(fig, Path(output) / 'kinematics_showcase.png')
    print(f'tool start {np.round(tool[0], 3)} m, goal {np.round(tool[-1], 3)} m, '
          f'peak height {tool[:, 2].max():.3f} m')
    return path


class Progress:
    """Print one line per step with the time since the demo began."""

    def __init__(self):
        self.began = time.monotonic()

    @property
    def elapsed(self):
        """Return the seconds since the demo began."""
        return time.monotonic() - self.began

    def __call__(self, line):
        """Print ``line`` with the elapsed time."""
        print(f'[demo {self.elapsed:6.1f} s] {line}', flush=True)


def prepare_output(output):
    """Create ``output`` and remove what an earlier demo run left there (see OWNED)."""
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    for name in OWNED:
        path = output / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    return output


# ---------------------------------------------------------------------- situations
#: The imitation the demo places its new situations with: imitation_node's
#: (:func:`coadapt_ros.synthetic.scenarios.promp_imitation`; the nodes' imitation is what the loop
#: uses).
local_imitation = scenarios.promp_imitation


def scenario_specs(names, kin, imitation):
    """Return the loop's scenario dicts: name, title, training and new (scene, start, goal)."""
    from coadapt_ros.scene import load_scenario

    specs = []
    for name in names:
        entry, shifts = scenarios.SCENARIOS[name], SCENARIOS[name]
        scene, start, goal = load_scenario(entry.file)
        specs.append({'name': name, 'title': entry.title, 'training': (scene, start, goal),
                      'new': scenarios.new_situation(
                          kin, imitation, scene, start, goal, shifts['start_shift'],
                          shifts['goal_shift'], shifts['obstacle_shift'], entry.placement)})
    return specs


def initial_contrast(run, kin):
    """Add the new situation adapted with the initial weights, in-process (for contrast)."""
    from coadapt_ros.adaptation import AdaptationConfig, adapt
    from coadapt_ros.clients.demo_loop import Stage
    from coadapt_ros.rewards import RewardWeights

    situation = run.situations['new']
    scene = situation.scene
    weights = RewardWeights.initial(scene.obstacle_kinds())
    result = adapt(situation.y_D, situation.var_D, scene, weights, kin,
                   AdaptationConfig(duration=DURATION, time_limit=60.0))
    kind = run.user.context(scene).obstacle_kinds[0]
    clearances = list(result.min_clearance.values())
    run.stage(Stage.INITIAL_IN_PROCESS, 'new', result.trajectory,
              status=result.status, solve_time=result.total_time,
              clearance=min(clearances) if clearances else None, sim='not run',
              weights=np.asarray(weights.obstacle[kind]))


# ---------------------------------------------------------------------- outputs
def figure_trajectories(run, situation):
    """Return label -> trajectory (T, 7) of one situation of a run, in the figures' order.

    The imitation, the adaptation under the initial weights (in-process in the new situation),
    the first feedback and the adaptation under the learned weights (the last re-adaptation
    in the training situation).
    """
    from coadapt_ros.clients.demo_loop import Stage

    picks = (('imitation', (Stage.IMITATION,), 0),
             ('adapted (initial weights)', (Stage.INITIAL, Stage.INITIAL_IN_PROCESS), 0),
             ('feedback', (Stage.FEEDBACK,), 0),
             ('adapted (learned weights)', (Stage.READAPTED, Stage.LEARNED), -1))
    chosen = {}
    for label, stages, index in picks:
        rows = [row for row in run.rows if row.situation == situation and row.stage in stages]
        if rows:
            chosen[label] = rows[index].trajectory
    return chosen


def scenario_figures(run, kin, output):
    """Write the tool-path, joint and snapshot figures of one scenario; return the paths."""
    from coadapt_ros.plots import learning as plots

    written = []
    title = scenarios.SCENARIOS[run.name].title
    for situation, caption in (('training', 'training situation (with feedback)'),
                               ('new', 'new situation')):
        data = run.situations[situation]
        trajectories = figure_trajectories(run, situation)
        paths = {label: kin.fk(trajectory) for label, trajectory in trajectories.items()}
        written.append(tool_path_figure(paths, data.scene,
                                        output / f'{run.name}_{situation}_paths.png',
                                        f'{title}: {caption}'))
        joints = {label: trajectory for label, trajectory in trajectories.items()
                  if label != 'imitation'}
        written.append(plots.plot_joint_trajectories(
            data.y_D, data.var_D, joints, output / f'{run.name}_{situation}_joints.png',
            kin.joint_names, f'{title}, {caption}: joints with the ProMP \u00b12\u03c3 band'))
    snapshots = [(row.label + ('' if row.situation == 'training' else ', new situation'),
                  row.snapshot) for row in run.rows if row.snapshot]
    if snapshots:
        written.append(snapshot_montage(snapshots, output / f'{run.name}_snapshots.png',
                                        f'{title}: sim_node snapshots (blue: executed tool '
                                        'path)'))
    return written


def tool_path_figure(paths, scene, path, title):
    """Plot tool paths in 3D, from above (x-y) and from the side (y-z), with the obstacles.

    The top view decides "around" (the path never enters an obstacle's footprint disc) and the
    side view "above" at a glance; the spheres are the safety zones of radius d_k.

    Parameters
    ----------
    paths : dict
        Label -> tool points (T, 3) (m).
    scene : Scene
    path : str or Path
        PNG to write.
    title : str

    Returns
    -------
    Path
    """
    from matplotlib.patches import Circle

    from coadapt_ros.plots._figures import plt, save_png
    from coadapt_ros.plots.learning import STYLES
    from coadapt_ros.plots.tool_paths import draw_tool_paths

    fig = plt.figure(figsize=(15.0, 4.8))
    ax3 = fig.add_subplot(1, 3, 1, projection='3d')
    top = fig.add_subplot(1, 3, 2)
    side = fig.add_subplot(1, 3, 3)
    draw_tool_paths(ax3, paths, scene, styles=STYLES, pad=0.08, view=(28, -120))
    ax3.set_title('3D')
    for label, tool in paths.items():
        style = STYLES.get(label, {})
        top.plot(tool[:, 1], tool[:, 0], label=label, **style)
        side.plot(tool[:, 1], tool[:, 2], label=label, **style)
    for obstacle in scene.obstacles:
        c, r = obstacle.center, obstacle.radius
        top.add_patch(Circle((c[1], c[0]), r, color='tab:orange', alpha=0.3))
        side.add_patch(Circle((c[1], c[2]), r, color='tab:orange', alpha=0.3))
        for ax, xy in ((top, (c[1], c[0])), (side, (c[1], c[2]))):
            ax.annotate(obstacle.kind, xy, ha='center', va='center', fontsize=9)
    table = scene.table.surface_height
    side.axhline(table, color='saddlebrown', linewidth=2, label='table')
    top.set(xlabel='y (m)', ylabel='x (m)', title='from above: "around" stays off the discs')
    side.set(xlabel='y (m)', ylabel='z (m)', title='from the side: "above" passes over')
    for ax in (top, side):
        ax.set_aspect('equal', adjustable='datalim')
        ax.grid(alpha=0.3)
        ax.invert_xaxis()  # y grows to the robot's left: look from the robot's side
    side.legend(fontsize=8, loc='upper right')
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path, dpi=100)


def snapshot_montage(snapshots, path, title):
    """Put the simulator snapshots side by side with captions; return the PNG path."""
    import matplotlib.image as mpimg

    from coadapt_ros.plots._figures import plt, save_png

    fig, axes = plt.subplots(1, len(snapshots), figsize=(4.6 * len(snapshots), 3.9),
                             squeeze=False)
    for ax, (caption, image) in zip(axes[0], snapshots):
        ax.imshow(mpimg.imread(str(image)))
        ax.set_title(caption, fontsize=10)
        ax.axis('off')
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path, dpi=100)


def whole_arm_figure(runs, kin, output):
    """Plot the whole arm's clearance over time of every situation; return the PNG path."""
    from coadapt_ros.plots.adaptation import plot_whole_arm_clearance

    panels = {}
    for run in runs:
        for situation, data in run.situations.items():
            keep = {label: trajectory for label, trajectory
                    in figure_trajectories(run, situation).items() if label != 'feedback'}
            if keep:
                title = scenarios.SCENARIOS[run.name].title
                panels[f'{title}, {situation}'] = (data.scene, keep)
    if not panels:
        return None
    return plot_whole_arm_clearance(kin, panels, Path(output) / 'whole_arm_clearance.png',
                                    DURATION)


def learning_error_figure(runs, output):
    """Plot learning_node's error e(i) of each feedback per scenario; return the PNG path."""
    from matplotlib.ticker import MaxNLocator

    from coadapt_ros.plots._figures import plt, save_png

    curves = {scenarios.SCENARIOS[run.name].title: [row.error for row in run.rows
                                                    if row.error is not None] for run in runs}
    curves = {title: errors for title, errors in curves.items() if errors}
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for title, errors in curves.items():
        ax.plot(np.arange(1, len(errors) + 1), errors, marker='o', label=title)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel('feedback i (each on the re-adapted trajectory)')
    ax.set_ylabel('e(i) = mean ||ybar(t) - y(t)||$^2$ (rad$^2$)')
    ax.set_ylim(bottom=0.0)
    ax.set_title('learning_node: learning error of each feedback')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_png(fig, Path(output) / 'learning_error.png')


def _number(value, digits):
    """Format a number for the table ('-' when missing)."""
    return '-' if value is None else f'{value:.{digits}f}'


def summary_markdown(rows, notes):
    """Return the summary table (markdown) of every stage, with ``notes`` lines below.

    Parameters
    ----------
    rows : sequence of coadapt_ros.clients.demo_loop.StageRow
    notes : sequence of str
    """
    lines = ['# make demo: the co-active loop', '',
             '| scenario | situation | stage | adaptation | solve time (s) | min clearance (m) | '
             'manner (wanted) | sim execution | learning error | obstacle weights '
             '[d, dx, dy, dz] | link clearance (m) |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        weights = row.weights
        if weights is not None:
            weights = '[' + ', '.join(f'{w:g}' for w in np.round(weights, 2)) + ']'
        clearance = row.clearance if row.clearance is not None else row.judgement.clearance
        judgement = row.judgement
        mark = 'yes' if judgement.follows_safely else 'no'
        lines.append(
            f'| {row.scenario} | {row.situation} | {row.label} | '
            f'{row.status or "-"} | {_number(row.solve_time, 2)} | '
            f'{_number(clearance, 4)} | {judgement.label} ({judgement.wanted}: {mark}) | '
            f'{row.sim} | {_number(row.error, 5)} | {weights or "-"} | '
            f'{_number(row.body_clearance, 4)} |')
    return '\n'.join(lines + [''] + list(notes) + [''])


def bag_message_counts(path):
    """Read the whole bag with the rosbags reader (every message deserialised).

    Returns
    -------
    dict
        Topic -> number of messages.

    Raises
    ------
    ValueError
        If the bag cannot be read or a message does not deserialise.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts = {}
    try:
        with Reader(path) as reader:
            for connection, _, raw in reader.messages():
                typestore.deserialize_cdr(raw, connection.msgtype)
                counts[connection.topic] = counts.get(connection.topic, 0) + 1
            expected = {c.topic: c.msgcount for c in reader.connections}
    except Exception as error:  # noqa: B902 - any reader failure means an unreadable bag
        raise ValueError(f'the bag {path} is not readable: {type(error).__name__}: {error}'
                         ) from None
    for topic, count in expected.items():
        if counts.get(topic, 0) != count:
            raise ValueError(f'{path}: {topic} holds {counts.get(topic, 0)} messages, its '
                             f'metadata says {count}')
    return dict(sorted(counts.items()))


def check_weights_file(path, table):
    """Return the persisted weight table, or raise ValueError if it differs from ``table``."""
    from coadapt_ros.learning import WeightStore

    stored = WeightStore(path).table()
    if table and stored.get('objects') != table.get('objects'):
        raise ValueError(f'{path} does not hold the weights learning_node last published')
    return stored


def learning_rules(path):
    """Return the learning rules (sorted) of the updates in the weight store at ``path``."""
    from coadapt_ros.learning import WeightStore

    return sorted({entry['report']['rule'] for entry in WeightStore(path).history()
                   if isinstance(entry.get('report'), dict) and 'rule' in entry['report']})


# ---------------------------------------------------------------------- the loop
def parse_args(argv=None):
    """Parse the command line of ``coadapt-demo``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', default='out/demo', help='folder for plots and tables')
    parser.add_argument('--quick', action='store_true',
                        help='short run: the leaking bottle only, one feedback, no imitation '
                        'figures')
    parser.add_argument('--scenarios', nargs='+', choices=sorted(SCENARIOS),
                        help='scenarios to run (default: all; --quick: leaking_bottle)')
    parser.add_argument('--feedbacks', type=int, default=None,
                        help='feedbacks per scenario (default 3; --quick: 1)')
    parser.add_argument('--real-time-factor', type=float, default=5.0,
                        help="sim_node's simulated seconds per wall-clock second")
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='override a node parameter (YAML value), e.g. sim_node.gui=true')
    parser.add_argument('--kinematics-only', action='store_true',
                        help='stage 0 only (no ROS)')
    args = parser.parse_args(argv)
    try:
        args.overrides = parse_overrides(args.set)
    except ValueError as error:
        parser.error(str(error))
    if args.scenarios is None:
        args.scenarios = ['leaking_bottle'] if args.quick else list(SCENARIOS)
    if args.feedbacks is None:
        args.feedbacks = 1 if args.quick else 3
    if args.feedbacks < 1:
        parser.error('--feedbacks must be >= 1')
    return args


def parse_overrides(items):
    """Return {node: {param: value}} from ``NODE.PARAM=VALUE`` strings (values as YAML)."""
    import yaml

    from coadapt_ros.clients.launch import NODE_ORDER

    overrides = {}
    for item in items:
        name, equals, text = item.partition('=')
        node, dot, param = name.partition('.')
        if not equals or not dot or not param:
            raise ValueError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        if node not in NODE_ORDER:
            raise ValueError(f'--set {item!r}: unknown node {node!r}; one of {NODE_ORDER}')
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f'--set {item!r}: the value is not YAML ({error})') from None
        overrides.setdefault(node, {})[param] = value
    return overrides


def _terminate(signum, frame):
    """Turn SIGTERM into KeyboardInterrupt, so the nodes are stopped on the way out."""
    raise KeyboardInterrupt(f'signal {signum}')


def run_loop(args, output, progress):
    """Run stages 0-1 and the loop; return (runs, node exit statuses, last weight table)."""
    from coadapt_ros.clients import demo_loop, launch
    from coadapt_ros.kinematics import ArmKinematics
    from coadapt_ros.synthetic.simulated_user import SimulatedUser

    env = launch.ros_environment()
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    env['ROS_LOG_DIR'] = str((output / 'logs' / 'ros').resolve())
    params = launch.node_params(output, args.real_time_factor)
    for node, values in args.overrides.items():
        params[node].update(values)
    runs = []
    with demo_loop.Loop(output, params, env) as loop:
        progress(f'started {", ".join(launch.NODE_ORDER)} (ROS_DOMAIN_ID '
                 f'{env["ROS_DOMAIN_ID"]}, LOCALHOST discovery; logs in {output}/logs)')
        progress(f'stage 0: kinematics showcase -> {showcase_kinematics(output)}')
        if not args.quick:
            from coadapt_ros.plots.imitation import imitation_figures
            figures = imitation_figures(output)
            progress(f'stage 1: imitation figures -> {figures["promp"]}, '
                     f'{figures["tool_paths"]} (held-out RMSE {figures["rmse"]:.4f} rad)')
        kin = ArmKinematics.baxter_left()
        specs = scenario_specs(args.scenarios, kin, local_imitation())
        progress('new situations placed; waiting for the nodes')
        loop.connect(progress)
        user = SimulatedUser(seed=0)
        table = loop.client.weights_table()
        for spec in specs:
            progress(f'scenario {spec["name"]}: {spec["title"]}')
            run = loop.scenario(spec, user, kin, DURATION, progress)
            run.run(args.feedbacks, table)
            table = loop.client.weights_table()
            runs.append(run)
        statuses = loop.close()
    progress('nodes stopped (SIGINT): ' + ', '.join(f'{k} {v}' for k, v in statuses.items()))
    for run in runs:
        initial_contrast(run, kin)
    return runs, statuses, table


def main(argv=None):
    """Run the demo; ``--output DIR`` receives every PNG and table; return the exit status."""
    args = parse_args(argv)
    progress = Progress()
    output = prepare_output(args.output)
    if args.kinematics_only:
        progress(f'stage 0: kinematics showcase -> {showcase_kinematics(output)}')
        return 0
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        from coadapt_ros.clients.launch import DemoError
        try:
            runs, statuses, table = run_loop(args, output, progress)
        except DemoError as error:
            print(f'[demo] FAILED: {error}', file=sys.stderr, flush=True)
            return 1
    except KeyboardInterrupt:
        print('[demo] interrupted; the nodes were stopped', file=sys.stderr, flush=True)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    return finish(args, output, runs, statuses, table, progress)


def finish(args, output, runs, statuses, table, progress):
    """Check the bag and the weights file, write the figures and the summary; return status."""
    from coadapt_ros.clients.demo_loop import Stage
    from coadapt_ros.kinematics import ArmKinematics
    from coadapt_ros.synthetic.simulated_user import FOOTPRINT, TOP

    kin = ArmKinematics.baxter_left()
    failures = [f'{name} exited with status {status}' for name, status in statuses.items()
                if status not in (0, None)]
    try:
        counts = bag_message_counts(output / 'bag')
        stored = check_weights_file(output / 'weights.yaml', table)
    except ValueError as error:
        print(f'[demo] FAILED: {error}', file=sys.stderr, flush=True)
        return 1
    progress(f'bag {output / "bag"} read back with rosbags: {sum(counts.values())} messages')
    for topic, count in counts.items():
        print(f'    {topic:28s} {count:6d}')
    for run in runs:
        for path in scenario_figures(run, kin, output):
            progress(f'figure {path}')
    error_png = learning_error_figure(runs, output)
    if error_png is not None:
        progress(f'figure {error_png}')
    arm_png = whole_arm_figure(runs, kin, output)
    if arm_png is not None:
        progress(f'figure {arm_png}')
    rows = [row for run in runs for row in run.rows]
    learned = [row for row in rows if row.stage == Stage.LEARNED]
    feedbacks = sum(1 for row in rows if row.error is not None)
    notes = [f'Command: `coadapt-demo --output {args.output}'
             f'{" --quick" if args.quick else ""}`; {feedbacks} feedback(s), learning rule '
             f'{", ".join(learning_rules(output / "weights.yaml")) or "none"}; wall time '
             f'{progress.elapsed:.0f} s.',
             f'Weights persisted in `{output / "weights.yaml"}` (objects: '
             f'{", ".join(sorted(stored["objects"])) or "none"}); bag `{output / "bag"}` with '
             f'{sum(counts.values())} messages on {len(counts)} topics.',
             'manner: decided geometrically (simulated_user.goes_around: never over the '
             f'footprint, {FOOTPRINT:g} d_k; goes_above: within {TOP:g} d_k of the axis, over '
             "the top) for the user's obstacle kind; min clearance: tool point to the obstacle "
             "sphere (adaptation_node's report, or the tool path's for rows without one); link "
             "clearance: the whole arm's (every collision sphere) from the objects' bodies and "
             'above the table (negative: a link inside an object; see whole_arm_clearance.png).',
             'Node exit statuses: ' + ', '.join(f'{k} {v}' for k, v in statuses.items()) + '.']
    text = summary_markdown(rows, notes)
    (output / 'summary.md').write_text(text)
    print(text, flush=True)
    for row in learned:
        if not row.judgement.follows_safely:
            print(f'[demo] WARNING: {row.scenario}: in the new situation the learned '
                  f'adaptation goes {row.judgement.label}, the user wants '
                  f'{row.judgement.wanted}',
                  file=sys.stderr, flush=True)
    if failures:
        print('[demo] FAILED: ' + '; '.join(failures), file=sys.stderr, flush=True)
        return 1
    progress(f'done: {output / "summary.md"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
