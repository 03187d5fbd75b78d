"""Figures of the movement-imitation stage: the learned ProMP and tool paths (paper Fig. 3).

All functions draw with matplotlib's Agg backend into a PNG file and return its path.
"""

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)
import numpy as np  # noqa: E402

from coadapt_ros.plots._figures import save_png  # noqa: E402
from coadapt_ros.plots.tool_paths import plot_tool_paths  # noqa: E402
from coadapt_ros.util.resampling import resample  # noqa: E402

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
    tool = kin.fk(truth)
    tools_png = plot_tool_paths(
        {'prior mean': kin.fk(prior.mean()), 'conditioned mean': kin.fk(conditioned.mean()),
         'held-out demonstration': tool}, None, output / 'tool_paths.png',
        'Movement imitation: tool paths', styles=PATH_STYLES, table_z=TABLE_Z,
        background=[kin.fk(np.asarray(demo, float)) for demo in train], start=tool[0],
        goal=tool[-1], pad=0.05, view=(25, -135))
    rmse = float(np.sqrt(np.mean((conditioned.mean() - truth) ** 2)))
    return {'promp': promp_png, 'tool_paths': tools_png, 'rmse': rmse}
