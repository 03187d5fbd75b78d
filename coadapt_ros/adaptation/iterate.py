"""The SQP iterate of one window: a linearisation point that keeps what is derived from it.

An :class:`Iterate` is fixed by its fields: the problem, the window's first sample index, the
fixed sample before the window, the window's samples ``Y`` and the time of the zero-action
rollout sample after them (None for a terminal window). These fields are the cache key: they
are frozen (the arrays read-only), and every cached value (FK, the objective, the constraint
rows, the Gauss-Newton blocks, the body rows) is a function of them alone, so a cached value
can never belong to another window or another fixed sample.
"""

from dataclasses import dataclass

import numpy as np

from coadapt_ros.adaptation.problem import body_violation, window_evaluation
from coadapt_ros.kinematics import ChainPass


def _frozen(array):
    array.setflags(write=False)
    return array


class cached_property:   # noqa: N801 (named as functools', which takes a lock per access)
    """A property computed once per instance and kept in its ``__dict__``."""

    def __init__(self, func):
        self.func = func
        self.__doc__ = func.__doc__

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, instance, owner=None):
        if instance is None:
            return self
        value = instance.__dict__[self.name] = self.func(instance)
        return value


@dataclass(frozen=True, eq=False, init=False)
class Iterate:
    """A window iterate Y (L, 7) with FK data, maybe also of the rollout sample after it.

    Attributes
    ----------
    problem : Problem
    first : int
        Time index of ``Y[0]``.
    y_fixed : ndarray, shape (7,)
        The fixed sample before the window, ``y(first - 1)``.
    Y : ndarray, shape (L, 7)
        The window's samples.
    rollout_time : int or None
        Time of the rollout sample after the window (``first + L``; None for a terminal
        window): the window's moved iterates evaluate it with their FK (see
        :func:`linearise`).
    tool_all, jac_all : ndarray, shapes (n, 3) and (n, 3, 7)
        Tool points and Jacobians of the window's samples and, if ``next_y`` is set, of the
        rollout sample after them (n = L or L + 1). Everything derived from them is kept over
        all n samples, so the next window (shifted by one sample) inherits it.
    next_y : ndarray, shape (7,) or None
        The rollout sample, if evaluated.
    chain : ChainPass or None
        Whole arm: the chain pass of the n samples (collision spheres).
    """

    problem: object
    first: int
    y_fixed: np.ndarray
    Y: np.ndarray
    rollout_time: object
    tool_all: np.ndarray
    jac_all: np.ndarray
    next_y: np.ndarray = None
    chain: ChainPass = None

    def __init__(self, problem, first, y_fixed, Y, rollout_time, tool_all, jac_all,
                 next_y=None, chain=None):
        # frozen: the fields go straight into __dict__ (a frozen dataclass's own __init__
        # costs several times more, and an adaptation builds thousands of iterates)
        vars(self).update(problem=problem, first=first, y_fixed=y_fixed, Y=Y,
                          rollout_time=rollout_time, tool_all=tool_all, jac_all=jac_all,
                          next_y=next_y, chain=chain)

    @property
    def L(self):
        """Return the number of window samples L."""
        return self.Y.shape[0]

    @property
    def times(self):
        """Time indices (L,) of the window's samples."""
        return np.arange(self.first, self.first + self.L)

    @property
    def tool(self):
        """Tool points of the window's samples (L, 3)."""
        return self.tool_all[:self.L]

    @property
    def jac(self):
        """Jacobians of the window's samples (L, 3, 7)."""
        return self.jac_all[:self.L]

    # ------------------------------------------------------------------ cached values
    def _seed(self, name, value):
        """Store an inherited cached value (the cached_property's slot)."""
        self.__dict__[name] = value

    @cached_property
    def obstacle_dist_all(self):
        """Return the distances (K, n) of all tool points to the obstacle centres."""
        return self.problem.distances(self.tool_all)

    @cached_property
    def obstacle_rows_all(self):
        """Return the linearised obstacle rows ``n^T J`` (K, n, 7) of all tool points."""
        return self.problem.obstacle_rows(self.tool_all, self.jac_all, self.obstacle_dist_all)

    @property
    def obstacle_dist(self):
        """Distances (K, L) of the window's tool points to the obstacle centres."""
        return self.obstacle_dist_all[:, :self.L]

    @property
    def obstacle_rows(self):
        """Linearised obstacle rows (K, L, 7) of the window's samples."""
        return self.obstacle_rows_all[:, :self.L]

    @cached_property
    def body_gap_all(self):
        """Return the whole-arm gaps (n, K + 1, S) of all samples (m): ``Problem.body_gaps``."""
        return self.problem.body_gaps(self.chain.centres)

    @cached_property
    def mid_chain(self):
        """Return the chain pass of the n segment midpoints ``(y(t-1) + y(t)) / 2``, or None.

        Whole arm with ``segment_rows``: the segment into each of the n samples, the first
        from ``y_fixed`` (a controller moves the arm along these chords).
        """
        if self.chain is None or not self.problem.segments:
            return None
        return self.problem.kin.chain_pass(segment_midpoints(self.y_fixed, self.samples_all))

    @cached_property
    def both_chain(self):
        """Return one chain pass of the n samples, then of the n midpoints (if constrained)."""
        mid = self.mid_chain
        return self.chain if mid is None else ChainPass.stacked(self.chain, mid)

    @cached_property
    def mid_gap_all(self):
        """Return the whole-arm gaps (n, K + 1, S) of the segment midpoints, or None."""
        mid = self.mid_chain
        return None if mid is None else self.problem.body_gaps(mid.centres, segments_from=0)

    @cached_property
    def mid_tool_gap_all(self):
        """Return the tool's gaps (n, K) to d_k + margin at the segment midpoints, or None."""
        mid = self.mid_chain
        return None if mid is None else self.problem.tool_segment_gaps(mid)

    @cached_property
    def samples_all(self):
        """Return the n samples (n, 7): ``Y`` and, if evaluated, ``next_y`` (read-only)."""
        if self.next_y is None:
            return self.Y
        return _frozen(np.concatenate([self.Y, self.next_y[None]]))

    @cached_property
    def terms(self):
        """Return the per-sample objective terms (``SampleTerms``) of all n samples."""
        Y = self.samples_all
        body = None if self.chain is None else self._body_violation()
        return self.problem.sample_terms(self.first, Y, self.y_fixed, self.tool_all,
                                         self.jac_all, self.obstacle_dist_all, body)

    def _body_violation(self):
        """Return the whole-arm violation (n,) of the samples and the segments into them."""
        both = self.__dict__.get('_both_gap')   # (2n, K + 1, S): samples, then midpoints
        if both is None:
            body = body_violation(self.body_gap_all)
            if self.mid_gap_all is None:
                return body
            body = body + body_violation(self.mid_gap_all)
        else:   # one reduction over both (row by row: the same sums)
            parts = body_violation(both)
            n = parts.size // 2
            body = parts[:n] + parts[n:]
        return body + np.maximum(-self.mid_tool_gap_all, 0.0).sum(axis=1)

    @cached_property
    def evaluation(self):
        """Return the window objective (``Evaluation``): cost, gradient, violation, steps."""
        evaluation = window_evaluation(self.problem, self.terms, self.L)
        if self.rollout_time is not None and self.problem.guide is not None:
            cost, grad = self.problem.tail_cost(self.first + self.L - 1, self.Y[-1])
            evaluation.cost += cost
            evaluation.grad[-1] += grad
        return evaluation

    @cached_property
    def gauss_newton(self):
        """Return ``J^T [H_E]_+ J`` (L, 7, 7): the response terms' convex model, or None."""
        h_e = self.evaluation.hess
        if h_e is None:
            return None
        vals, vecs = np.linalg.eigh(h_e)
        # batched matmuls: several times faster than the equivalent 3-operand einsums
        h_psd = (vecs * np.maximum(vals, 0.0)[:, None, :]) @ vecs.transpose(0, 2, 1)
        jac = self.jac
        return jac.transpose(0, 2, 1) @ (h_psd @ jac)

    @cached_property
    def body_near(self):
        """Return whether a sphere of the window's samples is near an object or the table."""
        gap = self.body_gap_all[:self.L]
        limit = self.problem.config.body_check_distance
        if self.mid_gap_all is not None and (
                self.mid_gap_all[:self.L].min() < limit
                or self.mid_tool_gap_all[:self.L].min(initial=np.inf) < limit):
            return True
        return bool(gap.min() < limit)

    @cached_property
    def pair_gaps_all(self):
        """Return the gaps (n, P) of every flat body pair of all samples (m).

        ``Problem.pair_gap_table``: per sample, in the flat pair order of
        :class:`~coadapt_ros.adaptation.problem.BodySlots`.
        """
        return self.problem.pair_gap_table(self.body_gap_all, self.mid_gap_all,
                                           self.mid_tool_gap_all)

    @cached_property
    def body_slots_all(self):
        """Return the body rows (``BodySlots``, see ``Problem.body_slots``) of all n samples.

        (Per sample: the next window inherits those of its samples.)
        """
        if self.mid_chain is None:
            return self.problem.body_slots(self.chain, self.body_gap_all,
                                           flat=self.pair_gaps_all)
        return self.problem.body_slots(self.both_chain, self.body_gap_all, self.mid_gap_all,
                                       self.mid_tool_gap_all, flat=self.pair_gaps_all)

    @cached_property
    def body_slots(self):
        """Return the window's body rows (``BodySlots`` of its L samples)."""
        return self.body_slots_all.samples(slice(None, self.L))

    def body_pairs(self, samples, pair):
        """Return the rows (P, 14) and gaps (P,) of body pairs at this iterate.

        ``samples`` (P,) and ``pair`` (P,) as in :class:`~coadapt_ros.adaptation.problem.
        BodySlots` (e.g. the pairs of the slots of a QP assembled at another iterate). The
        rows come from this iterate's own slots where those hold every pair: a QP here, or
        the next window's, needs the slots anyway (the rows of a pair are the same in any
        batch).
        """
        slots = self.body_slots_all
        match = slots.pairs[samples] == pair[:, None]                    # (P, M)
        if match.any(axis=1).all():
            rows = slots.rows[samples, match.argmax(axis=1)]
        else:
            rows = self.problem.pair_rows(self.both_chain, samples, pair)
        return rows, self.pair_gaps_all[samples, pair]

    # ------------------------------------------------------------------ new iterates
    def moved(self, step):
        """Return the iterate ``Y + step`` of the same window (fresh FK)."""
        return linearise(self.problem, self.first, self.y_fixed, self.Y + step,
                         self.rollout_time)

    def shifted(self, rollout_time):
        """Return the next window's iterate: drop ``Y[0]`` (committed), append ``next_y``.

        The next window's fixed sample is ``Y[0]``; its rollout sample is at
        ``rollout_time``. What is cached over the n samples is inherited. None if the rollout
        sample was not evaluated.
        """
        if self.next_y is None:
            return None
        chain = None if self.chain is None else self.chain.rows(slice(1, None))
        shifted = Iterate(self.problem, self.first + 1, self.Y[0], self.samples_all[1:],
                          rollout_time, self.tool_all[1:], self.jac_all[1:], chain=chain)
        cached = self.__dict__
        if 'obstacle_dist_all' in cached:
            shifted._seed('obstacle_dist_all', self.obstacle_dist_all[:, 1:])
        if 'obstacle_rows_all' in cached:
            shifted._seed('obstacle_rows_all', self.obstacle_rows_all[:, 1:])
        if 'terms' in cached:   # the new window's y_fixed is the committed sample Y[0]
            shifted._seed('terms', self.terms.shifted())
        if 'body_gap_all' in cached:
            shifted._seed('body_gap_all', self.body_gap_all[1:])
        if cached.get('mid_chain') is not None:   # the segment into Y[1] is unchanged
            shifted._seed('mid_chain', self.mid_chain.rows(slice(1, None)))
            if 'mid_gap_all' in cached:
                shifted._seed('mid_gap_all', self.mid_gap_all[1:])
            if 'mid_tool_gap_all' in cached:
                shifted._seed('mid_tool_gap_all', self.mid_tool_gap_all[1:])
        if 'pair_gaps_all' in cached:
            shifted._seed('pair_gaps_all', self.pair_gaps_all[1:])
        if 'body_slots_all' in cached:
            shifted._seed('body_slots_all', self.body_slots_all.samples(slice(1, None)))
        return shifted


def segment_midpoints(y_fixed, q, out=None):
    """Return the midpoints (n, 7) ``(q(t-1) + q(t)) / 2`` of the segments into samples q.

    ``q`` (n, 7), the first segment from ``y_fixed`` (7,); written into ``out`` (n, 7) if
    given (it must not overlap ``q``).
    """
    mid = np.empty_like(q) if out is None else out
    mid[0] = y_fixed
    mid[1:] = q[:-1]
    mid += q
    mid *= 0.5
    return mid


def linearise(problem, first, y_fixed, Y, rollout_time):
    """Return the :class:`Iterate` of window samples Y (L, 7) starting at time ``first``.

    FK and Jacobians of Y and, unless ``rollout_time`` is None, of the zero-action rollout
    sample at ``rollout_time`` come from one call. With whole-arm constraints the same chain
    pass also places the collision spheres.
    """
    Y = _frozen(Y)
    L = Y.shape[0]
    nxt = None if rollout_time is None else _frozen(problem.guess_next(Y[-1], rollout_time))
    n = L if nxt is None else L + 1
    if not (isinstance(y_fixed, np.ndarray) and y_fixed.dtype == float
            and not y_fixed.flags.writeable):   # (a moved iterate's is frozen already)
        y_fixed = _frozen(np.array(y_fixed, dtype=float))
    if problem.segments:
        # the samples, then the segment midpoints into them (y(t-1) + y(t)) / 2, in one array
        configs = np.empty((2 * n, Y.shape[1]))
        configs[:L] = Y
        if nxt is not None:
            configs[L] = nxt
        q = configs[:n]
        segment_midpoints(y_fixed, q, out=configs[n:])
    else:
        q = Y if nxt is None else np.concatenate([Y, nxt[None]])
    q = _frozen(q)
    if problem.whole_arm:
        if not problem.segments:
            chain = problem.kin.chain_pass(q)
            lin = Iterate(problem, first, y_fixed, Y, rollout_time, chain.tool, chain.jac,
                          nxt, chain)
            lin._seed('samples_all', q)
            return lin
        # the samples and the segment midpoints into them in one chain pass and one gap
        # evaluation (every iterate's merit needs both)
        both = problem.kin.chain_pass(configs)
        gap = problem.body_gaps(both.centres, segments_from=n)
        chain = both.rows(slice(None, n))
        lin = Iterate(problem, first, y_fixed, Y, rollout_time, chain.tool, chain.jac, nxt,
                      chain)
        lin._seed('samples_all', q)
        lin._seed('mid_chain', both.rows(slice(n, None)))
        lin._seed('both_chain', both)
        lin._seed('body_gap_all', gap[:n])
        lin._seed('mid_gap_all', gap[n:])
        lin._seed('_both_gap', gap)
        return lin
    tool, jac = problem.kin.fk_and_jacobian(q)
    lin = Iterate(problem, first, y_fixed, Y, rollout_time, tool, jac, nxt)
    lin._seed('samples_all', q)
    return lin
