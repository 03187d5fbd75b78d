"""Recover a rosbag2 folder whose recorder died (SIGKILL, power cut): ``coadapt-bag-reindex``.

What ``ros2 bag reindex`` does for a bag written by ``bag_recorder`` (or any rosbag2 writer):
rebuild ``metadata.yaml`` from the storage file. For MCAP it first repairs the file itself: a
killed writer leaves complete records (schemas, channels, chunks flushed every
``flush_interval`` seconds) followed by a torn one and no footer; the torn tail is cut off
and a data-end record plus a footer without summary are appended, which every MCAP reader
accepts (the ``rosbags`` reader scans such a file). sqlite3 databases need no repair (the
recorder commits every ``flush_interval``; an uncommitted transaction is rolled back by
SQLite itself).

A bag still being recorded is refused: ``bag_recorder`` holds a lock (``flock``) on its
storage file while it writes (:func:`hold_recording_lock`), which the system drops when the
process dies, however it dies; cutting the "torn" tail of a live file would destroy the record
being written and everything the recorder appends after it.

No rclpy here: usable from scripts and tests. Run:
``coadapt-bag-reindex <bag folder> [--force]``.
"""

import argparse
import fcntl
import os
from pathlib import Path
import struct
import sys

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import dump_qos_v9
import yaml

from coadapt_ros.util.fileio import atomic_write_bytes

MAGIC = b'\x89MCAP0\r\n'
_HEADER, _FOOTER, _DATA_END = 0x01, 0x02, 0x0F
#: Records a torn file may end with intact (opcodes of the MCAP data section).
_DATA_RECORDS = {0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C, 0x0D,
                 0x0E}
_RECORD_PREFIX = 9  # opcode (1 byte) + length (uint64)


def scan_mcap(path):
    """Return (end of the last complete record, whether the file is complete) of an MCAP file.

    Parameters
    ----------
    path : pathlib.Path

    Raises
    ------
    ValueError
        If the file is not MCAP (no magic, no header record).
    """
    size = path.stat().st_size
    with open(path, 'rb') as stream:
        magic = stream.read(8)
        if magic != MAGIC and MAGIC.startswith(magic):
            raise ValueError(f'{path} holds {size} bytes, not even the MCAP header: its '
                             'recorder died before it flushed anything (nothing was recorded)')
        if magic != MAGIC:
            raise ValueError(f'{path} is not an MCAP file (no magic bytes)')
        offset, first = 8, True
        while True:
            prefix = stream.read(_RECORD_PREFIX)
            if len(prefix) < _RECORD_PREFIX:
                return offset, False
            opcode, length = prefix[0], struct.unpack('<Q', prefix[1:])[0]
            if first and opcode != _HEADER:
                raise ValueError(f'{path} does not start with an MCAP header record')
            first = False
            end = offset + _RECORD_PREFIX + length
            if opcode == _DATA_END:
                return end if end <= size else offset, end <= size
            if opcode not in _DATA_RECORDS or end > size:
                return offset, False  # torn, or garbage after the last good record
            stream.seek(end)
            offset = end


def repair_mcap(path):
    """Cut a torn MCAP file after its last complete record and close it; return bytes cut.

    A file that is complete already is left as it is (0 is returned).
    """
    end, complete = scan_mcap(path)
    if complete:
        return 0
    size = path.stat().st_size
    data_end = bytes([_DATA_END]) + struct.pack('<Q', 4) + struct.pack('<I', 0)
    # footer: summary start 0 (no summary), summary offset start 0, summary crc 0
    footer = bytes([_FOOTER]) + struct.pack('<Q', 20) + struct.pack('<QQI', 0, 0, 0)
    with open(path, 'r+b') as stream:
        stream.truncate(end)
        stream.seek(end)
        stream.write(data_end + footer + MAGIC)
        stream.flush()
    return size - end


def hold_recording_lock(storage_file):
    """Take the lock that marks ``storage_file`` as being recorded; return its descriptor.

    Held until ``os.close`` of the returned descriptor or the end of the process.

    Raises
    ------
    ValueError
        If another process (or descriptor) holds it: the file is being recorded.
    """
    fd = os.open(storage_file, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ValueError(f'{storage_file} is being recorded (a running recorder holds it); '
                         'stop the recorder first: it closes the bag itself') from None
    return fd


def storage_file_of(bag):
    """Return the one .mcap or .db3 file of a bag folder, or raise ValueError."""
    files = sorted(p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))
    if len(files) != 1:
        raise ValueError(f'{bag} holds {len(files)} .mcap/.db3 files; exactly one is needed')
    return files[0]


def metadata_for(storage_file):
    """Return the ``metadata.yaml`` dict (rosbag2 version 9) of one storage file."""
    with Reader(storage_file) as reader:
        counts = {c.id: c.msgcount for c in reader.connections}
        start = reader.start_time if reader.message_count else 0
        duration = max(0, reader.end_time - 1 - start) if reader.message_count else 0
        count = int(reader.message_count)
        topics = [{
            'topic_metadata': {
                'name': c.topic, 'type': c.msgtype,
                'serialization_format': c.ext.serialization_format,
                'offered_qos_profiles': dump_qos_v9(c.ext.offered_qos_profiles),
                'type_description_hash': c.digest or ''},
            'message_count': int(counts[c.id])} for c in reader.connections]
    identifier = 'mcap' if storage_file.suffix == '.mcap' else 'sqlite3'
    return {'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': identifier,
        'relative_file_paths': [storage_file.name],
        'duration': {'nanoseconds': int(duration)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': count, 'topics_with_message_count': topics,
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': storage_file.name,
                   'starting_time': {'nanoseconds_since_epoch': int(start)},
                   'duration': {'nanoseconds': int(duration)}, 'message_count': count}],
        'custom_data': None, 'ros_distro': 'rosbags'}}


def reindex(bag, force=False):
    """Make a bag folder readable again; return a summary dict.

    Parameters
    ----------
    bag : str or pathlib.Path
        The bag folder.
    force : bool
        Rewrite ``metadata.yaml`` even if there is one (it is kept as ``metadata.yaml.bak``).

    Returns
    -------
    dict
        ``storage_file``, ``bytes_cut`` (the torn MCAP tail), ``message_count``, ``topics``.

    Raises
    ------
    ValueError
        If the folder holds no single storage file, metadata.yaml exists and not ``force``,
        or the bag is being recorded.
    """
    bag = Path(bag)
    if not bag.is_dir():
        raise ValueError(f'{bag} is not a bag folder')
    target = bag / 'metadata.yaml'
    if target.exists() and not force:
        raise ValueError(f'{target} exists: the bag was closed properly (use --force to '
                         'rebuild it anyway)')
    storage_file = storage_file_of(bag)
    lock = hold_recording_lock(storage_file)  # no recorder can be writing it meanwhile
    try:
        cut = repair_mcap(storage_file) if storage_file.suffix == '.mcap' else 0
        metadata = metadata_for(storage_file)
        if target.exists():
            atomic_write_bytes(bag / 'metadata.yaml.bak', target.read_bytes())
        atomic_write_bytes(target, yaml.safe_dump(metadata, sort_keys=False).encode())
    finally:
        os.close(lock)
    info = metadata['rosbag2_bagfile_information']
    return {'storage_file': str(storage_file), 'bytes_cut': int(cut),
            'message_count': info['message_count'],
            'topics': {t['topic_metadata']['name']: t['message_count']
                       for t in info['topics_with_message_count']}}


def main(argv=None):
    """Run ``coadapt-bag-reindex``; return the exit status (0 done, 1 failed)."""
    parser = argparse.ArgumentParser(
        prog='coadapt-bag-reindex',
        description='Rebuild metadata.yaml of a bag whose recorder was killed (repairing a '
                    'torn MCAP file first), like "ros2 bag reindex".')
    parser.add_argument('bag', help='the bag folder')
    parser.add_argument('--force', action='store_true',
                        help='rebuild metadata.yaml even if it exists (kept as .bak)')
    options = parser.parse_args(argv)
    try:
        summary = reindex(options.bag, options.force)
    except (OSError, ValueError) as error:
        print(f'coadapt-bag-reindex: {error}', file=sys.stderr)
        return 1
    except Exception as error:  # noqa: B902 - e.g. rosbags' ReaderError: say it in one line
        print(f'coadapt-bag-reindex: cannot read {options.bag}: {error}', file=sys.stderr)
        return 1
    print(f"{summary['storage_file']}: {summary['message_count']} message(s) on "
          f"{len(summary['topics'])} topic(s); {summary['bytes_cut']} torn byte(s) cut; "
          'metadata.yaml written')
    return 0


if __name__ == '__main__':
    sys.exit(main())
