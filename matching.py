"""The bipartite matcher of IBC's bidirectional curriculum (paper Eq. (hgg)).

Every curriculum update assigns each of the K target pairs (s0*, s_g*) of T* a *distinct* past
trajectory tau^i from the pool of N >= K trajectories, so that the summed cost w of
Eq. (hgg_cost) is minimal.  "Distinct" is the diversity constraint of Eq. (with_constraint): at
most one state of each trajectory may enter the curriculum.

The paper (Section 4.2, citing Ahuja et al. 1993) solves this with Minimum Cost Maximum Flow on

    source --(cap 1, cost 0)--> trajectory i --(cap 1, cost w[i, j])--> target j --(cap 1, cost 0)--> sink

A maximum flow has value K (every target gets one trajectory); the cheapest such flow is the
optimal matching.  Two interchangeable solvers are offered:

``method="mcmf"``  our successive-shortest-path min-cost flow on exactly that graph, written to be
                   read next to the paper: exact float costs (the authors' C program truncated
                   them to multiples of 1e-6), node potentials (Johnson reweighting) so every
                   shortest-path search is a Dijkstra search on non-negative reduced costs, and
                   numpy for the relaxations.

``method="scipy"`` ``scipy.optimize.linear_sum_assignment`` on the same matrix.  A rectangular
                   linear assignment is the same optimisation problem, so both return the same
                   optimal total (assignments may differ only under ties).  It is a compiled
                   Jonker-Volgenant solver and ~20x faster, which is why the training scripts
                   use it by default (``--matching-method scipy``); ``mcmf`` is the one to read.

Both take ``cost`` of shape (N, K) -- rows are pool trajectories, columns are targets, ``+inf``
forbids a pair -- and return, for every target column, the index of the row assigned to it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

METHODS = ("mcmf", "scipy")


def _validate(cost) -> np.ndarray:
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be a 2-D (N trajectories, K targets) array, got shape {cost.shape}")
    n, k = cost.shape
    if n == 0 or k == 0:
        raise ValueError(f"cost must have at least one row and one column, got shape {cost.shape}")
    if n < k:
        raise ValueError(
            f"need at least as many trajectories (rows) as targets (columns) for a complete matching, "
            f"got shape {cost.shape} (N={n} < K={k})"
        )
    if np.isnan(cost).any():
        raise ValueError("cost contains NaN; use +inf to forbid a pair")
    if np.isneginf(cost).any():
        raise ValueError("cost contains -inf; only finite values and +inf (forbidden pair) are allowed")
    return cost


def _infeasible(detail: str) -> ValueError:
    return ValueError(f"no feasible complete matching: {detail} (too many +inf entries in cost)")


def min_cost_matching(cost, method: str = "mcmf") -> np.ndarray:
    """Minimum-cost matching of every target column to a distinct trajectory row (Eq. (hgg)).

    Args:
        cost: float array (N, K), N >= K; ``cost[i, j]`` = w(target j, trajectory i) of
            Eq. (hgg_cost); ``+inf`` means the pair is not allowed.
        method: ``"mcmf"`` (our successive-shortest-path min-cost max-flow) or ``"scipy"``
            (``scipy.optimize.linear_sum_assignment``).  Same optimum.

    Returns:
        int64 array ``rows`` of length K: ``rows[j]`` is the trajectory assigned to target j.
        The rows are distinct and ``cost[rows, arange(K)].sum()`` is minimal
        (see :func:`matching_cost`).

    Raises:
        ValueError: NaN or -inf in ``cost``, a non-2-D or empty array, N < K, an unknown method,
            or no complete matching with finite cost exists.
    """
    if method not in METHODS:
        raise ValueError(f"unknown matching method {method!r}; valid methods: {', '.join(METHODS)}")
    cost = _validate(cost)
    if method == "scipy":
        return _scipy_matching(cost)
    return _mcmf_matching(cost)


def matching_cost(cost, rows) -> float:
    """Total cost sum_j cost[rows[j], j] of a matching (what the scripts log as the curriculum cost)."""
    cost = np.asarray(cost, dtype=np.float64)
    return float(cost[np.asarray(rows), np.arange(cost.shape[1])].sum())


def _scipy_matching(cost: np.ndarray) -> np.ndarray:
    try:
        row_ind, col_ind = linear_sum_assignment(cost)
    except ValueError as err:  # scipy: "cost matrix is infeasible"
        raise _infeasible(str(err)) from err
    rows = np.empty(cost.shape[1], dtype=np.int64)
    rows[col_ind] = row_ind
    if not np.isfinite(cost[rows, np.arange(cost.shape[1])]).all():
        raise _infeasible("the best matching uses a forbidden pair")
    return rows


def _mcmf_matching(w: np.ndarray) -> np.ndarray:
    """Successive shortest paths on source -> trajectories -> targets -> sink, unit capacities.

    State of the flow.  Because every edge has capacity 1 and flow is sent one unit at a time,
    the flow is described completely by the matching: ``row_of[j]`` is the trajectory sending
    its unit to target j (-1 if target j still has no flow into the sink), and ``matched_row[i]``
    says whether trajectory i already carries a unit from the source.  The residual graph then
    holds the edges

        source -> i          cost 0          if trajectory i is free
        i -> j               cost  w[i, j]   if i is not matched to j (and w[i, j] < inf)
        j -> row_of[j]       cost -w[i, j]   the reverse of a used edge (undo an assignment)
        j -> sink            cost 0          if target j is free

    Each augmentation finds the cheapest source -> sink path in this residual graph and pushes
    one unit along it; after K augmentations the flow is maximal (value K) and, by the
    successive-shortest-path theorem, of minimum cost.

    Potentials (Johnson reweighting).  Residual costs can be negative (reverse edges, negative
    w), which Dijkstra cannot handle.  We keep a potential pi for every node and search with
    reduced costs  c_pi(u, v) = c(u, v) + pi[u] - pi[v] >= 0.  Reduced and true path lengths
    differ by pi[source] - pi[sink] only, so shortest paths are the same.  After each search,
    pi[v] += min(dist[v], dist[sink]) keeps every residual reduced cost non-negative for the
    next round, including the edges the augmentation reverses.

    Speed.  Shortest paths have a fixed shape: source -> a free trajectory -> a target, then
    zero or more (target -> its matched trajectory -> another target) hops, then -> sink.  So
    the search runs over the K target nodes only, and the first hop (a minimum over all free
    trajectories per target) is cached and refreshed only for targets whose cheapest free
    trajectory was just used.  All relaxations are vectorised over targets with numpy.
    """
    n, k = w.shape
    cols = np.arange(k)
    # -- potentials ------------------------------------------------------------------------
    # pi_source = 0 throughout.  With no flow yet, the shortest distance to target j is
    # min_i w[i, j]; using it as pi_col makes every reduced edge cost >= 0 from the start, even
    # with negative costs.
    pi_row = np.zeros(n)
    if not np.isfinite(w).any(axis=0).all():
        bad = np.flatnonzero(~np.isfinite(w).any(axis=0))
        raise _infeasible(f"target column(s) {bad.tolist()} allow no trajectory")
    pi_col = w.min(axis=0)
    pi_sink = pi_col.min()
    # -- flow (the matching) ---------------------------------------------------------------
    row_of = np.full(k, -1, dtype=np.int64)  # target j -> trajectory sending flow into it
    matched_row = np.zeros(n, dtype=bool)  # trajectory i already receives flow from the source
    # -- first hop cache: the cheapest free trajectory of every target ----------------------
    # reduced cost of source -> free i -> j is  (0 + 0 - pi_row[i]) + (w[i,j] + pi_row[i] - pi_col[j])
    # = w[i, j] - pi_col[j]: the potential of a free row cancels, so the cheapest free row per
    # target is simply the column minimum of w over free rows and does not change as pi moves.
    w_free = w.copy()  # w with matched rows masked to +inf
    best_free_row = w_free.argmin(axis=0)
    best_free_w = w_free[best_free_row, cols]

    for _ in range(k):  # one augmentation per unit of flow; K units make the flow maximal
        # ---- Dijkstra over the targets, on reduced costs -----------------------------------
        dist = best_free_w - pi_col  # first hop, source -> free trajectory -> target
        via_row = best_free_row.copy()  # the trajectory each target is reached from
        settled = np.zeros(k, dtype=bool)
        dist_row = {}  # matched trajectories reached through their target's reverse edge
        dist_sink, sink_from = np.inf, -1
        while True:
            j = int(np.argmin(np.where(settled, np.inf, dist)))
            dj = dist[j]
            if settled[j] or dj >= dist_sink:  # nothing left that could shorten the path to sink
                break
            settled[j] = True
            r = row_of[j]
            if r < 0:  # free target: edge j -> sink, reduced cost 0 + pi_col[j] - pi_sink
                d = dj + pi_col[j] - pi_sink
                if d < dist_sink:
                    dist_sink, sink_from = d, j
                continue
            # matched target: the only way on is back along its used edge to trajectory r ...
            dr = dj + (-w[r, j] + pi_col[j] - pi_row[r])
            dist_row[r] = dr
            # ... and from r forward to every other target (numpy relaxation over all targets)
            cand = dr + w[r] + pi_row[r] - pi_col
            better = (cand < dist) & ~settled
            dist[better] = cand[better]
            via_row[better] = r
        if not np.isfinite(dist_sink):
            raise _infeasible(f"only {int((row_of >= 0).sum())} of {k} targets can be matched")

        # ---- update potentials: pi += min(dist, dist_sink) ---------------------------------
        pi_col += np.minimum(dist, dist_sink)
        free = ~matched_row
        pi_row[free] += np.minimum(-pi_row[free], dist_sink)  # free row distance = 0 - pi_row
        reached = np.zeros(n, dtype=bool)
        for r, dr in dist_row.items():
            pi_row[r] += min(dr, dist_sink)
            reached[r] = True
        pi_row[matched_row & ~reached] += dist_sink
        pi_sink += dist_sink

        # ---- augment one unit along the path, walking back from the sink -------------------
        j = sink_from
        while True:
            r = int(via_row[j])
            previous_target = int(np.flatnonzero(row_of == r)[0]) if matched_row[r] else -1
            row_of[j] = r
            if previous_target < 0:  # r was free: the path started source -> r
                matched_row[r] = True
                w_free[r] = np.inf
                stale = best_free_row == r  # targets whose cheapest free trajectory was r
                if stale.any():
                    best_free_row[stale] = w_free[:, stale].argmin(axis=0)
                    best_free_w[stale] = w_free[best_free_row[stale], cols[stale]]
                break
            j = previous_target  # r moves from previous_target to j; previous_target needs a new row
    return row_of
