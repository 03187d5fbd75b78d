"""Write files atomically, so that a crash leaves either the old or the new file, never a mix.

Every write goes to a temporary file in the destination's folder (a rename across file systems
is not atomic), is fsynced, renamed over the destination with ``os.replace`` and then the
folder is fsynced so that the rename itself survives a power cut (POSIX). Pure Python.
"""

import os
from pathlib import Path
import tempfile


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` atomically (temp file, fsync, rename, fsync the folder).

    Parameters
    ----------
    path : str or Path
        Destination file; its folder must exist.
    data : bytes
        The whole new content.

    Notes
    -----
    On any error (including KeyboardInterrupt) the temporary file is removed, the old file is
    left as it was and the error propagates.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f'atomic_write_bytes needs bytes, got {type(data).__name__}')
    path = Path(path)
    if path.is_dir():
        raise ValueError(f'cannot write {path}: it is a folder')
    handle, temp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix='.tmp')
    try:
        with os.fdopen(handle, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        if os.path.exists(temp):
            os.unlink(temp)
        raise
    fsync_dir(path.parent)


def atomic_write_text(path, text, encoding='utf-8'):
    """Write ``text`` to ``path`` atomically, encoded, with no newline translation.

    Parameters
    ----------
    path : str or Path
        Destination file; its folder must exist.
    text : str
        The whole new content (line endings are written as they are).
    encoding : str, optional
        Text encoding, UTF-8 by default.
    """
    if not isinstance(text, str):
        raise ValueError(f'atomic_write_text needs a str, got {type(text).__name__}')
    atomic_write_bytes(path, text.encode(encoding))


def fsync_dir(folder):
    """Fsync a folder so that a rename in it survives a power cut (POSIX).

    Parameters
    ----------
    folder : str or Path
        The folder; on platforms without folder descriptors this does nothing.
    """
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # platforms without directory descriptors
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
