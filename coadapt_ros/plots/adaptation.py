"""Figures of the movement-adaptation stage: 3D tool paths around the obstacles, clearances.

All functions draw with matplotlib's Agg backend into a PNG file and return its path.
"""

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)
import numpy as np  # noqa: E402

from coadapt_ros.plots._figures import save_png  # noqa: E402
from coadapt_ros.plots.tool_paths import draw_tool_paths  # noqa: E402

#: Line styles of the usual trajectories, so every figure reads the same way.
STYLES = {
    'imitation': {'color': 'tab:gray', 'linestyle': '--'},
    'adapted': {'color': 'tab:red', 'linewidth': 2.0},
}
_CYCLE = ('tab:blue', 'tab:green', 'tab:purple', 'tab:orange', 'tab:brown')


def _style(label, index):
    return STYLES.get(label, {'color': _CYCLE[index % len(_CYCLE)], 'linewidth': 1.8})


def _tool_paths(kin, trajectories):
    """Return label -> tool points (T, 3) for label -> joint trajectories (T, 7)."""
    paths = {}
    for label, trajectory in trajectories.items():
        trajectory = np.asarray(trajectory, dtype=float)
        if trajectory.ndim != 2 or trajectory.shape[1] != kin.n_joints:
            raise ValueError(f'trajectory {label!r} must have shape (T, {kin.n_joints}), '
                             f'got {trajectory.shape}')
        paths[label] = kin.fk(trajectory)
    if not paths:
        raise ValueError('no trajectories to plot')
    return paths


def draw_clearance(ax, kin, scene, trajectories, duration=None):
    """Draw each trajectory's distance to every obstacle minus d_k, and the table height."""
    paths = _tool_paths(kin, trajectories)
    for index, (label, path) in enumerate(paths.items()):
        time = np.linspace(0.0, duration, len(path)) if duration else np.arange(len(path))
        color = _style(label, index)['color']
        style = _style(label, index).get('linestyle', '-')
        for k, obstacle in enumerate(scene.obstacles):
            gap = np.linalg.norm(path - obstacle.center, axis=1) - obstacle.radius
            ax.plot(time, gap, color=color, linestyle=style,
                    label=f'{label}: {obstacle.kind} {k}')
        ax.plot(time, path[:, 2] - scene.table.surface_height, color=color, linestyle=':',
                linewidth=1.0, label=f'{label}: above table')
    ax.axhline(0.0, color='black', linewidth=0.8)
    ax.set_xlabel('time (s)' if duration else 'sample')
    ax.set_ylabel('clearance (m)')
    ax.legend(fontsize=7, ncol=2)


def plot_adaptation(kin, scene, trajectories, path, duration=None,
                    title='Movement adaptation'):
    """Plot the 3D tool paths with the obstacles and table, and the clearance over time.

    Parameters
    ----------
    kin : ArmKinematics
    scene : Scene
    trajectories : dict
        Label -> joint trajectory (T, 7), e.g. ``{'imitation': y_D, 'adapted': y}``.
    path : str or Path
        PNG file to write.
    duration : float, optional
        Trajectory duration (s) for the time axis; default the sample index.
    title : str

    Returns
    -------
    Path
        The written file.
    """
    fig = plt.figure(figsize=(12.0, 5.0))
    ax3d = fig.add_subplot(1, 2, 1, projection='3d')
    paths = _tool_paths(kin, trajectories)
    first = next(iter(paths.values()))
    draw_tool_paths(ax3d, paths, scene, styles={label: _style(label, index) for index, label
                                                in enumerate(paths)},
                    start=first[0], goal=first[-1])
    ax3d.legend(loc='upper left', fontsize=8)
    ax3d.set_title('tool paths')
    ax = fig.add_subplot(1, 2, 2)
    draw_clearance(ax, kin, scene, trajectories, duration)
    ax.set_title('clearance: distance to the centre minus $d_k$; height above the table')
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def whole_arm_clearance(kin, scene, trajectory):
    """Return the whole arm's clearance over time of a joint trajectory (T, 7).

    Returns
    -------
    bodies : ndarray, shape (T,)
        Min over collision spheres and objects of ``||c_s - O_k|| - r_s - body_k`` (m; inf
        without objects); negative: a link inside an object's body.
    table : ndarray, shape (T,)
        The lowest sphere's bottom above the table surface (m).
    """
    from coadapt_ros.adaptation import body_check

    trajectory = np.asarray(trajectory, dtype=float)
    check = body_check(trajectory, scene, kin)
    bodies = (check.clearances.min(axis=1) if check.clearances.shape[1]
              else np.full(trajectory.shape[0], np.inf))
    return bodies, check.table_clearances


def plot_whole_arm_clearance(kin, scenes, path, duration=None,
                             title='Whole-arm clearance'):
    """Plot, per scene, every link's clearance from the objects' bodies and the table.

    Parameters
    ----------
    kin : ArmKinematics
    scenes : dict
        Panel title -> (Scene, {label: joint trajectory (T, 7)}).
    path : str or Path
        PNG file to write.
    duration : float, optional
        Trajectory duration (s) for the time axis; default the sample index.
    title : str

    Returns
    -------
    Path
        The written file.
    """
    if not scenes:
        raise ValueError('no scenes to plot')
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4.2), squeeze=False)
    for ax, (name, (scene, trajectories)) in zip(axes[0], scenes.items()):
        for index, (label, trajectory) in enumerate(trajectories.items()):
            bodies, table = whole_arm_clearance(kin, scene, trajectory)
            time = (np.linspace(0.0, duration, len(bodies)) if duration
                    else np.arange(len(bodies)))
            style = _style(label, index)
            ax.plot(time, bodies, label=f'{label}: min {bodies.min():+.3f} m', **style)
            ax.plot(time, table, color=style['color'], linestyle=':', linewidth=1.0)
        ax.axhline(0.0, color='black', linewidth=0.8)
        ax.set_ylim(bottom=max(ax.get_ylim()[0], -0.15), top=min(ax.get_ylim()[1], 0.3))
        ax.set_xlabel('time (s)' if duration else 'sample')
        ax.set_ylabel('clearance (m)')
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f'{title}: every link (collision spheres) from the objects\' bodies '
                 '(solid) and above the table (dotted); below 0: contact')
    fig.tight_layout()
    return save_png(fig, path)
