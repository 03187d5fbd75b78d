"""The paper's reward ``f = w_D^T phi_D + w_C phi_C + w_E^T phi_E`` (Section IV-B), linear in w.

Features of a joint trajectory ``y`` (T, 7) given the imitation mean ``y_D`` (T, 7), its
variance ``var_D`` (T, 7) (the diagonal of Sigma_D(t)), a :class:`~coadapt_ros.scene.Scene` and
the arm's forward kinematics ``E(.)`` (tool point in the base frame, m). Sums run over every
sample t = 0 .. T-1 (the paper's t = 0 .. T), the smoothness sum over t = 1 .. T-1.

* Imitation, per joint i: ``phi_D,i = -sum_t (y_i(t) - y_D,i(t))^2 exp(-sigma_i^2(t))``.
* Smoothness: ``phi_C = -sum_t ||y(t) - y(t-1)||^2``.
* Per obstacle k (centre O_k, radius d_k), with ``r_k(t) = E(y(t)) - O_k``::

      phi_O,k = -sum_t [-||r_k||, (E(y_D(t)) - E(y(t)))^T] exp(-||r_k||^2 / d_k)

  exactly as the paper writes it: d_k (not d_k^2) divides the squared distance in the
  exponent, so with metres the feature acts over roughly sqrt(d_k) around the obstacle. The
  leading minus is the paper's ``f_E = -(w_O^T phi_O + ...)`` moved into the feature, so that
  ``f = w . phi`` with every weight entering positively. Hence with weight
  ``[w_dist, w_dev]``: ``w_dist > 0`` rewards distance ``||r|| exp(-||r||^2/d_k)`` near the
  obstacle, and ``w_dev`` rewards the deviation vector ``E(y) - E(y_D)`` (imitation to
  adapted, the paper's Fig. 4) pointing along ``w_dev``: ``w_dev = (0, 0, +c)`` prefers to pass
  above, a horizontal ``w_dev`` to pass around. Features of obstacles of the same kind are
  summed, so one 4-weight block per kind serves any number of them.
* Borders: ``phi_B = -sum_t sum_i exp(-||E(y(t)) - B_i||^2 / d_min)`` (keep away from the table
  edges B_1, B_2 for ``w_B > 0``).
* Surface: ``phi_S = -sum_t h(t)^2`` with ``h(t) = E_z(y(t)) - surface_height`` the tool height
  above the table plane. The paper writes ``||E(y) - S||^2`` with the point S = (0, 0, -0.1),
  which would also pull the tool towards the base's axis; its stated intent, "keep a fragile
  object closer to the table top", is the height, which is what is implemented.

* Posture (beyond the paper), per joint j and bump m:
  ``phi_P,jm = sum_t b_m(t) (y_j(t) - y_D,j(t)) exp(-sigma_j^2(t))`` with smooth bumps ``b_m``
  over the phase that are zero at both ends (:func:`posture_basis`: one ``sin^2`` bump per joint
  by default, :data:`POSTURE_BUMPS`). A person who corrects the robot holds the arm in a posture
  of their own: a smooth, signed per-joint offset from the imitation that is largest mid-movement
  and zero at the ends (up to ~0.9 rad on a real Baxter correction, opposite signs on different
  joints). None of the paper's features sees a signed joint offset (``phi_D`` is even in it, the
  task-space terms barely see an elbow swing that keeps the tool in place), so no weight of the
  paper can learn it. ``phi_P`` is linear in y, so the adaptation gets it as a linear term of
  each QP. Weighted like ``phi_D`` (by ``exp(-sigma^2)``), the optimum of the two alone shifts
  joint j by ``w_P,j b(t) / (2 w_D,j)`` from the imitation, whatever the imitation's variance
  there: a posture weight means the same offset everywhere. ``w_P`` starts at 0, so the paper's
  initial weights behave exactly as without it.

``features`` returns phi as a :class:`RewardWeights` (same fields as the weights), so
``reward = weights.dot(features(...))`` and a co-active update is ``w + alpha (phi(y_bar) -
phi(y))`` field by field, or on ``vector(kinds)`` arrays.
"""

from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType

import numpy as np

from coadapt_ros.util.validation import finite_float, finite_vector

N_JOINTS = 7
#: Per obstacle kind: [distance, deviation x, deviation y, deviation z].
OBSTACLE_FEATURES = 4
#: Box C of the paper's feasible weights.
W_MIN, W_MAX = 1.0, 100.0
W_E_MIN, W_E_MAX = 0.0, 100.0
W_DEV_MIN = -100.0
#: Box C of the posture weights (beyond the paper; signed).
W_P_MIN, W_P_MAX = -100.0, 100.0
#: Posture bumps per joint (:func:`posture_basis`).
POSTURE_BUMPS = 1
POSTURE_FEATURES = N_JOINTS * POSTURE_BUMPS
#: The paper's initial weights.
W_D_INITIAL, W_C_INITIAL = 30.0, 10.0


def _check_kinds(kinds):
    if isinstance(kinds, str):
        raise ValueError(f'obstacle kinds must be a sequence of kind names, got the single '
                         f'string {kinds!r} (write ({kinds!r},))')
    try:
        kinds = tuple(kinds)
    except TypeError:
        raise ValueError(f'obstacle kinds must be a sequence of kind names, got '
                         f'{type(kinds).__name__}') from None
    for kind in kinds:
        if not isinstance(kind, str) or not kind:
            raise ValueError(f'obstacle kinds must be non-empty strings, got {kind!r}')
    if len(set(kinds)) != len(kinds):
        raise ValueError(f'obstacle kinds must be unique, got {kinds}')
    return kinds


@dataclass(frozen=True)
class RewardWeights:
    """Reward weights w (or, from :func:`features`, a feature vector phi of the same layout).

    Parameters
    ----------
    w_D : array_like, shape (7,)
        Imitation weight per joint.
    w_C : float
        Smoothness weight.
    obstacle : mapping of str to array_like, shape (4,)
        Per obstacle kind: [distance, deviation x, deviation y, deviation z]. Kinds absent from
        the mapping count as zeros (the paper's initial w_E = 0).
    w_B : float
        Table border weight.
    w_S : float
        Table surface (tool height) weight.
    w_P : array_like, shape (7 * POSTURE_BUMPS,), optional
        Posture weights, joint-major (joint j's bumps at ``j * POSTURE_BUMPS ...``); zeros by
        default (beyond the paper, see the module docstring).

    Notes
    -----
    The constructor checks shapes and finiteness only; :meth:`project` clips into the paper's
    box C, :meth:`lower_bounds`/:meth:`upper_bounds` give it. Instances are immutable (arrays
    read-only, ``obstacle`` a read-only mapping).
    """

    w_D: np.ndarray
    w_C: float
    obstacle: MappingProxyType = field(default_factory=dict)
    w_B: float = 0.0
    w_S: float = 0.0
    w_P: np.ndarray = None

    def __post_init__(self):
        object.__setattr__(self, 'w_D', finite_vector(self.w_D, N_JOINTS, 'w_D', flatten=True))
        object.__setattr__(self, 'w_C', finite_float(self.w_C, 'w_C'))
        if not hasattr(self.obstacle, 'items'):
            raise ValueError(f'obstacle weights must be a mapping kind -> 4 numbers, '
                             f'got {type(self.obstacle).__name__}')
        blocks = {}
        for kind in sorted(_check_kinds(self.obstacle)):
            blocks[kind] = finite_vector(self.obstacle[kind], OBSTACLE_FEATURES,
                                         f'obstacle weights of {kind!r}', flatten=True)
        object.__setattr__(self, 'obstacle', MappingProxyType(blocks))
        object.__setattr__(self, 'w_B', finite_float(self.w_B, 'w_B'))
        object.__setattr__(self, 'w_S', finite_float(self.w_S, 'w_S'))
        w_P = np.zeros(POSTURE_FEATURES) if self.w_P is None else self.w_P
        object.__setattr__(self, 'w_P', finite_vector(w_P, POSTURE_FEATURES, 'w_P',
                                                      flatten=True))

    def __reduce__(self):
        """Pickle as the constructor's arguments (a mappingproxy does not pickle)."""
        return (type(self), (self.w_D, self.w_C, dict(self.obstacle), self.w_B, self.w_S,
                             self.w_P))

    # ------------------------------------------------------------------ construction
    @classmethod
    def initial(cls, kinds=()):
        """Return the paper's initial weights: w_D = 30 . 1, w_C = 10, w_E = 0."""
        zeros = {kind: np.zeros(OBSTACLE_FEATURES) for kind in _check_kinds(kinds)}
        return cls(w_D=np.full(N_JOINTS, W_D_INITIAL), w_C=W_C_INITIAL, obstacle=zeros)

    @classmethod
    def zeros(cls, kinds=()):
        """Return all-zero weights (a zero feature vector) with blocks for ``kinds``."""
        blocks = {kind: np.zeros(OBSTACLE_FEATURES) for kind in _check_kinds(kinds)}
        return cls(w_D=np.zeros(N_JOINTS), w_C=0.0, obstacle=blocks)

    def for_kinds(self, kinds):
        """Return weights with a block for each of ``kinds``; missing ones are zeros.

        Blocks of other kinds are kept, so learned preferences survive scenes without them.
        """
        blocks = dict(self.obstacle)
        for kind in _check_kinds(kinds):
            blocks.setdefault(kind, np.zeros(OBSTACLE_FEATURES))
        return RewardWeights(self.w_D, self.w_C, blocks, self.w_B, self.w_S, self.w_P)

    def obstacle_block(self, kind):
        """Return the (4,) block of ``kind`` (zeros if absent) as a new array."""
        block = self.obstacle.get(kind)
        return np.zeros(OBSTACLE_FEATURES) if block is None else np.array(block)

    # ------------------------------------------------------------------ flat vector
    @staticmethod
    def size(kinds):
        """Return the length of ``vector(kinds)``: 7 + 1 + 4 len(kinds) + 2 + 7 bumps."""
        return N_JOINTS + 1 + OBSTACLE_FEATURES * len(tuple(kinds)) + 2 + POSTURE_FEATURES

    def vector(self, kinds):
        """Return the flat array [w_D (7), w_C, 4 per kind in the given order, w_B, w_S, w_P]."""
        kinds = _check_kinds(kinds)
        parts = [self.w_D, [self.w_C]]
        parts += [self.obstacle_block(kind) for kind in kinds]
        parts += [[self.w_B, self.w_S], self.w_P]
        return np.concatenate(parts).astype(float)

    @classmethod
    def from_vector(cls, vec, kinds):
        """Inverse of :meth:`vector` for the same ``kinds`` order."""
        kinds = _check_kinds(kinds)
        vec = finite_vector(vec, cls.size(kinds), 'weight vector', flatten=True)
        start = N_JOINTS + 1
        blocks = {kind: vec[start + OBSTACLE_FEATURES * i:start + OBSTACLE_FEATURES * (i + 1)]
                  for i, kind in enumerate(kinds)}
        rest = start + OBSTACLE_FEATURES * len(kinds)
        return cls(w_D=vec[:N_JOINTS], w_C=vec[N_JOINTS], obstacle=blocks,
                   w_B=vec[rest], w_S=vec[rest + 1], w_P=vec[rest + 2:])

    @staticmethod
    def lower_bounds(kinds):
        """Return the lower corner of box C in the layout of ``vector(kinds)``."""
        block = [W_E_MIN, W_DEV_MIN, W_DEV_MIN, W_DEV_MIN]
        return np.concatenate([np.full(N_JOINTS + 1, W_MIN), np.tile(block, len(tuple(kinds))),
                               [W_E_MIN, W_E_MIN], np.full(POSTURE_FEATURES, W_P_MIN)])

    @staticmethod
    def upper_bounds(kinds):
        """Return the upper corner of box C in the layout of ``vector(kinds)``."""
        return np.full(RewardWeights.size(kinds), W_MAX)   # W_P_MAX == W_MAX

    def project(self):
        """Return these weights clipped into box C (for every kind they hold)."""
        kinds = tuple(self.obstacle)
        clipped = np.clip(self.vector(kinds), self.lower_bounds(kinds), self.upper_bounds(kinds))
        return RewardWeights.from_vector(clipped, kinds)

    def in_box(self):
        """Return whether these weights lie inside box C."""
        kinds = tuple(self.obstacle)
        vec = self.vector(kinds)
        return bool(np.all(vec >= self.lower_bounds(kinds)) and
                    np.all(vec <= self.upper_bounds(kinds)))

    # ------------------------------------------------------------------ arithmetic
    def dot(self, other):
        """Return the inner product with ``other`` (weights . features); missing kinds are 0."""
        if not isinstance(other, RewardWeights):
            raise ValueError(f'dot needs RewardWeights (or features), got '
                             f'{type(other).__name__}')
        total = float(self.w_D @ other.w_D) + self.w_C * other.w_C
        total += self.w_B * other.w_B + self.w_S * other.w_S
        total += float(self.w_P @ other.w_P)
        for kind, block in self.obstacle.items():
            if kind in other.obstacle:
                total += float(block @ other.obstacle[kind])
        return total

    def __eq__(self, other):
        if not isinstance(other, RewardWeights):
            return NotImplemented
        kinds = tuple(sorted(set(self.obstacle) | set(other.obstacle)))
        return (set(self.obstacle) == set(other.obstacle)
                and np.array_equal(self.vector(kinds), other.vector(kinds)))

    __hash__ = None

    def __copy__(self):
        return self  # immutable

    def __deepcopy__(self, memo):
        return self  # immutable (the read-only mapping itself cannot be deep-copied)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self):
        """Return plain floats and lists for YAML/JSON."""
        return {'w_D': [float(v) for v in self.w_D], 'w_C': float(self.w_C),
                'obstacle': {kind: [float(v) for v in block]
                             for kind, block in self.obstacle.items()},
                'w_B': float(self.w_B), 'w_S': float(self.w_S),
                'w_P': [float(v) for v in self.w_P]}

    @classmethod
    def from_dict(cls, data):
        """Build weights from :meth:`to_dict` output (validated)."""
        if not isinstance(data, dict):
            raise ValueError(f'reward weights must be a mapping, got {type(data).__name__}')
        missing = [key for key in ('w_D', 'w_C') if key not in data]
        if missing:
            raise ValueError(f'reward weights are missing key(s) {missing}')
        unknown = sorted(set(data) - {'w_D', 'w_C', 'obstacle', 'w_B', 'w_S', 'w_P'})
        if unknown:
            raise ValueError(f'reward weights have unknown key(s) {unknown}')
        obstacle = data.get('obstacle') or {}
        if not isinstance(obstacle, dict):
            raise ValueError('reward weights: obstacle must be a mapping kind -> 4 numbers')
        return cls(w_D=data['w_D'], w_C=data['w_C'], obstacle=obstacle,
                   w_B=data.get('w_B', 0.0), w_S=data.get('w_S', 0.0), w_P=data.get('w_P'))


# ---------------------------------------------------------------------- input checks
def check_trajectory(value, what, length=None):
    """Return ``value`` as a new float array (T, 7), or raise ValueError naming ``what``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be a (T, {N_JOINTS}) array of numbers, got '
                         f'{type(value).__name__} that is not one') from None
    if arr.ndim != 2 or arr.shape[1] != N_JOINTS:
        raise ValueError(f'{what} must have shape (T, {N_JOINTS}), got {arr.shape}')
    if arr.shape[0] < 2:
        raise ValueError(f'{what} needs at least 2 samples, got {arr.shape[0]}')
    if length is not None and arr.shape[0] != length:
        raise ValueError(f'{what} has {arr.shape[0]} samples, expected {length}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{what} contains NaN or inf')
    return arr


_UNCHECKED = object()


def check_models(scene, kin=_UNCHECKED, weights=_UNCHECKED):
    """Raise ValueError unless ``scene`` is a Scene, ``kin`` kinematics, ``weights`` weights.

    Parameters
    ----------
    scene : Scene
    kin : ArmKinematics, optional
        Checked (if given) for what the features use: ``fk`` and 7 joints.
    weights : RewardWeights, optional
        Checked if given.
    """
    from coadapt_ros.scene import Scene
    if not isinstance(scene, Scene):
        raise ValueError(f'scene must be a Scene, got {type(scene).__name__}')
    usable = callable(getattr(kin, 'fk', None)) and getattr(kin, 'n_joints', 0) == N_JOINTS
    if kin is not _UNCHECKED and not usable:
        raise ValueError(f'kin must be the arm\'s ArmKinematics ({N_JOINTS} joints), got '
                         f'{type(kin).__name__}')
    if weights is not _UNCHECKED and not isinstance(weights, RewardWeights):
        raise ValueError(f'weights must be RewardWeights, got {type(weights).__name__}')


def check_inputs(y, y_D, var_D):
    """Validate y, y_D (T, 7) and var_D (T, 7, >= 0); return new float arrays."""
    y = check_trajectory(y, 'y')
    y_D = check_trajectory(y_D, 'y_D', y.shape[0])
    var_D = check_trajectory(var_D, 'var_D', y.shape[0])
    if np.any(var_D < 0.0):
        raise ValueError('var_D must be non-negative')
    return y, y_D, var_D


# ---------------------------------------------------------------------- per-step pieces
def imitation_scale(var_D):
    """Return ``exp(-sigma^2)`` (T, 7) for variances ``var_D`` (T, 7)."""
    return np.exp(-np.asarray(var_D, dtype=float))


def posture_basis(n_steps, n_bumps=POSTURE_BUMPS):
    """Return the posture bumps ``b_m(t)`` (T, M): smooth, zero at both ends, over the phase.

    Bump m is ``sin^2`` over the phase interval ``[m, m + 2] / (M + 1)`` (zero outside it), so
    neighbouring bumps overlap by half and they sum to 1 inside ``[1, M] / (M + 1)``; one bump
    is ``sin^2(pi u)``, u the phase in [0, 1].
    """
    phase = np.linspace(0.0, 1.0, int(n_steps))[:, None] * (n_bumps + 1)
    local = np.clip(phase - np.arange(n_bumps)[None, :], 0.0, 2.0)   # (T, M) in [0, 2]
    return np.sin(0.5 * np.pi * local) ** 2


def posture_coefficients(w_P, var_D):
    """Return the linear coefficients (T, 7) of the posture reward.

    ``lin(t, j) = sum_m w_P,jm b_m(t) exp(-sigma_j^2(t))``, so that ``w_P . phi_P = sum_t
    sum_j lin(t, j) (y_j(t) - y_D,j(t))``; ``var_D`` (T, 7) the imitation's variance.
    """
    basis = posture_basis(np.shape(var_D)[0])
    return (basis @ np.asarray(w_P, dtype=float).reshape(N_JOINTS, POSTURE_BUMPS).T
            * imitation_scale(var_D))


def posture_features(y, y_D, var_D):
    """Return ``phi_P`` (7 M,), joint-major: ``sum_t b_m(t) exp(-sigma_j^2) (y_j - y_D,j)``.

    ``y``, ``y_D`` and ``var_D`` are (T, 7); the bumps are :func:`posture_basis`.
    """
    scaled = (np.asarray(y, dtype=float) - y_D) * imitation_scale(var_D)
    return (posture_basis(scaled.shape[0]).T @ scaled).T.reshape(-1)


def obstacle_step_features(tool, tool_D, center, radius):
    """Per-step features of one obstacle, before the sum over t.

    Parameters
    ----------
    tool, tool_D : ndarray, shape (T, 3)
        Tool points E(y(t)) and E(y_D(t)).
    center : ndarray, shape (3,)
    radius : float

    Returns
    -------
    ndarray, shape (T, 4)
        ``[||r||, (E - E_D)^T] exp(-||r||^2 / d_k)``, i.e. minus the paper's bracket (the
        minus of ``f_E`` moved in), so that summing over t gives phi_O,k.
    """
    r = tool - center
    dist2 = np.einsum('ti,ti->t', r, r)
    decay = np.exp(-dist2 / radius)
    out = np.empty((tool.shape[0], OBSTACLE_FEATURES))
    out[:, 0] = np.sqrt(dist2) * decay
    out[:, 1:] = (tool - tool_D) * decay[:, None]
    return out


def border_step_features(tool, table):
    """Return ``-sum_i exp(-||E - B_i||^2 / d_min)`` per step, shape (T,)."""
    diff = tool[:, None, :] - table.border_points[None, :, :]
    return -np.exp(-np.einsum('tbi,tbi->tb', diff, diff) / table.d_min).sum(axis=1)


def surface_step_features(tool, table):
    """Return ``-h(t)^2`` per step, h the tool height above the table plane, shape (T,)."""
    return -(tool[:, 2] - table.surface_height) ** 2


def features(y, y_D, var_D, scene, kin):
    """Return the feature vector phi(y) in the layout of :class:`RewardWeights`.

    Parameters
    ----------
    y : array_like, shape (T, 7)
        Trajectory to score (joint angles, rad).
    y_D : array_like, shape (T, 7)
        Imitation mean.
    var_D : array_like, shape (T, 7)
        Imitation variance sigma_i^2(t) (>= 0).
    scene : Scene
    kin : ArmKinematics
        Provides ``fk`` (tool point E).

    Returns
    -------
    RewardWeights
        phi with an obstacle block for every kind of the scene (sum over its obstacles).
    """
    y, y_D, var_D = check_inputs(y, y_D, var_D)
    check_models(scene, kin)
    tool = kin.fk(np.concatenate([y, y_D]))
    tool, tool_D = tool[:y.shape[0]], tool[y.shape[0]:]
    return _features_from_tool(y, y_D, var_D, tool, tool_D, scene)


def _features_from_tool(y, y_D, var_D, tool, tool_D, scene):
    phi_D = -np.sum((y - y_D) ** 2 * imitation_scale(var_D), axis=0)
    phi_C = -float(np.sum(np.diff(y, axis=0) ** 2))
    blocks = {kind: np.zeros(OBSTACLE_FEATURES) for kind in scene.obstacle_kinds()}
    for obstacle in scene.obstacles:
        blocks[obstacle.kind] = blocks[obstacle.kind] + obstacle_step_features(
            tool, tool_D, obstacle.center, obstacle.radius).sum(axis=0)
    phi_B = float(border_step_features(tool, scene.table).sum())
    phi_S = float(surface_step_features(tool, scene.table).sum())
    return RewardWeights(w_D=phi_D, w_C=phi_C, obstacle=blocks, w_B=phi_B, w_S=phi_S,
                         w_P=posture_features(y, y_D, var_D))


def reward(y, y_D, var_D, scene, weights, kin):
    """Return ``f(y) = weights . features(y, ...)`` (float; larger is better)."""
    check_models(scene, weights=weights)
    return weights.dot(features(y, y_D, var_D, scene, kin))


# ---------------------------------------------------------------------- optimiser pieces
@dataclass(frozen=True)
class ResponseModel:
    """The task-space response reward terms of one scene and weights, ready for optimisation.

    The per-step cost ``c_t(E) = -(sum_k w_O,k . phi_O,k,t + w_B phi_B,t + w_S phi_S,t)`` (the
    negative response reward at one sample, to be minimised) as a function of the tool point
    E (3,), given the imitation tool point E_D(t). Built by :func:`response_model`.
    """

    centers: np.ndarray        # (K, 3) obstacles with a non-zero weight block
    radii: np.ndarray          # (K,)
    w_dist: np.ndarray         # (K,)
    w_dev: np.ndarray          # (K, 3)
    borders: np.ndarray        # (2, 3)
    d_min: float
    w_B: float
    surface_height: float
    w_S: float

    @property
    def active(self):
        """Return whether any response term has a non-zero weight."""
        return bool(self.centers.shape[0] or self.w_B != 0.0 or self.w_S != 0.0)

    def cost(self, tool, tool_D):
        """Return c_t for tool points (T, 3) given E_D (T, 3): shape (T,)."""
        return self.evaluate(tool, tool_D, derivatives=False)[0]

    @cached_property
    def _bumps(self):
        """Obstacles and (if weighted) borders as Gaussian bumps, evaluated in one pass.

        Bump j costs ``-(w_dist ||r|| + w_dev . (E - E_D) + offset) exp(-||r||^2 / d)``,
        r = E - centre: an obstacle has offset 0; a border is ``w_dist = 0, w_dev = 0,
        offset = -w_B`` with ``d = d_min``, i.e. ``w_B exp(-||r||^2 / d_min)``.
        Returns (centres (J, 3), d (J, 1), w_dist (J, 1), w_dev (J, 3), offset (J, 1)).
        """
        borders = self.borders if self.w_B != 0.0 else np.empty((0, 3))
        n_b = borders.shape[0]
        centers = np.vstack([self.centers, borders])
        scale = np.concatenate([self.radii, np.full(n_b, self.d_min)])[:, None]
        w_dist = np.concatenate([self.w_dist, np.zeros(n_b)])[:, None]
        w_dev = np.vstack([self.w_dev, np.zeros((n_b, 3))])
        offset = np.concatenate([np.zeros(self.centers.shape[0]), np.full(n_b, -self.w_B)])
        return centers, scale, w_dist, w_dev, offset[:, None]

    def evaluate(self, tool, tool_D, derivatives=True):
        """Return c_t (T,) and, if ``derivatives``, its gradient (T, 3) and Hessian (T, 3, 3)."""
        n = tool.shape[0]
        cost = np.zeros(n)
        grad = np.zeros((n, 3)) if derivatives else None
        hess = np.zeros((n, 3, 3)) if derivatives else None
        if self._bumps[0].shape[0]:
            self._add_bumps(tool, tool_D, cost, grad, hess)
        if self.w_S != 0.0:
            height = tool[:, 2] - self.surface_height
            cost += self.w_S * height ** 2
            if derivatives:
                grad[:, 2] += 2.0 * self.w_S * height
                hess[:, 2, 2] += 2.0 * self.w_S
        return cost, grad, hess

    def _add_bumps(self, tool, tool_D, cost, grad, hess):
        """Add the bumps' cost and derivatives (see ``_bumps``) in place, all bumps at once.

        With ``g = exp(-||r||^2 / d)``, ``a = w_dist ||r|| + w_dev . (E - E_D) + offset`` and
        ``c = -2 g / d`` (so grad g = c r) the Hessian of ``a g`` is
        ``alpha r r^T + beta I + c (grad a r^T + r grad a^T)`` with
        ``alpha = 4 a g / d^2 - g w_dist / ||r||^3`` and ``beta = -2 a g / d + g w_dist / ||r||``.
        """
        centers, scale, w_dist, w_dev, offset = self._bumps
        r = tool[None, :, :] - centers[:, None, :]                      # (J, T, 3)
        dist2 = np.einsum('jta,jta->jt', r, r)
        gauss = np.exp(-dist2 / scale)
        dist = np.sqrt(dist2)
        amp = w_dist * dist + w_dev @ (tool - tool_D).T + offset        # (J, T)
        cost -= np.einsum('jt,jt->t', amp, gauss)
        if grad is None:
            return
        safe = np.maximum(dist, 1e-9)
        c = (-2.0 / scale) * gauss
        g_over = gauss * w_dist / safe
        # grad a = (w_dist / ||r||) r + w_dev, so grad (a g) = (g_over + a c) r + g w_dev
        grad -= np.einsum('jt,jta->ta', g_over + amp * c, r) + gauss.T @ w_dev
        alpha = 4.0 * amp * gauss / scale ** 2 - g_over / (safe * safe)
        beta = -2.0 * amp * gauss / scale + g_over
        # alpha r r^T + c (grad a r^T + r grad a^T) = v r^T + r v^T with
        # v = alpha r / 2 + c grad a = (alpha / 2 + c w_dist / ||r||) r + c w_dev
        half = ((0.5 * alpha - (2.0 / scale) * g_over)[:, :, None] * r
                + c[:, :, None] * w_dev[:, None, :])
        outer = half.transpose(1, 2, 0) @ r.transpose(1, 0, 2)          # sum over bumps
        hess -= outer + outer.transpose(0, 2, 1)
        hess.reshape(-1, 9)[:, ::4] -= beta.sum(axis=0)[:, None]        # the diagonals


def response_model(scene, weights):
    """Return the :class:`ResponseModel` of ``scene`` under ``weights``.

    Obstacles whose kind has an all-zero weight block are left out (they cost nothing).
    """
    check_models(scene, weights=weights)
    keep = [o for o in scene.obstacles if np.any(weights.obstacle_block(o.kind) != 0.0)]
    blocks = np.array([weights.obstacle_block(o.kind) for o in keep]).reshape(-1, 4)
    return ResponseModel(
        centers=np.array([o.center for o in keep], dtype=float).reshape(-1, 3),
        radii=np.array([o.radius for o in keep], dtype=float),
        w_dist=blocks[:, 0].copy(), w_dev=blocks[:, 1:].copy(),
        borders=scene.table.border_points, d_min=scene.table.d_min, w_B=float(weights.w_B),
        surface_height=scene.table.surface_height, w_S=float(weights.w_S))


def reward_and_gradient(y, y_D, var_D, scene, weights, kin):
    """Return f(y) and its exact gradient df/dy, shape (T, 7) (E_D held fixed).

    Parameters
    ----------
    y, y_D, var_D : array_like, shape (T, 7)
    scene : Scene
    weights : RewardWeights
    kin : ArmKinematics

    Returns
    -------
    value : float
    grad : ndarray, shape (T, 7)
    """
    y, y_D, var_D = check_inputs(y, y_D, var_D)
    check_models(scene, kin, weights)
    w_D = weights.w_D * imitation_scale(var_D)
    dev = y - y_D
    value = -float(np.sum(w_D * dev ** 2))
    grad = -2.0 * w_D * dev
    step = np.diff(y, axis=0)
    value -= weights.w_C * float(np.sum(step ** 2))
    grad[1:] -= 2.0 * weights.w_C * step
    grad[:-1] += 2.0 * weights.w_C * step
    if np.any(weights.w_P != 0.0):
        lin = posture_coefficients(weights.w_P, var_D)
        value += float(np.sum(lin * dev))
        grad += lin
    model = response_model(scene, weights)
    if model.active:
        tool, jac = kin.fk_and_jacobian(y)
        tool_D = kin.fk(y_D)
        cost, grad_e, _ = model.evaluate(tool, tool_D)
        value -= float(cost.sum())
        grad -= np.einsum('ti,tij->tj', grad_e, jac)
    return value, grad
