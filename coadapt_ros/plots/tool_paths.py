"""The one 3D tool-path figure: labelled paths over the table, around the obstacle spheres.

Every stage draws its tool paths with :func:`draw_tool_paths` (into an axes of its own figure)
or :func:`plot_tool_paths` (a figure of its own, written as PNG).
"""

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402

from coadapt_ros.plots._figures import draw_sphere, save_png  # noqa: E402

#: Colours of the obstacle spheres, one per obstacle in turn.
OBSTACLE_COLORS = ('tab:orange', 'tab:blue', 'tab:green', 'tab:purple', 'tab:brown')


def _points(label, points):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'tool path {label!r} must have shape (T, 3), got {points.shape}')
    return points


def draw_tool_paths(ax, paths, scene=None, styles=None, table_z=None, background=(),
                    start=None, goal=None, pad=0.1, view=None):
    """Draw tool paths into a 3D axes, with the obstacles and the table, metres to scale.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D
    paths : dict
        Label -> tool points, shape (T, 3) (m).
    scene : Scene, optional
        Its obstacles (spheres of radius ``d_k``) and its table surface are drawn.
    styles : dict, optional
        Label -> matplotlib line style; other labels take the colour cycle.
    table_z : float, optional
        Table height (m) when there is no ``scene``; neither: no table.
    background : sequence of array_like, each shape (T_i, 3)
        Drawn thin and grey (e.g. the demonstrations).
    start, goal : array_like, shape (3,), optional
        Drawn as black markers.
    pad : float
        Margin (m) of the axes around everything drawn.
    view : (float, float), optional
        Elevation and azimuth (degrees).
    """
    if not paths:
        raise ValueError('no tool paths to plot')
    styles = styles or {}
    paths = {label: _points(label, points) for label, points in paths.items()}
    background = [_points('background', points) for points in background]
    everything = list(paths.values()) + background
    for i, points in enumerate(background):
        ax.plot(*points.T, color='0.65', linewidth=0.6, alpha=0.6,
                label='demonstrations' if i == 0 else None)
    for k, (label, points) in enumerate(paths.items()):
        ax.plot(*points.T, label=label, **styles.get(label, {'color': f'C{k}'}))
    obstacles = scene.obstacles if scene is not None else ()
    for k, obstacle in enumerate(obstacles):
        draw_sphere(ax, obstacle.center, obstacle.radius,
                    OBSTACLE_COLORS[k % len(OBSTACLE_COLORS)])
        ax.text(*(obstacle.center + [0.0, 0.0, obstacle.radius + 0.01]),
                f'{obstacle.kind} {k}', fontsize=8)
        everything.append(obstacle.center + np.outer([-1.0, 1.0], np.full(3, obstacle.radius)))
    for name, point, marker in (('start', start, 'o'), ('goal', goal, 'x')):
        if point is not None:
            point = _points(name, np.reshape(point, (1, 3)))
            everything.append(point)
            ax.scatter(*point.T, color='black', marker=marker, s=40, label=name,
                       depthshade=False)
    every = np.vstack(everything)
    low, high = every.min(axis=0) - pad, every.max(axis=0) + pad
    table = scene.table.surface_height if scene is not None else table_z
    if table is not None:
        xx, yy = np.meshgrid([low[0], high[0]], [low[1], high[1]])
        ax.plot_surface(xx, yy, np.full_like(xx, table), color='tan', alpha=0.3, linewidth=0)
        low[2] = min(low[2], table - 0.02)
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), zlim=(low[2], high[2]),
           xlabel='x (m)', ylabel='y (m)', zlabel='z (m)')
    ax.set_box_aspect(high - low)   # metres look like metres on every axis
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    if view is not None:
        ax.view_init(elev=view[0], azim=view[1])


def plot_tool_paths(paths, scene, path, title='Tool paths', **options):
    """Plot tool paths in 3D (:func:`draw_tool_paths`) and write the figure as PNG.

    Parameters
    ----------
    paths : dict
        Label -> tool points, shape (T, 3) (m).
    scene : Scene or None
        Obstacles and table; None: none (or ``table_z=`` in ``options``).
    path : str or Path
        PNG file to write.
    title : str
        Figure title.
    **options
        Passed to :func:`draw_tool_paths` (styles, table_z, background, start, goal, pad,
        view).

    Returns
    -------
    Path
        The written file.
    """
    fig = plt.figure(figsize=(7.0, 5.5))
    ax = fig.add_subplot(projection='3d')
    draw_tool_paths(ax, paths, scene, **options)
    ax.set_title(title)
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)
