"""The task context of movement adaptation: spherical obstacles, the table, the carried object.

Everything is expressed in the robot's base frame, in metres, as in the paper (Section IV-B and
V): each object on the table is abstracted as a sphere ``{O_k, d_k}`` (centre and minimum safety
distance of the tool point), the table by its surface height and its leftmost and rightmost
locations ``B_1, B_2``. Each object also has a body, the sphere of radius ``body_radius <= d_k``
around ``O_k`` that no link of the arm may enter (the tool point keeps ``d_k``, the paper's
safety distance for the tool and the object it carries).

Scenario files (``config/scenarios/*.yaml``) hold a scene and a task, the start and goal joint
configurations of the left arm::

    scene:
      manipulated: leaking_bottle
      table: {surface_height: -0.1, borders: [[0, 0.8, 0], [0, -0.8, 0]], d_min: 0.1}
      obstacles:
        - {kind: bowl, center: [0.75, 0.3, -0.05], radius: 0.12, body_radius: 0.09}
    task:
      start: [7 joint angles, rad]
      goal: [7 joint angles, rad]
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import unicodedata

import numpy as np
import yaml

from coadapt_ros.util.validation import finite_float, finite_vector

#: A sphere bigger than this (m) is taken for a unit mistake (mm or cm given as m).
MAX_RADIUS = 1.0
#: Obstacle centres and table points farther than this from the base (m) are rejected.
MAX_COORDINATE = 10.0
#: An obstacle's body radius when none is given, as a share of its safety distance d_k: the
#: footprint share of :mod:`coadapt_ros.synthetic.simulated_user` (d_k is larger than the object).
DEFAULT_BODY_SHARE = 0.75


def _finite_vector(value, length, what):
    """Return ``value`` as a new float array of shape (length,), or raise ValueError."""
    vec = finite_vector(value, length, what)
    if np.any(np.abs(vec) > MAX_COORDINATE):
        raise ValueError(f'{what} is more than {MAX_COORDINATE} m from the base: {vec.tolist()}')
    return vec


def _mapping(data, what, required, optional=()):
    """Check that ``data`` is a mapping with the ``required`` keys and no unknown ones."""
    if not isinstance(data, dict):
        raise ValueError(f'{what} must be a mapping, got {type(data).__name__}')
    missing = [key for key in required if key not in data]
    if missing:
        raise ValueError(f'{what} is missing key(s) {missing}')
    unknown = sorted(set(data) - set(required) - set(optional))
    if unknown:
        raise ValueError(f'{what} has unknown key(s) {unknown}')
    return data


def _kind_name(value, what):
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f'{what} must be a non-empty string, got {value!r}')
    return value.strip()


@dataclass(frozen=True)
class Obstacle:
    """A spherical object: a body no link may enter, a safety distance for the tool point.

    Parameters
    ----------
    center : array_like, shape (3,)
        Centre ``O_k`` in the base frame (m). Stored as a read-only float array.
    radius : float
        Minimum safety distance ``d_k`` (m) between the tool point and the centre, > 0 and at
        most ``MAX_RADIUS``.
    kind : str
        Object kind, e.g. ``'bowl'`` or ``'duck'``; reward weights are keyed by it.
    body_radius : float, optional
        Radius (m) of the object's own body, the sphere around ``O_k`` that no link of the
        arm may enter; in (0, ``radius``]. Default (None): ``DEFAULT_BODY_SHARE * radius``
        (0.75 d_k), stored as that number.
    """

    center: np.ndarray
    radius: float
    kind: str
    body_radius: float = None

    def __post_init__(self):
        object.__setattr__(self, 'center', _finite_vector(self.center, 3, 'obstacle center'))
        radius = finite_float(self.radius, 'obstacle radius')
        if radius <= 0.0 or radius > MAX_RADIUS:
            raise ValueError(f'obstacle radius must be in (0, {MAX_RADIUS}] m, got {radius}')
        object.__setattr__(self, 'radius', radius)
        object.__setattr__(self, 'kind', _kind_name(self.kind, 'obstacle kind'))
        if self.body_radius is None:
            body = DEFAULT_BODY_SHARE * radius
        else:
            body = finite_float(self.body_radius, 'obstacle body_radius')
            if body <= 0.0 or body > radius:
                raise ValueError(f'obstacle body_radius must be in (0, radius = {radius}] m '
                                 f'(the body lies inside the safety distance d_k), got {body}')
        object.__setattr__(self, 'body_radius', body)

    def __eq__(self, other):
        if not isinstance(other, Obstacle):
            return NotImplemented
        return (self.kind == other.kind and self.radius == other.radius
                and self.body_radius == other.body_radius
                and np.array_equal(self.center, other.center))

    def __hash__(self):
        return hash((self.kind, self.radius, self.body_radius, tuple(self.center)))

    def to_dict(self):
        """Return the obstacle as plain YAML/JSON types."""
        return {'kind': self.kind, 'center': [float(c) for c in self.center],
                'radius': float(self.radius), 'body_radius': float(self.body_radius)}

    @classmethod
    def from_dict(cls, data):
        """Build an obstacle from ``{'kind', 'center', 'radius', 'body_radius' (optional)}``."""
        _mapping(data, 'obstacle', ('kind', 'center', 'radius'), ('body_radius',))
        return cls(center=data['center'], radius=data['radius'], kind=data['kind'],
                   body_radius=data.get('body_radius'))


def _borders(value):
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise ValueError(f'table borders must be two points B1, B2, got {value!r}')
    return tuple(_finite_vector(point, 3, f'table border B{i + 1}')
                 for i, point in enumerate(value))


@dataclass(frozen=True)
class Table:
    """The table the arm works over.

    Parameters
    ----------
    surface_height : float
        Height of the table plane in the base frame (m); the paper's ``S = (0, 0, -0.1)``.
    borders : tuple of two array_like, shape (3,)
        Leftmost and rightmost table locations ``B_1, B_2`` (m), stored as read-only arrays.
    d_min : float
        Length scale (m) of the border feature ``exp(-||E - B_i||^2 / d_min)``, > 0.
    """

    surface_height: float = -0.1
    borders: tuple = ((0.0, 0.8, 0.0), (0.0, -0.8, 0.0))
    d_min: float = 0.1

    def __post_init__(self):
        height = finite_float(self.surface_height, 'table surface_height')
        if abs(height) > MAX_COORDINATE:
            raise ValueError(f'table surface_height {height} m is implausible')
        object.__setattr__(self, 'surface_height', height)
        object.__setattr__(self, 'borders', _borders(self.borders))
        d_min = finite_float(self.d_min, 'table d_min')
        if d_min <= 0.0 or d_min > MAX_RADIUS:
            raise ValueError(f'table d_min must be in (0, {MAX_RADIUS}] m, got {d_min}')
        object.__setattr__(self, 'd_min', d_min)

    @property
    def border_points(self):
        """Return the borders as a new array of shape (2, 3)."""
        return np.array(self.borders)

    def __eq__(self, other):
        if not isinstance(other, Table):
            return NotImplemented
        return (self.surface_height == other.surface_height and self.d_min == other.d_min
                and np.array_equal(self.border_points, other.border_points))

    def __hash__(self):
        return hash((self.surface_height, self.d_min, tuple(self.border_points.ravel())))

    def to_dict(self):
        """Return the table as plain YAML/JSON types."""
        return {'surface_height': float(self.surface_height),
                'borders': [[float(c) for c in point] for point in self.borders],
                'd_min': float(self.d_min)}

    @classmethod
    def from_dict(cls, data):
        """Build a table from a mapping; missing keys take the paper's values."""
        _mapping(data, 'table', (), ('surface_height', 'borders', 'd_min'))
        return cls(**data)


@dataclass(frozen=True)
class Scene:
    """Obstacles, table and the manipulated object kind of one adaptation task.

    Parameters
    ----------
    obstacles : tuple of Obstacle
        The spheres to avoid (may be empty).
    table : Table
        The table; default the paper's.
    manipulated : str
        Kind of the carried object, e.g. ``'leaking_bottle'`` or ``'knife'``; the weight store
        keys learned weights by it.
    """

    obstacles: tuple = ()
    table: Table = field(default_factory=Table)
    manipulated: str = 'leaking_bottle'

    def __post_init__(self):
        if isinstance(self.obstacles, (Obstacle, dict, str)) or self.obstacles is None:
            raise ValueError(f'obstacles must be a sequence of Obstacle (empty for none), got '
                             f'{type(self.obstacles).__name__}')
        try:
            obstacles = tuple(self.obstacles)
        except TypeError:
            raise ValueError(f'obstacles must be a sequence of Obstacle, got '
                             f'{type(self.obstacles).__name__}') from None
        for i, obstacle in enumerate(obstacles):
            if not isinstance(obstacle, Obstacle):
                raise ValueError(f'obstacle {i} must be an Obstacle, got '
                                 f'{type(obstacle).__name__}')
        object.__setattr__(self, 'obstacles', obstacles)
        if not isinstance(self.table, Table):
            raise ValueError(f'table must be a Table, got {type(self.table).__name__}')
        object.__setattr__(self, 'manipulated',
                           _kind_name(self.manipulated, 'manipulated object kind'))

    def obstacle_kinds(self):
        """Return the sorted unique obstacle kinds, a tuple of str."""
        return tuple(sorted({obstacle.kind for obstacle in self.obstacles}))

    def with_obstacles(self, obstacles):
        """Return a copy of this scene with ``obstacles`` (an iterable of Obstacle) instead."""
        return Scene(obstacles=tuple(obstacles), table=self.table, manipulated=self.manipulated)

    def obstacle_arrays(self):
        """Return centres (K, 3) and radii (K,) as new arrays (K may be 0)."""
        centers = np.array([o.center for o in self.obstacles], dtype=float).reshape(-1, 3)
        radii = np.array([o.radius for o in self.obstacles], dtype=float)
        return centers, radii

    def body_radii(self):
        """Return the obstacles' body radii (K,) as a new array (K may be 0)."""
        return np.array([o.body_radius for o in self.obstacles], dtype=float)

    def to_dict(self):
        """Return the scene as plain YAML/JSON types."""
        return {'manipulated': self.manipulated, 'table': self.table.to_dict(),
                'obstacles': [obstacle.to_dict() for obstacle in self.obstacles]}

    @classmethod
    def from_dict(cls, data):
        """Build a scene from ``{'manipulated', 'obstacles', 'table' (optional)}`` (validated)."""
        _mapping(data, 'scene', ('manipulated', 'obstacles'), ('table',))
        raw = data['obstacles'] if data['obstacles'] is not None else []
        if not isinstance(raw, list):
            raise ValueError(f'scene obstacles must be a list, got {type(raw).__name__}')
        obstacles = []
        for i, item in enumerate(raw):
            try:
                obstacles.append(Obstacle.from_dict(item))
            except ValueError as exc:
                raise ValueError(f'obstacle {i}: {exc}') from exc
        table = Table.from_dict(data['table']) if data.get('table') is not None else Table()
        return cls(obstacles=tuple(obstacles), table=table, manipulated=data['manipulated'])

    @classmethod
    def from_yaml(cls, path):
        """Load a scene from a YAML file: a scene mapping, or a scenario with a ``scene`` key."""
        data = _load_yaml(path)
        if isinstance(data, dict) and 'scene' in data:
            data = data['scene']
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f'{path}: {exc}') from exc


def endpoint_problems(tools, obstacles, table, clearance_tol, table_margin):
    """Return why tool points cannot start or end a trajectory: the one endpoint rule.

    A start or goal must leave its tool point outside every obstacle's safety sphere and at
    least ``table_margin`` above the table surface, both up to ``clearance_tol``: the
    adaptation's own rule (``AdaptationConfig.clearance_tol`` and ``table_margin``), so that
    imitation_node refuses what the adaptation could never adapt.

    Parameters
    ----------
    tools : dict
        Name (e.g. ``'start y_D(0)'``) -> tool point (3,) in the base frame (m).
    obstacles : sequence of Obstacle
    table : Table
    clearance_tol : float
        Accepted penetration (m).
    table_margin : float
        Least height (m) of the tool point above the table surface.

    Returns
    -------
    list of str
        One sentence per problem, naming the point (empty: usable).
    """
    problems = []
    for name, tool in tools.items():
        tool = np.asarray(tool, dtype=float)
        for k, obstacle in enumerate(obstacles):
            gap = np.linalg.norm(tool - obstacle.center) - obstacle.radius
            if gap < -clearance_tol:
                problems.append(f'{name} puts the tool {-gap * 1e3:.1f} mm inside obstacle {k} '
                                f'({obstacle.kind}, d_k = {obstacle.radius:.3f} m)')
        height = tool[2] - table.surface_height
        if height < -clearance_tol:
            problems.append(f'{name} puts the tool {-height * 1e3:.1f} mm below the table')
        elif height < table_margin - clearance_tol:
            problems.append(f'{name} puts the tool {height * 1e3:.1f} mm above the table, less '
                            f'than the table margin {table_margin * 1e3:.1f} mm '
                            '(AdaptationConfig.table_margin)')
    return problems


def _load_yaml(path):
    path = _as_path(path)
    if path.is_dir():
        raise ValueError(f'scene file {path} is a folder, not a YAML file')
    if not path.is_file():
        raise ValueError(f'scene file not found: {path}')
    try:
        with open(path, encoding='utf-8') as handle:
            return yaml.safe_load(handle)
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: not valid YAML ({exc})') from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f'{path}: not a UTF-8 text file ({exc})') from None


def _as_path(value):
    """Return ``value`` as a Path, or raise ValueError if it is not a path or a name."""
    if not isinstance(value, (str, os.PathLike)) or not str(value):
        raise ValueError(f'a scenario name or a YAML file path is needed, got {value!r}')
    return Path(value)


def scenario_path(name_or_path):
    """Return the file of a shipped scenario name (e.g. ``'knife_duck'``) or a given path."""
    candidate = _as_path(name_or_path)
    if candidate.is_dir():
        return candidate
    if candidate.suffix in ('.yaml', '.yml') or candidate.is_file():
        return candidate
    from coadapt_ros.util.resources import share_path
    return share_path('config', 'scenarios', f'{name_or_path}.yaml')


def load_scenario(name_or_path):
    """Load a scenario: the scene and the task's start and goal joint configurations.

    Parameters
    ----------
    name_or_path : str or path
        A shipped scenario (``'leaking_bottle_bowl'``, ``'knife_duck'``) or a YAML file.

    Returns
    -------
    scene : Scene
    start : ndarray, shape (7,)
        Start joint configuration (rad).
    goal : ndarray, shape (7,)
        Goal joint configuration (rad).
    """
    path = scenario_path(name_or_path)
    data = _load_yaml(path)
    try:
        _mapping(data, 'scenario', ('scene', 'task'), ('description',))
        scene = Scene.from_dict(data['scene'])
        task = _mapping(data['task'], 'task', ('start', 'goal'), ('duration', 'notes'))
        start = np.array(_finite_vector(task['start'], 7, 'task start'))
        goal = np.array(_finite_vector(task['goal'], 7, 'task goal'))
    except ValueError as exc:
        raise ValueError(f'{path}: {exc}') from exc
    return scene, start, goal


#: Longest manipulated-object or obstacle kind name (characters) accepted as a context key.
MAX_NAME_LENGTH = 64
#: What :func:`check_context_name` calls a character that ``str.isprintable`` refuses, by its
#: Unicode category (Z: any separator other than the plain space, e.g. a no-break space).
_UNPRINTABLE = {'Cc': 'a control character', 'Cf': 'a format character',
                'Z': 'a space or separator other than a plain space'}


def check_context_name(name, what='context'):
    """Return ``name`` if it can be a weight-store key (a ``task/context`` or obstacle kind).

    Parameters
    ----------
    name : str
    what : str
        What the name is, for the error message.

    Raises
    ------
    ValueError
        If it is not a non-empty printable string of at most :data:`MAX_NAME_LENGTH`
        characters.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f'{what} must be a non-empty string')
    if len(name) > MAX_NAME_LENGTH:
        raise ValueError(f'{what} is {len(name)} characters long; at most {MAX_NAME_LENGTH} '
                         f'are accepted (it starts {name[:20]!r})')
    if not name.isprintable():
        index, char = next((i, c) for i, c in enumerate(name) if not c.isprintable())
        category = unicodedata.category(char)
        sort = _UNPRINTABLE.get(category[0] if category[0] == 'Z' else category,
                                'a non-printable character')
        label = unicodedata.name(char, '')
        raise ValueError(f'{what} {name[:20]!r} contains {sort}, U+{ord(char):04X}'
                         f'{" " + label if label else ""}, at position {index}: only printable '
                         'characters (and plain spaces) are accepted')
    return name
