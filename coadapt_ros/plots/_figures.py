"""What the figure modules share: saving a finished figure as PNG."""

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend is chosen first)


def save_png(fig, path):
    """Save ``fig`` as PNG at ``path`` (folders created), close it and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The finished figure; it is closed afterwards.
    path : str or Path
        Destination PNG file.

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
