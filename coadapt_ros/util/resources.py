"""Find the package's share files (config/, urdf/, data/) under colcon, pip or a checkout."""

import os
import sys
from pathlib import Path

PACKAGE = 'coadapt_ros'


def _candidates():
    try:  # colcon / a sourced ROS install: the ament index knows the share directory
        from ament_index_python.packages import get_package_share_directory
        yield Path(get_package_share_directory(PACKAGE))
    except Exception:  # noqa: B902 - not indexed (pip or a source checkout): fall back below
        pass
    here = Path(__file__).resolve().parents[1]  # the coadapt_ros package
    yield here.parent  # source checkout or editable install: config/ sits next to the package
    for prefix in {os.environ.get('VIRTUAL_ENV', ''), sys.prefix}:
        if prefix:
            yield Path(prefix) / 'share' / PACKAGE


def share_dir():
    """Return the directory that holds ``config/`` and ``urdf/`` of this package."""
    for candidate in _candidates():
        if (candidate / 'urdf').is_dir() and (candidate / 'config').is_dir():
            return candidate
    raise FileNotFoundError(f'cannot find the share directory of {PACKAGE} '
                            '(looked in the ament index, next to the package and under '
                            'sys.prefix/share)')


def share_path(*parts):
    """Return the path of a file below the share directory (e.g. urdf/table.urdf)."""
    return share_dir().joinpath(*parts)


def urdf_path(value, default, what='urdf'):
    """Return the URDF file a parameter names, checked to exist.

    Parameters
    ----------
    value : str
        Empty: ``default``; an absolute path (``~`` expanded); otherwise a name under the
        package's ``urdf/`` share folder (e.g. ``table.urdf``), else relative to the current
        directory.
    default : str
        File name under ``urdf/`` used when ``value`` is empty.
    what : str
        The parameter's name, for the error message.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        If the file does not exist, naming where it was looked for.
    """
    text = str(value).strip() or default
    path = Path(text).expanduser()
    if path.is_absolute():
        candidates = [path]
    else:
        candidates = [share_dir() / 'urdf' / path, Path.cwd() / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ValueError(f'{what}: no URDF file {text!r} (looked for '
                     f'{" and ".join(str(c) for c in candidates)})')
