"""The window problem: everything fixed during one adapt() call, and the window's cost and rows.

A window is samples ``first .. first + L - 1`` of the trajectory, after the fixed sample
``y_fixed = y(first - 1)``. Its cost ``F`` is the negated reward of the window's samples
(imitation, smoothness of the steps into them, response terms), its constraints the tool
rows (``||E - O_k|| >= d_k + margin``, the tool above the table), the joint and velocity
limits, the terminal goal (last window) and, with ``whole_arm``, the body rows: every
collision sphere out of every object's body and above the table (:func:`body_gaps`,
:func:`body_slots`). The functions here are the mathematics of these terms on arrays; an
:class:`~coadapt_ros.adaptation.iterate.Iterate` evaluates them at one point and keeps them.
"""

from dataclasses import dataclass

import numpy as np

from coadapt_ros.rewards import imitation_scale, posture_coefficients, response_model

#: Candidates per rigid body (the spheres of one joint frame) and object for a window's body
#: rows: the rows of one body's spheres against one object are nearly dependent beyond a few
#: (the active-set rounds drop dependent rows). With two, a hand pressed against an object
#: left its third sphere out of the QP, and steps that pushed it in were rejected over and
#: over (knife training: 282 QPs with two, 239 with three).
BODY_PER_GROUP = 3
#: Slack (rad) of the goal-reach bounds of the samples over the exact reach (rounding).
REACH_TOL = 1e-9


@dataclass
class SampleTerms:
    """Per-sample parts of the window objective of n samples (see :meth:`Problem.sample_terms`).

    Attributes
    ----------
    cost : ndarray, shape (n,)
        Imitation, smoothness (of the step into the sample) and response terms.
    grad : ndarray, shape (n, 7)
        Their gradient (the smoothness part of it added by :func:`window_evaluation`).
    hess : ndarray, shape (n, 3, 3) or None
        Task-space Hessians of the response terms (None without response terms).
    violation : ndarray, shape (n,)
        Obstacle, table and (whole arm) body violation (m).
    steps : ndarray, shape (n, 7)
        ``Y(t) - Y(t-1)``.
    """

    cost: np.ndarray
    grad: np.ndarray
    hess: np.ndarray
    violation: np.ndarray
    steps: np.ndarray

    def shifted(self):
        """Return the terms without the first sample (views)."""
        return SampleTerms(self.cost[1:], self.grad[1:],
                           None if self.hess is None else self.hess[1:],
                           self.violation[1:], self.steps[1:])


@dataclass
class Evaluation:
    """The window objective at an iterate of L samples (see :func:`window_evaluation`).

    Attributes
    ----------
    cost : float
        F, the window cost (negated reward).
    grad : ndarray, shape (L, 7)
        dF/dY.
    hess : ndarray, shape (L, 3, 3) or None
        Task-space Hessians of the response terms.
    violation : float
        Total constraint violation (m) of the tool and (whole arm) body rows.
    steps : ndarray, shape (L, 7)
        ``Y(t) - Y(t-1)``, the first from ``y_fixed``.
    """

    cost: float
    grad: np.ndarray
    hess: np.ndarray
    violation: float
    steps: np.ndarray


@dataclass
class BodySlots:
    """The body rows of a window iterate of L samples, M slots per sample (see body_slots).

    Attributes
    ----------
    rows : ndarray, shape (L, M, 14)
        The linearised gap of the pair in each slot: its coefficients on the previous sample
        (a segment pair's), then on its own (zero in free slots).
    lower : ndarray, shape (L, M)
        ``-gap`` of the pair (m; -inf in free slots).
    pairs : ndarray, shape (L, M)
        Flat ``object * S + sphere`` index of the pair (object K: the table), plus ``(K + 1)
        S`` for a pair of the segment into the sample; ``2 (K + 1) S + k`` for the tool and
        obstacle k at that segment's midpoint; -1 in free slots.
    any : bool
        Whether a slot is used.
    """

    rows: np.ndarray
    lower: np.ndarray
    pairs: np.ndarray
    any: bool

    def samples(self, index):
        """Return the slots of the samples ``index`` (a slice: views)."""
        pairs = self.pairs[index]
        return BodySlots(self.rows[index], self.lower[index], pairs, bool((pairs >= 0).any()))


class Problem:
    """Everything fixed during one adapt() call, shared by the window solvers.

    Parameters
    ----------
    y_D, var_D : ndarray, shape (T, 7)
        Imitation mean and variance (checked).
    scene : Scene
    weights : RewardWeights
    kin : ArmKinematics
    config : AdaptationConfig
    """

    def __init__(self, y_D, var_D, scene, weights, kin, config, guide=None):
        self.y_D = y_D
        # the terminal target inside the limits (a ProMP end may overshoot them by ~1e-7)
        self.goal = kin.clip(y_D[-1])
        self.T = y_D.shape[0]
        self.kin = kin
        self.config = config
        self.scene = scene
        self.weights = weights
        self.tool_D = kin.fk(y_D)
        self.w_diag = weights.w_D * imitation_scale(var_D)       # (T, 7)
        self.two_w_diag = 2.0 * self.w_diag   # the imitation's curvature (the QP's diagonal)
        self.w_C = float(weights.w_C)
        # the posture reward w_P . phi_P is linear in Y: cost -= sum lin * (Y - y_D)
        self.posture = (posture_coefficients(weights.w_P, var_D)
                        if np.any(weights.w_P != 0.0) else None)              # (T, 7)
        self.model = response_model(scene, weights)
        self.centers, self.radii = scene.obstacle_arrays()
        self.K = self.centers.shape[0]
        self._centre_columns = tuple(self.centers[None, :, None, a] for a in range(3))
        self.clear_min = self.radii + config.obstacle_margin     # (K,)
        self.height_min = scene.table.surface_height + config.table_margin
        # whole arm: centre distances (K, S) and heights (S,) every collision sphere must keep
        self.whole_arm = bool(config.whole_arm and kin.n_spheres)
        self.segments = bool(self.whole_arm and config.segment_rows)
        # the midpoints keep smaller margins than the samples: along a link or the tool that
        # slides on its margin at the samples, the segment rows stay inactive (not dependent)
        self.segment_relief = config.body_margin - min(config.segment_margin, config.body_margin)
        self.segment_table_relief = (config.body_table_margin
                                     - min(config.segment_margin, config.body_table_margin))
        self.segment_tool_clear = self.clear_min - 0.5 * config.clearance_tol
        self.body_clear = (scene.body_radii()[:, None] + kin.sphere_radii[None, :]
                           + config.body_margin)
        self.body_height = (scene.table.surface_height + config.body_table_margin
                            + kin.sphere_radii)
        # the spheres of one joint frame are one rigid body: per object, only its nearest
        # spheres enter a QP (the rows of several would be linearly dependent)
        self.sphere_group = np.unique(kin._sphere_frame, return_inverse=True)[1].reshape(-1)
        self.n_groups = int(self.sphere_group.max(initial=-1)) + 1
        # per flat pair (see BodySlots): kind (0 sample, 1 segment, 2 tool), object (K: the
        # table), sphere, block (0 sample, 1 segment) and its rigid-body group within a sample
        S, objects = kin.n_spheres, self.K + 1
        flat = np.arange(2 * objects * S + self.K)
        self._pair_kind = np.minimum(flat // (objects * S), 2)
        self._pair_object = np.where(self._pair_kind < 2, (flat // max(S, 1)) % objects,
                                     flat - 2 * objects * S)
        self._pair_sphere = flat % max(S, 1)
        self._pair_block = np.minimum(self._pair_kind, 1)
        self._pair_inner = (self._pair_object * self.n_groups
                            + self.sphere_group[self._pair_sphere] if S else flat * 0)
        self._group_stride = objects * self.n_groups
        self.lower, self.upper = kin.lower, kin.upper
        longest = self.T * 7   # limits tiled over a window's flattened samples
        dt = config.duration / (self.T - 1)
        self.max_step = (config.velocity_scale * kin.velocity_limits * dt
                         if config.velocity_limits else None)
        if self.max_step is not None:
            self.max_step_flat = np.resize(self.max_step, longest)
            # per sample t, the largest step into it (row 0 unused): the velocity limits,
            # lowered near the ends by the ramp from and to rest (see ``end_ramp``)
            self.max_steps = np.vstack([self.max_step[None], step_envelope(
                np.arange(self.T) * dt, config.velocity_scale * kin.velocity_limits,
                config.end_ramp)])
            self.max_steps_flat = self.max_steps.reshape(-1)
        self.sample_lower, self.sample_upper = self._sample_limits()
        self.sample_lower_flat = self.sample_lower.reshape(-1)
        self.sample_upper_flat = self.sample_upper.reshape(-1)
        # zero-action rollout of the deviation state: y' - y_D' = C A C^-1 (y - y_D)
        self.rollout = config.C @ config.A @ np.linalg.inv(config.C)
        self.guide = None if guide is None else self._guide_arrays(guide)

    def _guide_arrays(self, guide):
        """Return the guide (T, 7) checked and read-only."""
        guide = np.array(guide, dtype=float)
        if guide.shape != self.y_D.shape or not np.all(np.isfinite(guide)):
            raise ValueError(f'guide must be a finite array of shape {self.y_D.shape}, got '
                             f'shape {guide.shape}')
        guide.setflags(write=False)
        return guide

    def tail_cost(self, t, y):
        """Return the cost-to-go model (float) after sample t at y (7,), and its gradient.

        With a guide (the coarse whole-trajectory plan) the rest of the trajectory after a
        window's last sample t is modelled about the guide: its slope is the smoothness pull
        of the guide's next sample, ``-2 w_C (g(t+1) - g(t))`` (the one term of the tail
        that depends on y(t)), and its curvature ``guide_weight`` per joint holds the
        window's end near the guide. The tail behind a body costs far more than the
        imitation alone says; this model lets a window meet a body on the side the whole
        plan passes it. The committed samples are the window's own optimum: the imitation's
        pull decays within a few samples, so the end's pull reaches the first samples only
        through the constraints between.
        """
        guide = self.guide
        slope = -2.0 * self.w_C * (guide[t + 1] - guide[t])
        dev = y - guide[t]
        weight = self.config.guide_weight
        return float(slope @ dev + weight * (dev @ dev)), slope + 2.0 * weight * dev

    def _sample_limits(self):
        """Return ``sample_lower``, ``sample_upper`` (T, 7): the limits and the goal's reach.

        With velocity limits, a sample farther from the goal than the later steps' bounds
        add up to (:attr:`max_steps`, the ramp to rest included) leaves no feasible way to
        the goal: every feasible trajectory keeps ``|y(t) - goal| <= sum_{s > t} max_steps[s]``.
        The bound holds at the whole-trajectory optimum anyway; it tells a receding-horizon
        window, whose terminal goal lies beyond it, how far it may wander. (The last sample
        keeps the joint limits: the terminal rows hold it at the goal.)
        """
        lower = np.tile(self.lower, (self.T, 1))
        upper = np.tile(self.upper, (self.T, 1))
        if self.max_step is not None and self.T > 1:
            reach = np.cumsum(self.max_steps[:0:-1], axis=0)[::-1] + REACH_TOL   # (T-1, 7)
            np.maximum(lower[:-1], self.goal - reach, out=lower[:-1])
            np.minimum(upper[:-1], self.goal + reach, out=upper[:-1])
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    def guess_next(self, y_prev, t):
        """Return the zero-action rollout sample at time t from y_prev = y(t-1), kept feasible."""
        reference = self.y_D if self.guide is None else self.guide
        guess = reference[t] + self.rollout @ (y_prev - reference[t - 1])
        return self._feasible_after(guess, y_prev, t)

    def _feasible_after(self, guess, y_prev, t):
        """Return ``guess`` (7,) moved into sample t's bounds and velocity reach of y_prev."""
        lower, upper = self.sample_lower[t], self.sample_upper[t]
        if self.max_step is not None:
            step = self.max_steps[t]
            lower = np.maximum(lower, y_prev - step)
            upper = np.minimum(upper, y_prev + step)
        return np.minimum(np.maximum(guess, lower), upper)   # np.clip, without its overhead

    def initial_guess(self):
        """Return the starting trajectory (T, 7): y_D inside the bounds, velocity-feasible."""
        y = self.kin.clip(self.y_D if self.guide is None else self.guide)
        y[0] = self.y_D[0]  # fixed, even if a rounding puts it a hair outside the limits
        for t in range(1, self.T):
            y[t] = self._feasible_after(y[t], y[t - 1], t)
        return y

    # ------------------------------------------------------------------ tool rows
    def distances(self, tool):
        """Return the distances (K, n) of tool points (n, 3) to the obstacle centres."""
        ox, oy, oz = (column[0] for column in self._centre_columns)
        return _norm3(tool[None, :, 0] - ox, tool[None, :, 1] - oy,
                      tool[None, :, 2] - oz)                                 # (K, n)

    def obstacle_rows(self, tool, jac, dist):
        """Return the linearised obstacle rows ``n^T J`` (K, n, 7) of tool points (n, 3).

        ``n = (E - O_k) / max(||E - O_k||, 1e-9)``, ``dist`` (K, n) the distances; the QP
        replaces n on a centre.
        """
        diff = tool[None, :, :] - self.centers[:, None, :]
        normal = diff / np.maximum(dist, 1e-9)[:, :, None]
        return np.einsum('kta,tai->kti', normal, jac)

    def violation(self, tool, dist=None):
        """Return obstacle (K, L) and table (L,) violations (m, >= 0) of tool points (L, 3).

        ``dist`` (K, L), the tool points' distances to the obstacle centres, if known.
        """
        if dist is None:
            dist = self.distances(tool)
        obstacle = np.maximum(0.0, self.clear_min[:, None] - dist)
        table = np.maximum(0.0, self.height_min - tool[:, 2])
        return obstacle, table

    # ------------------------------------------------------------------ objective
    def sample_terms(self, first, Y, y_fixed, tool, jac, dist=None, body=None):
        """Return the per-sample terms of samples ``first, first + 1, ...`` (n of them).

        ``Y`` (n, 7), ``tool`` (n, 3), ``jac`` (n, 3, 7), ``dist`` (K, n) if known, ``body``
        (n,) the samples' whole-arm violation (m, see :func:`body_violation`) if checked;
        ``y_fixed`` is the sample before ``first``. Every term is a sum over samples
        (smoothness: of the step into each sample), so a window evaluated together with the
        rollout sample after it also gives, shifted by one, most of the next window's
        evaluation (see :func:`window_evaluation`).
        """
        span = slice(first, first + Y.shape[0])
        dev = Y - self.y_D[span]
        w_dev = self.w_diag[span] * dev
        cost = np.einsum('ti,ti->t', w_dev, dev)
        grad = 2.0 * w_dev
        steps = np.empty_like(Y)
        steps[0] = Y[0] - y_fixed
        np.subtract(Y[1:], Y[:-1], out=steps[1:])
        cost += self.w_C * np.einsum('ti,ti->t', steps, steps)
        if self.posture is not None:
            lin = self.posture[span]
            cost -= np.einsum('ti,ti->t', lin, dev)
            grad -= lin
        hess = None
        if self.model.active:
            c_e, g_e, hess = self.model.evaluate(tool, self.tool_D[span])
            cost += c_e
            grad += np.einsum('ta,tai->ti', g_e, jac)
        obstacle, table = self.violation(tool, dist)
        violation = obstacle.sum(axis=0) + table
        if body is not None:
            violation = violation + body
        return SampleTerms(cost, grad, hess, violation, steps)

    def merit(self, lin, mu, terminal):
        """Return (l1 merit, cost F, total violation in m) of a window iterate ``lin``."""
        evaluation = lin.evaluation
        merit = evaluation.cost + mu * evaluation.violation
        if terminal:
            merit += self.config.terminal_penalty * float(np.abs(lin.Y[-1] - self.goal).sum())
        return merit, evaluation.cost, evaluation.violation

    # ------------------------------------------------------------------ body rows
    def body_gaps(self, centres, segments_from=None):
        """Return the whole-arm gaps (n, K + 1, S) of sphere centres (n, S, 3) (m).

        Entry (t, k, s): ``||c_s - O_k|| - (r_s + body_k + body_margin)`` for k < K and, last,
        the sphere's height above ``table + body_table_margin + r_s``; negative: violated.
        ``segments_from``: the centres from this index on are of segment midpoints (0: all),
        whose margins are ``segment_margin`` (at most the sample margins), see
        :attr:`AdaptationConfig.segment_margin`.
        """
        gap = np.empty((centres.shape[0], self.K + 1, centres.shape[1]))
        if self.K:
            ox, oy, oz = self._centre_columns
            dist = _norm3(centres[:, None, :, 0] - ox, centres[:, None, :, 1] - oy,
                          centres[:, None, :, 2] - oz)                       # (n, K, S)
            np.subtract(dist, self.body_clear, out=gap[:, :-1])
        gap[:, -1] = centres[:, :, 2] - self.body_height
        if segments_from is not None:
            mid = gap[segments_from:]
            mid[:, :-1] += self.segment_relief
            mid[:, -1] += self.segment_table_relief
        return gap

    def tool_segment_gaps(self, mid_chain):
        """Return the tool's gaps (n, K) at segment midpoints (m).

        ``||E - O_k|| - (d_k + obstacle_margin - clearance_tol / 2)``: a chord may dip half
        the verification's tolerance below the samples' bound before its row is active.
        """
        return (self.distances(mid_chain.tool) - self.segment_tool_clear[:, None]).T

    def body_slots(self, chain, gap, mid_gap=None, tool_gap=None, flat=None):
        """Return the body rows (:class:`BodySlots`) of a window's L samples.

        ``chain`` is the :class:`~coadapt_ros.kinematics.ChainPass` of the window's n >= L
        samples and, if the segments are constrained too, then of the n segment midpoints
        ``(Y(t-1) + Y(t)) / 2`` into them (the first from ``y_fixed``); ``gap`` (L, K + 1, S)
        the samples' :meth:`body_gaps`, ``mid_gap`` the same of the midpoints, and
        ``tool_gap`` (L, K) the tool's :meth:`tool_segment_gaps` there. Per sample, the
        ``body_rows`` sphere-object, sphere-table and (segment) tool-object pairs with the
        smallest gaps below ``body_check_distance`` fill the sample's slots (in pair order,
        so that an unchanged set keeps its slots and the previous multipliers); other slots
        stay free (no coefficients, no lower bound). Only the ``BODY_PER_GROUP`` nearest
        spheres of each rigid body (the spheres of one joint frame) per object are
        candidates: the rows of more of one rigid body's spheres against one object would be
        nearly dependent. A pair's row is the linearised gap, ``n^T J_s
        dY + s >= -gap`` (n: the unit vector from the centre, or up for the table); a
        segment pair's row is ``n^T J_s(q_mid) (dY(t-1) + dY(t)) / 2``. The rows have 14
        coefficients: on the previous sample, then on their own. ``flat``: the samples'
        :meth:`pair_gap_table` of these gaps, if known.
        """
        config, L = self.config, gap.shape[0]
        m = config.body_rows
        rows = np.zeros((L, m, 14))
        lower = np.full((L, m), -np.inf)
        pairs = np.full((L, m), -1)
        if flat is None:
            flat = self.pair_gap_table(gap, mid_gap, tool_gap)
        samples, pair, pair_gap = self._near_pairs(flat)
        if not samples.size:
            return BodySlots(rows=rows, lower=lower, pairs=pairs, any=False)
        samples, pair, pair_gap, slots = self._fill_slots(samples, pair, pair_gap, m)
        rows[samples, slots] = self.pair_rows(chain, samples, pair)
        lower[samples, slots] = -pair_gap
        pairs[samples, slots] = pair
        return BodySlots(rows=rows, lower=lower, pairs=pairs, any=True)

    def pair_gap_table(self, gap, mid_gap=None, tool_gap=None):
        """Return the gaps (n, P) of every flat pair (see :class:`BodySlots`) per sample.

        ``gap`` (n, K + 1, S), ``mid_gap`` (n, K + 1, S) and ``tool_gap`` (n, K) as in
        :meth:`body_slots` (without midpoints: the sample pairs alone).
        """
        n = gap.shape[0]
        if mid_gap is None:
            return gap.reshape(n, -1)
        return np.concatenate([gap.reshape(n, -1), mid_gap.reshape(n, -1), tool_gap], axis=1)

    def pair_rows(self, chain, samples, pair):
        """Return the body rows (P, 14) of the flat pairs ``pair`` (P,) at ``samples`` (P,).

        Pairs as in :class:`BodySlots`; ``chain`` the pass of the n samples, then of the n
        segment midpoints into them (see :meth:`body_slots`).
        """
        n = chain.tool.shape[0] // 2   # (without midpoints only sample pairs occur)
        kind = self._pair_kind[pair]          # sample, segment, tool
        at = samples + n * (kind > 0)         # a segment's midpoint in the pass
        rows = np.zeros((pair.size, 14))
        spheres = kind < 2
        if spheres.all():
            row = self._pair_rows(chain, at, pair)
        else:
            row = np.empty((pair.size, 7))
            if spheres.any():
                row[spheres] = self._pair_rows(chain, at[spheres], pair[spheres])
            row[~spheres] = self._tool_rows(chain, at[~spheres], self._pair_object[
                pair[~spheres]])
        segment = kind > 0   # d q_mid / dY(t-1) = d q_mid / dY(t) = I / 2
        if segment.any():
            rows[segment, :7] = rows[segment, 7:] = 0.5 * row[segment]
            rows[~segment, 7:] = row[~segment]
        else:
            rows[:, 7:] = row
        return rows

    def _near_pairs(self, flat):
        """Return (samples, flat pairs, gaps) (P,) of the pairs below ``body_check_distance``.

        ``flat`` (L, P): the gaps of every flat pair per sample (:meth:`pair_gap_table`).
        Only pairs that can fill a slot: per sample, rigid body and object (or the table),
        the ``BODY_PER_GROUP`` nearest spheres (of the samples and of the segments apart).
        """
        t, pair = np.nonzero(flat < self.config.body_check_distance)
        if not t.size:
            empty = np.empty(0, dtype=int)
            return empty, empty, np.empty(0)
        pair_gap = flat[t, pair]
        # rigid-body groups: ((block L + t) (K + 1) + k) n_groups + group of the sphere, and
        # a group each (negative, in the order found) for the tool at a midpoint
        group = (self._pair_block[pair] * flat.shape[0] + t) * self._group_stride
        group += self._pair_inner[pair]
        tool = self._pair_kind[pair] == 2
        if tool.any():
            group[tool] = -1 - np.arange(int(tool.sum()))
        order = np.lexsort((pair_gap, group))
        keep = order[_rank_in_runs(group[order]) < BODY_PER_GROUP]
        return t[keep], pair[keep], pair_gap[keep]

    @staticmethod
    def _fill_slots(samples, pair, pair_gap, m):
        """Keep each sample's m smallest gaps; return them with their slots (pair order).

        Slots in pair order: a sample whose set of pairs is unchanged keeps their slots (and
        the previous QP's multipliers on them).
        """
        order = np.lexsort((pair_gap, samples))
        keep = order[_rank_in_runs(samples[order]) < m]
        keep = keep[np.lexsort((pair[keep], samples[keep]))]
        samples = samples[keep]
        return samples, pair[keep], pair_gap[keep], _rank_in_runs(samples)

    def _tool_rows(self, chain, samples, objects):
        """Return ``n^T J`` (P, 7) of the tool at ``samples`` of chain and ``objects`` (P,)."""
        diff = chain.tool[samples] - self.centers[objects]
        dist = np.linalg.norm(diff, axis=1)
        normal = np.zeros_like(diff)
        normal[:, 2] = 1.0   # a tool point on a centre: push it up
        inside = dist > 1e-9
        normal[inside] = diff[inside] / dist[inside, None]
        return np.einsum('pa,pai->pi', normal, chain.jac[samples])

    def _pair_rows(self, chain, samples, pair):
        """Return ``n^T J_s`` (P, 7) of the flat sphere pairs ``pair`` (P,) at chain ``samples``.

        (Sample or segment pairs: the object, or K for the table, and the sphere of each.)
        """
        spheres = self._pair_sphere[pair]
        objects = self._pair_object[pair]
        centres = chain.centres[samples, spheres]
        normal = np.zeros((pair.size, 3))
        normal[:, 2] = 1.0
        on_object = objects < self.K
        if on_object.all():   # (the common case: no table pair)
            diff = centres - self.centers[objects]
            dist = np.sqrt(np.add.reduce(diff * diff, axis=1))   # np.linalg.norm's sum
            inside = dist > 1e-9   # a centre on the object's centre keeps "up"
            if inside.all():
                normal = diff / dist[:, None]
            else:
                normal[inside] = diff[inside] / dist[inside, None]
        elif on_object.any():
            diff = centres[on_object] - self.centers[objects[on_object]]
            dist = np.sqrt(np.add.reduce(diff * diff, axis=1))
            inside = dist > 1e-9
            normal[np.flatnonzero(on_object)[inside]] = diff[inside] / dist[inside, None]
        return self.kin.sphere_normal_rows(chain, samples, spheres, normal, centres)


def _norm3(x, y, z):
    """Return the lengths of vectors given per coordinate (arrays of one shape; overwritten).

    Summed as numpy's einsum sums a 3-vector's squares, ``(x^2 + z^2) + y^2``, so the result
    equals the einsum it replaces bit for bit, in half the time.
    """
    x *= x
    y *= y
    z *= z
    x += z
    x += y
    return np.sqrt(x, out=x)


def _rank_in_runs(keys):
    """Return each element's position (n,) within its run of equal ``keys`` (n,), sorted."""
    return np.arange(keys.size) - np.searchsorted(keys, keys)   # minus its run's start


def step_envelope(times, velocity_limits, ramp):
    """Return the largest joint steps (N - 1, n) of segments on ``times`` (N,), ends at rest.

    Each segment may move a joint at most its velocity limit times the segment's duration
    and, within ``ramp`` seconds of either end, at most what a constant acceleration
    ``v_max / ramp`` allows from rest at the start and to rest at the end: over ``[t0, t1]``
    ``v_max (t1^2 - t0^2) / (2 ramp)`` from the start (``t`` measured from it), likewise
    from the end. ``ramp`` 0: the velocity limits only.

    Parameters
    ----------
    times : ndarray, shape (N,)
        Increasing sample times (s).
    velocity_limits : ndarray, shape (n,)
        Velocity limits (rad/s), already scaled.
    ramp : float
        Time (s) to reach the full velocity limit from rest (and to stop from it).

    Returns
    -------
    ndarray, shape (N - 1, n)
    """
    times = np.asarray(times, dtype=float)
    begin, end = times[:-1] - times[0], times[1:] - times[0]
    span = np.diff(times)
    if ramp > 0:
        total = times[-1] - times[0]
        from_start = (end ** 2 - begin ** 2) / (2.0 * ramp)
        to_end = ((total - begin) ** 2 - (total - end) ** 2) / (2.0 * ramp)
        span = np.minimum(span, np.minimum(from_start, to_end))
    return span[:, None] * np.asarray(velocity_limits)[None, :]


def body_violation(gap):
    """Return the whole-arm violation (n,) of samples with :meth:`Problem.body_gaps` ``gap``."""
    return np.maximum(-gap, 0.0).sum(axis=(1, 2))


def window_evaluation(problem, terms, L):
    """Return the :class:`Evaluation` of a window of L samples from its per-sample terms."""
    steps = terms.steps[:L]
    cost = float(terms.cost[:L].sum())
    two_w_c = 2.0 * problem.w_C
    grad = terms.grad[:L] + two_w_c * steps
    grad[:-1] -= two_w_c * steps[1:]
    hess = None if terms.hess is None else terms.hess[:L]
    return Evaluation(cost, grad, hess, float(terms.violation[:L].sum()), steps)
