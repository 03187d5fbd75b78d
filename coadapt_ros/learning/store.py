"""The weight store: reward weights per object in a YAML file, with a replayable history.

Preferences belong to the object being manipulated (a leaking bottle goes around bowls, a knife
above a duck toy), so weights are stored per key: the obstacle weights ``w_O`` per (manipulated
kind, obstacle kind) and the rest (``w_D``, ``w_C``, ``w_B``, ``w_S`` and the posture weights
``w_P``) per manipulated kind. Each key has its own iteration count and hence its own learning
rate schedule; a key that was never updated uses the initial weights (the paper's). A stored
file without ``w_P`` loads with the initial posture weights (zeros).
"""

import dataclasses
import datetime
import json
import os
from pathlib import Path

import numpy as np
import yaml

from coadapt_ros import rewards
from coadapt_ros.util.fileio import atomic_write_bytes, fsync_dir
from coadapt_ros.util.jsonable import to_plain
from coadapt_ros.scene import check_context_name

STORE_FORMAT = 'coadapt_ros/reward_weights'
STORE_VERSION = 1
#: Per manipulated kind: fields every stored entry has, and fields it may lack (then initial).
_BASE_FIELDS = ('w_D', 'w_C', 'w_B', 'w_S')
_OPTIONAL_FIELDS = ('w_P',)
_BOX_TOLERANCE = 1e-9
#: Most manipulated-object kinds one store holds (each has its own weights).
MAX_OBJECTS = 100
#: Most obstacle kinds per manipulated object.
MAX_OBSTACLE_KINDS = 100


class WeightStore:
    """Reward weights per object, kept in a human-readable YAML file with a history.

    Parameters
    ----------
    path : str or Path
        The YAML file. Loaded and validated if it exists (a broken file raises ValueError and
        is left untouched); created on the first update otherwise.
    history_path : str or Path, optional
        JSON-lines file that gets one line per update, reset, rollback and recovery (time,
        key, old and new weights, error, alpha, and the change: ``changes`` maps each entry
        that changed to its new value, None when removed; a reset starts from nothing).
        Replaying the lines gives the state after any of them (rollback). Defaults to
        ``path`` with the suffix ``.history.jsonl``.
    initial : RewardWeights, optional
        Weights of keys never updated; ``RewardWeights.initial()`` (the paper's) by default.
        They must lie inside the box C (ValueError otherwise), as every update does.

    Notes
    -----
    Every write goes to a temporary file in the same directory, is fsynced and renamed over
    the file (``os.replace``), then the directory is fsynced; the previous version is kept as
    ``<path>.bak``. The file ends with ``complete: true`` so that a file truncated at a line
    boundary is detected. The weights file is written before the history line; if a crash
    comes between the two, the next start finds that the history does not replay to the file
    and appends a ``recovered`` line with the difference, so the two agree again. A line cut
    short by a crash mid-append is left out of :meth:`history` (:meth:`torn_lines` names it)
    and named in that ``recovered`` line; the next line starts on a line of its own. Names are
    bounded (:data:`MAX_NAME_LENGTH`, :data:`MAX_OBJECTS`, :data:`MAX_OBSTACLE_KINDS`).
    """

    def __init__(self, path, history_path=None, initial=None):
        self.path = check_weights_path(path)
        self.history_path = (Path(history_path) if history_path is not None
                             else self.path.with_suffix('.history.jsonl'))
        self.backup_path = self.path.with_name(self.path.name + '.bak')
        if initial is not None and not isinstance(initial, rewards.RewardWeights):
            raise ValueError(f'initial must be RewardWeights, got {type(initial).__name__}')
        self.initial = initial if initial is not None else rewards.RewardWeights.initial()
        # every weight the store gives out lies in C: the initial ones too
        _check_in_box(self.initial, tuple(sorted(self.initial.obstacle)), 'initial')
        self._objects = {}
        if self.path.exists():
            self._objects = _parse_store(self.path.read_bytes(), str(self.path), self.initial)
            self._reconcile()

    def _reconcile(self):
        """Append a ``recovered`` history line if the history does not replay to the file.

        Also when a line was torn by a crash mid-append (:meth:`torn_lines`) and no
        ``recovered`` line names it yet: the entry says which lines were left out.
        """
        try:
            entries, torn = self._read_history()
            replayed = _replay(entries, len(entries))
        except ValueError:
            return  # an unreadable history is reported by history() to whoever reads it
        noted = {n for entry in entries if isinstance(entry.get('torn_lines'), list)
                 for n in entry['torn_lines']}
        torn = [number for number in torn if number not in noted]
        changes = _changes(replayed, self._objects)
        if not (changes or torn or (not entries and self._objects)):
            return
        event = {'event': 'recovered', 'time': _now(), 'changes': changes,
                 'reason': 'the weights file differs from the history (a crash between the '
                           'weights write and the history append?): the file is kept and the '
                           'difference recorded'}
        if torn:
            event['torn_lines'] = torn
            event['reason'] = (f'history line(s) {", ".join(map(str, torn))} cut short by a '
                               'crash while appended (left out of the history); the weights '
                               'file is kept and the difference recorded')
        _append_line(self.history_path, json.dumps(event, sort_keys=True))

    # ---- reading
    def iterations(self, manipulated, obstacle_kind=None):
        """Return how many feedbacks a key has had (0 if never updated).

        Parameters
        ----------
        manipulated : str
            Manipulated object kind (the base weights' key).
        obstacle_kind : str, optional
            With it, the (manipulated, obstacle kind) key of the obstacle weights.
        """
        entry = self._objects.get(_name(manipulated, 'manipulated kind'))
        if entry is None:
            return 0
        if obstacle_kind is None:
            return entry['iterations']
        obstacle = entry['obstacles'].get(_name(obstacle_kind, 'obstacle kind'))
        return 0 if obstacle is None else obstacle['iterations']

    def weights_for(self, manipulated, obstacle_kinds):
        """Return the RewardWeights to adapt with for one context.

        Parameters
        ----------
        manipulated : str
            Manipulated object kind.
        obstacle_kinds : iterable of str
            Obstacle kinds in the scene.

        Returns
        -------
        RewardWeights
            Learned weights of the keys that have some, the initial weights otherwise.
        """
        return _weights_of(self._objects, self.initial, manipulated, obstacle_kinds)

    def table(self):
        """Return the whole store as a JSON-able dict (the ``reward/weights`` topic's body)."""
        return {
            'format': STORE_FORMAT,
            'version': STORE_VERSION,
            'initial': self.initial.to_dict(),
            'objects': to_plain(self._objects),
        }

    def history(self):
        """Return the history entries (list of dicts), oldest first.

        A line cut short by a crash while it was appended (:meth:`torn_lines`) is left out:
        the weights file is whole, and the ``recovered`` entry of the next start records the
        difference (see the class notes).

        Raises
        ------
        ValueError
            If a line of the history file is not a JSON object (naming the line).
        """
        return self._read_history()[0]

    def torn_lines(self):
        """Return the numbers (1-based) of history lines cut short by a crash mid-append.

        A torn line opens a JSON object that never closes; :meth:`history` leaves it out.
        """
        return self._read_history()[1]

    def _read_history(self):
        """Return (entries, numbers of torn lines) of the history file."""
        if not self.history_path.exists():
            return [], []
        try:
            text = self.history_path.read_text(encoding='utf-8')
        except UnicodeDecodeError as error:
            raise ValueError(f'{self.history_path}: not a UTF-8 JSON-lines history ({error})'
                             ) from None
        entries, torn = [], []
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as error:
                if line.lstrip().startswith('{') and not line.rstrip().endswith('}'):
                    torn.append(number)   # a crash mid-append: _append_line starts anew
                    continue
                raise ValueError(f'{self.history_path}:{number}: not a JSON line ({error})'
                                 ) from None
            if not isinstance(entry, dict) or ('state' not in entry
                                               and 'changes' not in entry):
                raise ValueError(f'{self.history_path}:{number}: not a history entry')
            entries.append(entry)
        return entries, torn

    # ---- writing
    def record_update(self, manipulated, new_weights, report):
        """Store the projected weights of one update and count it for each of its keys.

        Parameters
        ----------
        manipulated : str
            Manipulated object kind.
        new_weights : RewardWeights
            Weights after the update; its obstacle kinds are the keys counted.
        report : dict
            JSON-able details appended to the history (error, alpha, feature difference...).
        """
        name = check_context_name(_name(manipulated, 'manipulated kind'), 'manipulated kind')
        if not isinstance(new_weights, rewards.RewardWeights):
            raise ValueError(f'new_weights must be RewardWeights, got '
                             f'{type(new_weights).__name__}')
        if not isinstance(report, dict):
            raise ValueError(f'report must be a dict, got {type(report).__name__}')
        kinds = kinds_of(new_weights)
        for kind in kinds:
            check_context_name(kind, 'obstacle kind')
        _check_in_box(new_weights, kinds, f'update of {name!r}')
        if name not in self._objects and len(self._objects) >= MAX_OBJECTS:
            raise ValueError(f'the store holds {len(self._objects)} manipulated kinds already '
                             f'(MAX_OBJECTS); {name!r} is not added')
        known = set((self._objects.get(name) or {}).get('obstacles', {}))
        if len(known | set(kinds)) > MAX_OBSTACLE_KINDS:
            raise ValueError(f'{name!r} would have more than {MAX_OBSTACLE_KINDS} obstacle '
                             'kinds (MAX_OBSTACLE_KINDS)')
        old = self.weights_for(name, kinds)
        objects = _copy(self._objects)
        entry = objects.setdefault(name, {'iterations': 0, 'obstacles': {}})
        entry['iterations'] += 1
        for field in _BASE_FIELDS + _OPTIONAL_FIELDS:
            entry[field] = to_plain(getattr(new_weights, field))
        for kind in kinds:
            obstacle = entry['obstacles'].setdefault(kind, {'iterations': 0})
            obstacle['iterations'] += 1
            obstacle['weights'] = to_plain(new_weights.obstacle[kind])
        self._commit(objects, {'event': 'update', 'key': {'manipulated': name,
                                                          'obstacles': list(kinds)},
                               'old_weights': old.to_dict(), 'new_weights':
                               new_weights.to_dict(),
                               'error': report.get('error'), 'alpha': report.get('alpha'),
                               'report': report})

    def reset(self):
        """Forget every learned weight and count (the previous file stays in the backup)."""
        self._commit({}, {'event': 'reset'})

    def rollback(self, index):
        """Restore the state recorded right after history entry ``index``.

        Parameters
        ----------
        index : int
            Position in :meth:`history` (negative counts from the end, like a list).

        Returns
        -------
        dict
            The restored table (see :meth:`table`).
        """
        if not is_count(index):
            raise ValueError(f'a history index must be an integer, got {index!r}')
        index = int(index)
        entries = self.history()
        if not -len(entries) <= index < len(entries):
            raise ValueError(f'no history entry {index}: the history has {len(entries)}')
        target = entries[index]
        state = _replay(entries, index % len(entries) + 1)
        objects = _validate_objects(state, f'history entry {index}', self.initial)
        self._commit(objects, {'event': 'rollback', 'to_entry': index % len(entries),
                               'to_time': target.get('time')})
        return self.table()

    def _commit(self, objects, event):
        """Write ``objects`` atomically, keep the old file, then append ``event`` to history."""
        text = _render(objects)
        _parse_store(text.encode(), 'the new state', self.initial)  # never write a bad file
        before = {} if event['event'] == 'reset' else self._objects  # a reset replays from {}
        event = dict(event, time=_now(), changes=_changes(before, objects))
        try:   # the history line is made before anything is written: it cannot fail after
            json.dumps(event)
        except (TypeError, ValueError) as error:
            raise ValueError(f'the history entry is not JSON-able ({error}); nothing was '
                             'written') from None
        # strict JSON (a NaN or inf in a report is null), readable by any JSON-lines tool
        line = json.dumps(to_plain(event, strict=True), sort_keys=True, allow_nan=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            atomic_write_bytes(self.backup_path, self.path.read_bytes())
        atomic_write_bytes(self.path, text.encode())
        self._objects = objects
        _append_line(self.history_path, line)


def _changes(before, after):
    """Return the entries of ``after`` that differ from ``before`` (removed ones as None)."""
    before, after = to_plain(before), to_plain(after)
    changes = {name: entry for name, entry in after.items() if before.get(name) != entry}
    changes.update({name: None for name in before if name not in after})
    return changes


def _replay(entries, count):
    """Return the store state after the first ``count`` history entries.

    Lines of the older format carry the whole ``state``; newer ones the ``changes`` (and a
    reset starts from nothing).
    """
    state = {}
    for entry in entries[:count]:
        if 'state' in entry:
            state = _copy(entry['state'] or {})
            continue
        if entry.get('event') == 'reset':
            state = {}
        changes = entry.get('changes') or {}
        if not isinstance(changes, dict):
            raise ValueError('a history entry\'s "changes" must be a mapping')
        for name, value in changes.items():
            if value is None:
                state.pop(name, None)
            else:
                state[name] = value
    return state


def weights_from_table(table, manipulated, obstacle_kinds, where='reward/weights'):
    """Return the weights to adapt with from a published table (:meth:`WeightStore.table`).

    The table is validated as the store validates its file (format, version, shapes, the
    box C), then read as :meth:`WeightStore.weights_for` reads the store.

    Parameters
    ----------
    table : dict or None
        The decoded ``reward/weights`` JSON; None (nothing received yet) gives the paper's
        initial weights.
    manipulated : str
        Manipulated object kind.
    obstacle_kinds : iterable of str
        Obstacle kinds in the scene.
    where : str
        Named in error messages.

    Returns
    -------
    RewardWeights

    Raises
    ------
    ValueError
        If the table is not a valid weight table (naming the problem).
    """
    if table is None:
        return rewards.RewardWeights.initial(obstacle_kinds)
    if not isinstance(table, dict) or table.get('format') != STORE_FORMAT:
        raise ValueError(f'{where}: not a weight table (expected "format": "{STORE_FORMAT}")')
    if table.get('version') != STORE_VERSION:
        raise ValueError(f'{where}: unsupported store version {table.get("version")!r}')
    initial = (rewards.RewardWeights.from_dict(table['initial']) if 'initial' in table
               else rewards.RewardWeights.initial())
    objects = _validate_objects(table.get('objects'), where, initial)
    return _weights_of(objects, initial, manipulated, obstacle_kinds)


def _weights_of(objects, initial, manipulated, obstacle_kinds):
    """Return the weights of one context from a validated objects mapping."""
    if isinstance(obstacle_kinds, str) or not hasattr(obstacle_kinds, '__iter__'):
        raise ValueError(f'obstacle_kinds must be a sequence of kinds, got {obstacle_kinds!r}')
    kinds = tuple(sorted({_name(k, 'obstacle kind') for k in obstacle_kinds}))
    base = initial.for_kinds(kinds)
    entry = objects.get(_name(manipulated, 'manipulated kind'), {})
    learned = entry.get('obstacles', {})
    obstacle = {kind: (np.array(learned[kind]['weights']) if kind in learned
                       else base.obstacle[kind]) for kind in kinds}
    fields = {name: entry[name] for name in _BASE_FIELDS + _OPTIONAL_FIELDS if name in entry}
    return dataclasses.replace(base, obstacle=obstacle, **fields)


def check_weights_path(path):
    """Return ``path`` as a Path after checking it can name a weights file (ValueError)."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f'weights file must be a path, got {path!r}')
    path = Path(path).expanduser()
    if not path.name or path.name in ('.', '..'):
        raise ValueError(f'weights file {str(path)!r} has no file name')
    if path.suffix.lower() not in ('.yaml', '.yml'):
        raise ValueError(f'weights file {str(path)!r} must end in .yaml or .yml')
    if path.is_dir():
        raise ValueError(f'weights file {str(path)!r} is a directory')
    for folder in path.parents:  # the nearest existing folder must be a folder
        if folder.exists():
            if not folder.is_dir():
                raise ValueError(f'weights file {str(path)!r}: {str(folder)!r} is not a folder')
            break
    return path


def _render(objects):
    """Return the YAML text of a store state."""
    header = ('# Reward weights learned by coadapt_ros (co-active learning, one entry per\n'
              '# manipulated object; obstacle weights per obstacle kind: [distance, dev_x,\n'
              '# dev_y, dev_z]). Written atomically; hand edits must stay inside the box C\n'
              '# and keep the final "complete: true" line.\n')
    body = {'format': STORE_FORMAT, 'version': STORE_VERSION, 'updated': _now(),
            'objects': to_plain(objects), 'complete': True}
    return header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=99)


def _parse_store(data, where, initial):
    """Parse and validate store bytes; return the objects mapping or raise ValueError."""
    try:
        document = yaml.safe_load(data.decode('utf-8'))
    except (UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f'{where}: not a readable YAML weight store ({error}); fix it, '
                         f'restore the backup or pass another path (it was not modified)'
                         ) from None
    if not isinstance(document, dict) or document.get('format') != STORE_FORMAT:
        raise ValueError(f'{where}: not a coadapt_ros weight store (no "format: '
                         f'{STORE_FORMAT}"); it was not modified')
    if document.get('version') != STORE_VERSION:
        raise ValueError(f'{where}: unsupported store version {document.get("version")!r}')
    if document.get('complete') is not True:
        raise ValueError(f'{where}: the file is truncated (no final "complete: true"); '
                         f'restore {Path(where).name}.bak or fix it (it was not modified)')
    return _validate_objects(document.get('objects'), where, initial)


def _validate_objects(objects, where, initial):
    """Check the objects mapping of a store (shapes, finiteness, the box); return a copy."""
    if objects is None:
        return {}
    if not isinstance(objects, dict):
        raise ValueError(f'{where}: "objects" must be a mapping, got {type(objects).__name__}')
    checked = {}
    for name, entry in objects.items():
        label = f'{where}: object {name!r}'
        check_context_name(name, f'{where}: object name')   # as update() stores them
        if not isinstance(entry, dict):
            raise ValueError(f'{label} must be a mapping')
        missing = [k for k in ('iterations', 'obstacles') + _BASE_FIELDS if k not in entry]
        if missing:
            raise ValueError(f'{label} lacks {missing}')
        obstacles = entry['obstacles'] or {}
        if not isinstance(obstacles, dict):
            raise ValueError(f'{label}: "obstacles" must be a mapping')
        for kind in obstacles:
            if not isinstance(kind, str) or not kind:
                raise ValueError(f'{label} obstacle {kind!r}: obstacle kinds must be '
                                 'non-empty strings')
            check_context_name(kind, f'{label}: obstacle kind')
        clean = {'iterations': _count(entry['iterations'], label), 'obstacles': {}}
        template = initial.for_kinds(tuple(sorted(obstacles)))
        for field in _BASE_FIELDS + _OPTIONAL_FIELDS:
            if field in entry:
                clean[field] = _numbers(entry[field], np.shape(getattr(template, field)),
                                        f'{label} {field}')
        for kind, obstacle in obstacles.items():
            olabel = f'{label} obstacle {kind!r}'
            if not isinstance(obstacle, dict) or 'weights' not in obstacle:
                raise ValueError(f'{olabel} needs "iterations" and "weights"')
            clean['obstacles'][str(kind)] = {
                'iterations': _count(obstacle.get('iterations'), olabel),
                'weights': _numbers(obstacle['weights'], (4,), f'{olabel} weights')}
        weights = dataclasses.replace(
            template, obstacle={k: np.array(v['weights']) for k, v in clean['obstacles'].items()},
            **{f: clean[f] for f in _BASE_FIELDS + _OPTIONAL_FIELDS if f in clean})
        _check_in_box(weights, tuple(sorted(obstacles)), label)
        checked[str(name)] = clean
    return checked


def _check_in_box(weights, kinds, label):
    """Raise ValueError if ``weights`` lie outside the box C (naming the components)."""
    vector = weights.vector(kinds)
    low, high = weights.lower_bounds(kinds), weights.upper_bounds(kinds)
    outside = np.flatnonzero((vector < low - _BOX_TOLERANCE) | (vector > high + _BOX_TOLERANCE))
    if outside.size:
        details = ', '.join(f'component {i} = {vector[i]:g} not in [{low[i]:g}, {high[i]:g}]'
                            for i in outside[:5])
        raise ValueError(f'{label}: weights outside the box C ({details})')


def _numbers(values, shape, label):
    """Return finite float numbers of the given shape as plain Python (float or list)."""
    if any(isinstance(v, (bool, np.bool_)) for v in np.ravel(np.array(values, dtype=object))):
        raise ValueError(f'{label} must be numbers, got a boolean in {values!r}')
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{label} must be numbers, got {values!r}') from None
    if array.shape != tuple(shape):
        raise ValueError(f'{label} must have shape {tuple(shape)}, got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{label} contains NaN or infinite values')
    return array.tolist()


def _count(value, label):
    """Return a non-negative integer iteration count or raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f'{label}: "iterations" must be an integer >= 0, got {value!r}')
    return value


def _name(value, what):
    """Return a non-empty string key."""
    if not isinstance(value, str) or not value:
        raise ValueError(f'{what} must be a non-empty string, got {value!r}')
    return value


def _copy(objects):
    """Return a deep copy of a plain store state."""
    return json.loads(json.dumps(to_plain(objects)))


def _now():
    """Return the current time as an ISO 8601 string with its zero offset (+00:00)."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='milliseconds')


def _append_line(path, line):
    """Append one line durably; a torn last line (crash mid-append) stays a line of its own."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'ab+') as stream:
        stream.seek(0, os.SEEK_END)
        prefix = b''
        if stream.tell() > 0:
            stream.seek(-1, os.SEEK_END)
            if stream.read(1) != b'\n':
                prefix = b'\n'
        stream.write(prefix + line.encode() + b'\n')
        stream.flush()
        os.fsync(stream.fileno())
    fsync_dir(path.parent)


def kinds_of(weights):
    """Return the sorted obstacle kinds a RewardWeights holds."""
    return tuple(sorted(weights.obstacle))


def is_count(value):
    """Return whether ``value`` is an integer (an integral float counts, a bool does not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    return bool(np.isfinite(value)) and int(value) == value
