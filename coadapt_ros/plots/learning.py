"""Figures of the rewards-learning stage: learning curve, 3D tool paths, joint trajectories.

All functions draw with matplotlib's Agg backend into a PNG file and return its path.
"""

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402

from coadapt_ros.plots._figures import save_png  # noqa: E402

#: Line styles of the usual trajectories, so every figure reads the same way.
STYLES = {
    'imitation': {'color': 'tab:gray', 'linestyle': '--'},
    'adapted (initial weights)': {'color': 'tab:red'},
    'feedback': {'color': 'tab:green', 'linestyle': ':', 'linewidth': 2.5},
    'adapted (learned weights)': {'color': 'tab:blue'},
    'optimal (true weights)': {'color': 'tab:purple', 'linestyle': '-.'},
}


def plot_learning_curve(curves, path, title='Learning curve under a fixed feedback'):
    """Plot the learning error e(i) against the feedback iteration.

    Parameters
    ----------
    curves : dict
        Label -> sequence of errors ``e(0), e(1), ...`` (rad^2).
    path : str or Path
        PNG file to write.
    title : str
        Figure title.

    Returns
    -------
    Path
        The written file.
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for label, errors in curves.items():
        errors = np.asarray(errors, dtype=float)
        ax.plot(np.arange(len(errors)), errors, marker='o', label=label)
    ax.set_xlabel('iteration i')
    ax.set_ylabel('e(i) = mean ||ybar(t) - y(t)||^2 (rad^2)')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_png(fig, path)


def plot_joint_trajectories(y_D, var_D, trajectories, path, joint_names=None,
                            title='Joint trajectories'):
    """Plot each joint over time with the ProMP mean and its +-2 sigma band.

    Parameters
    ----------
    y_D, var_D : array_like, shape (T, d)
        Imitation mean and variance.
    trajectories : dict
        Label -> joint trajectory, shape (T, d).
    path : str or Path
        PNG file to write.
    joint_names : sequence of str, optional
        Subplot titles.
    title : str
        Figure title.

    Returns
    -------
    Path
        The written file.
    """
    mean = np.asarray(y_D, dtype=float)
    sigma = np.sqrt(np.clip(np.asarray(var_D, dtype=float), 0.0, None))
    steps, joints = mean.shape
    names = joint_names or [f'joint {j}' for j in range(joints)]
    cols = 4
    rows = int(np.ceil(joints / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    time = np.arange(steps)
    for j, ax in enumerate(axes.ravel()):
        if j >= joints:
            ax.axis('off')
            continue
        ax.fill_between(time, mean[:, j] - 2 * sigma[:, j], mean[:, j] + 2 * sigma[:, j],
                        color='tab:gray', alpha=0.25, label='ProMP +-2 sigma')
        ax.plot(time, mean[:, j], label='imitation', **STYLES['imitation'])
        for label, trajectory in trajectories.items():
            ax.plot(time, np.asarray(trajectory)[:, j], label=label, **STYLES.get(label, {}))
        ax.set_title(names[j], fontsize=9)
        ax.set_xlabel('t', fontsize=8)
        ax.set_ylabel('rad', fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc='lower right', fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def plot_learning_curves(panels, path):
    """Plot fixed-feedback learning curves, one panel per feedback kind and scenario.

    Parameters
    ----------
    panels : dict
        Panel title -> {rule: curve} with ``curve['errors']`` (7 joints) and
        ``curve['errors_3']`` (s0, s1, e0), sequences of e(0), e(1), ... (rad^2).
    path : str or Path
        PNG file to write.

    Returns
    -------
    Path
        The written file.
    """
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(4.6 * max(len(panels), 1), 3.8),
                             squeeze=False)
    for ax, (title, curves) in zip(axes[0], panels.items()):
        for index, (rule, curve) in enumerate(curves.items()):
            color = f'C{index}'
            for key, style, joints in (('errors', '-', '7 joints'),
                                       ('errors_3', '--', 's0, s1, e0')):
                errors = np.asarray(curve[key], dtype=float)
                ax.plot(np.arange(len(errors)), errors, style, marker='o', markersize=3,
                        color=color, label=f'{rule} ({joints})')
        ax.set_xlabel('iteration i')
        ax.set_ylabel('e(i) (rad^2)')
        ax.set_title(title)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle('Learning curves under a fixed feedback (synthetic corrections)')
    fig.tight_layout()
    return save_png(fig, path)
