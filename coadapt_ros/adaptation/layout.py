"""The window QP's layout: variables, row blocks and the fixed sparsity pattern, built once.

Variables ``x = [dY (7L), s (n_s), e (7, terminal windows only)]``, the slacks ``s = [s_obs
(K L), s_tab (L), s_body (M L)]``. Constraint matrix, block by block (as in OSQP's MPC
example, with ``scipy.sparse.kron`` and ``bmat``)::

                    dY                          s        e
    box          [ I_7L                                       ]   trust region, joint limits
    velocity     [ kron(I_L, I_7) - kron(S_L, I_7)            ]   (velocity limits only)
    obstacles    [ kron(1_K, kron(I_L, 1_7^T))  |            ]
    table        [ kron(I_L, 1_7^T)              |  I_n_s     ]   linearised rows + slack
    body         [ kron(I_L + S_L, 1_{M x 7})    |            ]   (whole-arm windows only)
    slacks       [                                  I_n_s     ]   s >= 0
    terminal     [ [0 .. I_7; 0 .. I_7]                 [-I; I]]   (terminal windows only)

(S_L the sub-diagonal shift). The Hessian's upper triangle is ``kron(I_L, triu(1_7x7))`` (the
diagonal only without response terms and obstacles) plus the smoothness coupling
``kron(S_L^T, I_7)``. Every entry of the pattern records where its value comes from: the
P values are the L upper 7x7 blocks (``49 j + 7 a + b``) and the coupling (the last value);
the A values are +1, -1 and then 7 coefficients per linearised obstacle and table row and 14
per body row (on the previous sample, then on its own: a body slot may hold a pair of the
segment into its sample), in row order. :class:`QPLayout` keeps the CSC pattern and these
sources, so that a window QP only gathers its values into OSQP's order (``Px =
p_values[p_perm]``).
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

#: Positions of the constant coefficients +1 and -1 in a window QP's A values.
ONE, MINUS_ONE = 0, 1
#: Position of the first linearised coefficient (obstacle, table, body rows) in the A values.
FIRST_ROW_VALUE = 2


@dataclass(frozen=True)
class QPLayout:
    """The layout of a window QP of L samples (every array read-only; see the module notes).

    Attributes
    ----------
    L, K, body_slots : int
        Samples, obstacles, body-row slots per sample (M, 0 without body rows).
    terminal, velocity, dense_blocks : bool
        Terminal window, velocity rows, full 7x7 Hessian blocks.
    n_y, n_b, n_s, n, m : int
        Step variables (7L), body rows (M L), slacks, variables, rows.
    row_velocity, row_obstacle, row_table, row_body, row_slack, row_terminal : int
        First row of each row block.
    first_obs, first_tab, first_body, n_a_values : int
        Positions of the obstacle, table and body coefficients in the A values; their size.
    p_indptr, p_indices, p_perm, p_dummy : ndarray
        CSC pattern of P's upper triangle, ``Px = p_values[p_perm]``, and a positive definite
        stand-in with this pattern for OSQP's setup.
    a_indptr, a_indices, a_perm : ndarray
        CSC pattern of A, ``Ax = a_values[a_perm]``.
    dense_dst, dense_src : ndarray
        The dY columns of the rows before the slack rows as a dense (row_slack, n_y) buffer:
        ``dense.flat[dense_dst] = a_values[dense_src]``.
    band_dst, band_src : ndarray
        P's dY block in LAPACK upper band storage (8, n_y):
        ``band.flat[band_dst] = p_values[band_src]``.
    last_sample_rows : ndarray
        Terminal windows: the box, obstacle and table rows of the last sample.
    row_sample : ndarray, shape (row_slack + 7 terminal,)
        The sample of each row before the slacks, then of the terminal equalities (the
        active-set rounds' rows).
    """

    L: int
    K: int
    body_slots: int
    terminal: bool
    velocity: bool
    dense_blocks: bool
    n_y: int
    n_b: int
    n_s: int
    n: int
    m: int
    row_velocity: int
    row_obstacle: int
    row_table: int
    row_body: int
    row_slack: int
    row_terminal: int
    first_obs: int
    first_tab: int
    first_body: int
    n_a_values: int
    p_indptr: np.ndarray
    p_indices: np.ndarray
    p_perm: np.ndarray
    p_dummy: np.ndarray
    a_indptr: np.ndarray
    a_indices: np.ndarray
    a_perm: np.ndarray
    dense_dst: np.ndarray
    dense_src: np.ndarray
    band_dst: np.ndarray
    band_src: np.ndarray
    last_sample_rows: np.ndarray
    row_sample: np.ndarray

    def time_blocks(self):
        """Return {name: (first row, rows, rows per sample)} of the row blocks by sample.

        (Built once per layout: the warm starts of every window read it.)
        """
        blocks = self.__dict__.get('_time_blocks')
        if blocks is None:
            blocks = self._build_time_blocks()
            object.__setattr__(self, '_time_blocks', blocks)
        return blocks

    def _build_time_blocks(self):
        L, K, m = self.L, self.K, self.body_slots
        blocks = {'box': (0, 7 * L, 7)}
        if self.velocity:
            blocks['velocity'] = (self.row_velocity, 7 * L, 7)
        blocks.update({f'obstacle {k}': (self.row_obstacle + k * L, L, 1) for k in range(K)})
        blocks['table'] = (self.row_table, L, 1)
        blocks.update({f'slack {k}': (self.row_slack + k * L, L, 1) for k in range(K + 1)})
        if m:
            blocks['body'] = (self.row_body, m * L, m)
            blocks['slack body'] = (self.row_slack + (K + 1) * L, m * L, m)
        return blocks


def _sourced(pattern, source):
    """Return ``pattern``'s entries (COO) with data ``source(rows, cols) + 1`` (never zero)."""
    coo = sp.coo_matrix(pattern)
    coo.eliminate_zeros()
    return sp.coo_matrix((source(coo.row, coo.col) + 1.0, (coo.row, coo.col)),
                         shape=coo.shape)


def _csc(matrix):
    """Return (indptr, indices, perm) of a sourced matrix in sorted CSC, data = values[perm]."""
    csc = sp.csc_matrix(matrix)
    csc.sort_indices()
    return _ro(csc.indptr), _ro(csc.indices), _ro(np.rint(csc.data).astype(int) - 1)


def _ro(array):
    array = np.array(array)
    array.setflags(write=False)
    return array


def _constant(value):
    return lambda rows, cols: np.full(rows.shape, float(value))


@lru_cache(maxsize=None)
def qp_layout(L, terminal, K, velocity, dense_blocks, body_slots):
    """Return the :class:`QPLayout` of a window (cached: the same for every adapt() call).

    Parameters
    ----------
    L : int
        Window samples.
    terminal : bool
        The window carries the terminal goal (rows and the variables e).
    K : int
        Obstacles.
    velocity : bool
        Velocity-limit rows.
    dense_blocks : bool
        Full 7x7 Hessian blocks (response terms or obstacles), else the diagonal only.
    body_slots : int
        Body-row slots per sample (0: the tool-only QP).
    """
    m = body_slots
    n_y, n_b = 7 * L, m * L
    n_s = K * L + L + n_b
    n_e = 7 if terminal else 0
    n = n_y + n_s + n_e
    eye_L, eye_7 = sp.identity(L), sp.identity(7)
    shift = sp.eye(L, k=-1)   # sample j-1 -> j

    # ---- P: the upper 7x7 blocks, then the smoothness coupling of consecutive samples
    block = np.triu(np.ones((7, 7))) if dense_blocks else np.eye(7)
    blocks = _sourced(sp.kron(eye_L, block),
                      lambda r, c: 49 * (r // 7) + 7 * (r % 7) + c % 7)
    coupling = _sourced(sp.kron(shift.T, eye_7), _constant(49 * L))
    P = sp.bmat([[blocks + coupling, None], [None, sp.csr_matrix((n - n_y, n - n_y))]])
    p_indptr, p_indices, p_perm = _csc(P)
    diagonal = p_indices == np.repeat(np.arange(n), np.diff(p_indptr))
    p_dummy = _ro(np.where(diagonal, 1.0, 1e-3))   # diagonally dominant: positive definite

    # ---- A, row block by row block
    first_obs = FIRST_ROW_VALUE
    first_tab = first_obs + 7 * K * L
    first_body = first_tab + 7 * L
    one, minus_one = _constant(ONE), _constant(MINUS_ONE)
    per_row = sp.kron(eye_L, np.ones((1, 7)))
    # the linearised rows (obstacles by obstacle, the table, the body slots by sample), each
    # with 7 coefficients of its own sample, in row order
    linearised = _sourced(sp.kron(np.ones((K + 1, 1)), per_row),
                          lambda r, c: first_obs + 7 * r + c % 7)
    if m:   # body rows: 14 coefficients, the previous sample's 7 (segment rows) and their own
        own = sp.kron(eye_L, np.ones((m, 7)))
        linearised = sp.vstack([linearised, _sourced(
            own + sp.kron(shift, np.ones((m, 7))),
            lambda r, c: first_body + 14 * r + 7 * (c // 7 == r // m) + c % 7)])
    rows = [[_sourced(sp.identity(n_y), one), None, None]]                         # box
    if velocity:
        rows.append([(_sourced(sp.kron(eye_L, eye_7), one)
                      + _sourced(sp.kron(shift, eye_7), minus_one)), None, None])
    rows.append([linearised, _sourced(sp.identity(n_s), one), None])
    rows.append([None, _sourced(sp.identity(n_s), one), None])                   # s >= 0
    if terminal:   # -e <= dY(L-1) - target <= e as the pair dY - e <= t, dY + e >= t
        last = sp.hstack([sp.csr_matrix((7, n_y - 7)), eye_7])
        rows.append([_sourced(sp.vstack([last, last]), one), None,
                     sp.vstack([_sourced(eye_7, minus_one), _sourced(eye_7, one)])])
    if not terminal:
        rows = [row[:2] for row in rows]
    A = sp.bmat(rows)
    a_indptr, a_indices, a_perm = _csc(A)

    row_velocity = n_y
    row_obstacle = row_velocity + (n_y if velocity else 0)
    row_table = row_obstacle + K * L
    row_body = row_table + L
    row_slack = row_body + n_b
    row_terminal = row_slack + n_s
    # the dY columns of the rows before the slacks, for the active-set rounds' dense rows
    cols = np.repeat(np.arange(n), np.diff(a_indptr))
    on_dy = (cols < n_y) & (a_indices < row_slack)
    # P's dY block in band storage: block upper triangles, then the coupling (band row 0)
    a_idx, b_idx = np.triu_indices(7)
    j = np.arange(L)[:, None]
    band_rows = np.broadcast_to(7 + a_idx - b_idx, (L, a_idx.size))
    band_cols = 7 * j + b_idx
    band_dst = np.concatenate([(band_rows * n_y + band_cols).ravel(), np.arange(7, n_y)])
    band_src = np.concatenate([(49 * j + 7 * a_idx + b_idx).ravel(),
                               np.full(n_y - 7, 49 * L)])
    # (not the body rows: a segment row of the last sample also moves the one before)
    last_sample_rows = np.concatenate([
        np.arange(n_y - 7, n_y),
        row_obstacle + L * np.arange(K + 1) + L - 1])   # obstacles, then the table
    row_sample = np.full(row_slack + n_e, L - 1)   # the terminal equalities: the last
    row_sample[:n_y] = np.arange(n_y) // 7
    if velocity:
        row_sample[row_velocity:row_velocity + n_y] = np.arange(n_y) // 7
    row_sample[row_obstacle:row_body] = np.arange(row_body - row_obstacle) % L
    row_sample[row_body:row_slack] = np.arange(n_b) // max(m, 1)
    return QPLayout(
        L=L, K=K, body_slots=m, terminal=terminal, velocity=velocity,
        dense_blocks=dense_blocks, n_y=n_y, n_b=n_b, n_s=n_s, n=n, m=A.shape[0],
        row_velocity=row_velocity, row_obstacle=row_obstacle, row_table=row_table,
        row_body=row_body, row_slack=row_slack, row_terminal=row_terminal,
        first_obs=first_obs, first_tab=first_tab, first_body=first_body,
        n_a_values=first_body + 14 * n_b, p_indptr=p_indptr, p_indices=p_indices,
        p_perm=p_perm, p_dummy=p_dummy, a_indptr=a_indptr, a_indices=a_indices,
        a_perm=a_perm, dense_dst=_ro(a_indices[on_dy] * n_y + cols[on_dy]),
        dense_src=_ro(a_perm[on_dy]), band_dst=_ro(band_dst), band_src=_ro(band_src),
        last_sample_rows=_ro(last_sample_rows), row_sample=_ro(row_sample))
