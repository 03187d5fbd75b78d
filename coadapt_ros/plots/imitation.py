"""Figures of the movement-imitation stage: the learned ProMP and tool paths (paper Fig. 3).

All functions draw with matplotlib's Agg backend into a PNG file and return its path.
"""

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)
import numpy as np  # noqa: E402

from coadapt_ros.plots._figures import save_png  # noqa: E402
from coadapt_ros.resampling import resample  # noqa: E402

TABLE_Z = -0.1
#: Line styles of the tool paths, so the figures read the same way.
PATH_STYLES = {
    'prior mean': {'color': 'tab:gray', 'linestyle': '--'},
    'conditioned mean': {'color': 'tab:blue', 'linewidth': 2.2},
    'held-out demonstration': {'color': 'tab:green', 'linestyle': ':', 'linewidth': 2.2},
}


def _band(ax, phase, mean, var, color, label):
    std = np.sqrt(np.clip(var, 0.0, None))
    ax.fill_between(phase, mean - 2.0 * std, mean + 2.0 * std, color=color, alpha=0.25,
                    linewidth=0.0, label=f'{label} \u00b12\u03c3')
    ax.plot(phase, mean, color=color, linewidth=1.8, label=f'{label} mean')


def plot_promp(promp, demos, path, conditioned=None, joint_names=None, held_out=None,
               title='ProMP learned from demonstrations'):
    """Plot every joint's trajectory distribution with the demonstrations behind it.

    Parameters
    ----------
    promp : ProMP
        Fitted primitive (its mean and +-2 sigma band are drawn).
    demos : sequence of array_like, each shape (T_i, d)
        Demonstrations, drawn thin and grey over normalised time.
    path : str or Path
        PNG to write.
    conditioned : ProMP, optional
        A conditioned primitive, drawn on top with its own band and its start/goal marked.
    joint_names : sequence of str, optional
        Subplot titles; default ``joint 1 ... joint d``.
    held_out : array_like, shape (T, d), optional
        A demonstration not used for fitting (the "true" movement for the conditioning).
    title : str

    Returns
    -------
    Path
    """
    d = promp.n_joints
    names = joint_names or [f'joint {j + 1}' for j in range(d)]
    phase = promp.phase
    fig, axes = plt.subplots(2, (d + 1) // 2, figsize=(3.3 * ((d + 1) // 2), 6.2),
                             sharex=True, squeeze=False)
    axes = axes.ravel()
    mean, var = promp.mean(), promp.variance()
    if conditioned is not None:
        c_mean, c_var = conditioned.mean(), conditioned.variance()
    for j in range(d):
        ax = axes[j]
        for i, demo in enumerate(demos):
            ax.plot(phase, resample(np.asarray(demo, float), promp.n_steps)[:, j],
                    color='0.6', linewidth=0.6, alpha=0.6,
                    label='demonstrations' if i == 0 else None)
        _band(ax, phase, mean[:, j], var[:, j], 'tab:orange', 'prior')
        if conditioned is not None:
            _band(ax, phase, c_mean[:, j], c_var[:, j], 'tab:blue', 'conditioned')
            ax.plot([0.0, 1.0], c_mean[[0, -1], j], 'kx', markersize=7,
                    label='start / goal')
        if held_out is not None:
            ax.plot(phase, resample(np.asarray(held_out, float), promp.n_steps)[:, j],
                    color='tab:green', linestyle=':', linewidth=2.0,
                    label='held-out demonstration')
        ax.set_title(names[j], fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_ylabel('rad', fontsize=8)
    for ax in axes[d:]:
        ax.set_visible(False)
    for ax in axes[-((d + 1) // 2):]:
        ax.set_xlabel('phase')
    handles, labels = axes[0].get_legend_handles_labels()
    if d < len(axes):
        axes[d].set_visible(True)
        axes[d].axis('off')
        axes[d].legend(handles, labels, loc='center', fontsize=8)
    else:
        fig.legend(handles, labels, loc='lower center', ncol=4, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def _tool_points(kin, trajectory):
    arr = np.asarray(trajectory, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.shape[-1] == 3:
        return arr
    if arr.shape[-1] != kin.n_joints:
        raise ValueError(f'a tool path must be (T, 3) points or (T, {kin.n_joints}) joints, '
                         f'got shape {arr.shape}')
    return kin.fk(arr)


def plot_tool_paths(kin, paths_dict, path, start=None, goal=None, table_z=TABLE_Z,
                    background=None, title='Movement imitation: tool paths'):
    """Plot tool paths in 3D over the table, like the paper's Fig. 3(a).

    Parameters
    ----------
    kin : ArmKinematics
        Used to turn joint trajectories into tool points.
    paths_dict : dict
        Label -> trajectory, either joints (T, n_joints) or tool points (T, 3). Labels in
        :data:`PATH_STYLES` ('prior mean', 'conditioned mean', 'held-out demonstration')
        get their fixed style.
    path : str or Path
        PNG to write.
    start, goal : array_like, shape (n_joints,) or (3,), optional
        Drawn as crosses.
    table_z : float
        Height of the table surface drawn under the paths (m); None for no table.
    background : sequence of trajectories, optional
        E.g. the training demonstrations, drawn thin and grey.
    title : str

    Returns
    -------
    Path
    """
    fig = plt.figure(figsize=(7.5, 6.0))
    ax = fig.add_subplot(1, 1, 1, projection='3d')
    everything = []
    for i, traj in enumerate(background or []):
        pts = _tool_points(kin, traj)
        everything.append(pts)
        ax.plot(*pts.T, color='0.65', linewidth=0.6, alpha=0.6,
                label='demonstrations' if i == 0 else None)
    for k, (label, traj) in enumerate(paths_dict.items()):
        pts = _tool_points(kin, traj)
        everything.append(pts)
        style = PATH_STYLES.get(label, {'color': f'C{k + 3}'})
        ax.plot(*pts.T, label=label, **style)
    for name, point, marker in (('start', start, 'x'), ('goal', goal, 'X')):
        if point is not None:
            pts = _tool_points(kin, point)
            everything.append(pts)
            ax.scatter(*pts.T, color='k', marker=marker, s=80, label=name, depthshade=False)
    if table_z is not None and everything:
        allpts = np.vstack(everything)
        lo, hi = allpts[:, :2].min(axis=0) - 0.05, allpts[:, :2].max(axis=0) + 0.05
        gx, gy = np.meshgrid([lo[0], hi[0]], [lo[1], hi[1]])
        ax.plot_surface(gx, gy, np.full_like(gx, table_z), color='tan', alpha=0.25)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_zlabel('z (m)')
    ax.set_title(title)
    ax.legend(fontsize=8, loc='upper left')
    ax.view_init(elev=25, azim=-135)
    fig.tight_layout()
    return save_png(fig, path)


def imitation_figures(output, demos=None, kin=None, held_out=0, noise=1e-6):
    """Fit a ProMP without one demonstration, condition it on that one's ends, plot both.

    The stage-1 showcase of ``make demo``: ``promp.png`` (joint trajectories with the
    +-2 sigma bands, the demonstrations behind) and ``tool_paths.png`` (3D, as Fig. 3).

    Parameters
    ----------
    output : str or Path
        Folder for the PNGs.
    demos : list of ndarray, each (T_i, 7), optional
        Default: the shipped demonstrations.
    kin : ArmKinematics, optional
        Default Baxter's left arm.
    held_out : int
        Index of the demonstration left out and used as the "true" movement.
    noise : float
        Conditioning noise variance (rad^2).

    Returns
    -------
    dict
        ``{'promp': Path, 'tool_paths': Path, 'rmse': float}`` with the RMSE (rad) of the
        conditioned mean against the held-out demonstration.
    """
    from coadapt_ros.demonstrations import load_demonstrations
    from coadapt_ros.kinematics import ArmKinematics
    from coadapt_ros.promp import ProMP

    kin = kin or ArmKinematics.baxter_left()
    demos = load_demonstrations() if demos is None else list(demos)
    if not 0 <= held_out < len(demos) or len(demos) < 3:
        raise ValueError(f'held_out must index one of at least 3 demonstrations, '
                         f'got {held_out} of {len(demos)}')
    train = demos[:held_out] + demos[held_out + 1:]
    prior = ProMP().fit(train)
    truth = resample(np.asarray(demos[held_out], float), prior.n_steps)
    conditioned = prior.condition(truth[0], truth[-1], noise=noise)
    output = Path(output)
    title = f'ProMP learned from {len(train)} demonstrations'
    if prior.selection is not None:  # the settings chosen by held-out error, and that error
        title += (f' (shrinkage {prior.shrinkage_used:.3g}, ridge '
                  f'{prior.covariance_ridge_used:g}: LOO median '
                  f'{prior.selection["cv_error_median"]:.3f} rad)')
    promp_png = plot_promp(prior, train, output / 'promp.png', conditioned=conditioned,
                           joint_names=kin.joint_names, held_out=truth, title=title)
    tools_png = plot_tool_paths(
        kin, {'prior mean': prior.mean(), 'conditioned mean': conditioned.mean(),
              'held-out demonstration': truth},
        output / 'tool_paths.png', start=truth[0], goal=truth[-1], background=train)
    rmse = float(np.sqrt(np.mean((conditioned.mean() - truth) ** 2)))
    return {'promp': promp_png, 'tool_paths': tools_png, 'rmse': rmse}
