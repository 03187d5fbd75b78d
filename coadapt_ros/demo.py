"""`make demo`: the project's main job, end to end.

Stage 0 (always): load the arm and show the forward kinematics of a sample trajectory.
"""

import argparse
from pathlib import Path
import sys

import numpy as np


def sample_transfer(kin, n_steps=200):
    """Return a table-top transfer (n_steps, 7) built by IK along a lifted tool path."""
    start, goal = np.array([0.75, 0.5, -0.06]), np.array([0.72, 0.02, -0.06])
    phase = np.linspace(0.0, 1.0, n_steps)
    smooth = phase ** 3 * (10 - 15 * phase + 6 * phase ** 2)  # minimum-jerk timing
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
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from coadapt_ros.kinematics import ArmKinematics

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
    path = Path(output) / 'kinematics_showcase.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f'tool start {np.round(tool[0], 3)} m, goal {np.round(tool[-1], 3)} m, '
          f'peak height {tool[:, 2].max():.3f} m')
    return path


def main(argv=None):
    """Run the demo; ``--output DIR`` receives every PNG and table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', default='out/demo', help='folder for plots and tables')
    args = parser.parse_args(argv)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    print(f'[demo] kinematics showcase -> {showcase_kinematics(output)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
