"""What the figure modules share: saving a finished figure as PNG, drawing an obstacle sphere."""

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)


def save_png(fig, path, dpi=110):
    """Save ``fig`` as PNG at ``path`` (folders created), close it and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The finished figure; it is closed afterwards.
    path : str or Path
        Destination PNG file.
    dpi : float
        Resolution.

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def draw_sphere(ax, center, radius, color, alpha=0.25):
    """Draw a translucent sphere (an obstacle's safety zone) into a 3D axes ``ax``.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D
    center : array_like, shape (3,)
        Centre (m).
    radius : float
        Radius (m).
    color : str
    alpha : float
    """
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    ax.plot_surface(center[0] + radius * np.cos(u) * np.sin(v),
                    center[1] + radius * np.sin(u) * np.sin(v),
                    center[2] + radius * np.cos(v), color=color, alpha=alpha, linewidth=0)
