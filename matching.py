"""The bipartite matcher of IBC's bidirectional curriculum (paper Eq. (hgg)).

Every curriculum update assigns each of the K target pairs (s0*, s_g*) of T* a *distinct* past
trajectory tau^i from the pool of N >= K trajectories, so that the summed cost w of
Eq. (hgg_cost) is minimal.  "Distinct" is the diversity constraint of Eq. (with_constraint): at
most one state of each trajectory may enter the curriculum.

The paper (Section 4.2, citing Ahuja et al. 1993) solves this with Minimum Cost Maximum Flow on

    source --(cap 1, cost 0)--> trajectory i --(cap 1, cost w[i, j])--> target j --(cap 1, cost 0)--> sink

A maximum flow has value K (every target gets one trajectory); the cheapest such flow is the
optimal matching.  Two interchangeable solvers are offered:

``method="mcmf"``  the textbook successive-shortest-path min-cost flow on exactly that graph, to
                   be read next to the paper: exact float costs, node potentials so that every
                   shortest-path search is a Dijkstra search on non-negative reduced costs.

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
    """Successive shortest paths with potentials on source -> targets -> trajectories -> sink.

    Targets enter the flow one at a time.  Each round grows a shortest-path tree (Dijkstra) from
    the new target through the residual graph -- forward along an unused edge target -> free or
    matched trajectory, back from a matched trajectory to its target -- until it reaches a free
    trajectory, then flips the path: one more unit of flow, every earlier target still matched.
    Dijkstra needs non-negative edge costs, so it runs on reduced costs w[i, j] - u[j] - v[i]
    with potentials u (targets) and v (trajectories); shifting the potentials by each settled
    distance keeps every reduced cost >= 0.  After K rounds the flow is maximal and, by the
    successive-shortest-path theorem, of minimum cost.  Column 0 below is a virtual trajectory
    that holds the target being inserted; targets are 1..K and trajectories 1..N."""
    n, k = w.shape
    cost = np.full((k + 1, n + 1), np.inf)
    cost[1:, 1:] = w.T
    u, v = np.zeros(k + 1), np.zeros(n + 1)  # potentials
    target_of = np.zeros(n + 1, dtype=np.int64)  # target matched to each trajectory (0: free)
    came_from = np.zeros(n + 1, dtype=np.int64)  # previous trajectory on the shortest path
    for target in range(1, k + 1):
        target_of[0], here = target, 0
        dist = np.full(n + 1, np.inf)  # reduced distance of every trajectory from the new target
        settled = np.zeros(n + 1, dtype=bool)
        while True:  # Dijkstra, one settled trajectory per pass
            settled[here] = True
            j = target_of[here]  # the path continues from the target matched to `here`
            through_j = cost[j] - u[j] - v
            better = ~settled & (through_j < dist)
            dist[better], came_from[better] = through_j[better], here
            nearest = int(np.argmin(np.where(settled, np.inf, dist)))
            delta = dist[nearest]
            if not np.isfinite(delta):
                raise _infeasible(f"only {target - 1} of {k} targets can be matched")
            u[target_of[settled]] += delta  # shift the potentials: reduced costs stay >= 0
            v[settled] -= delta
            dist[~settled] -= delta
            here = nearest
            if target_of[here] == 0:  # a free trajectory: the path ends at the sink
                break
        while here:  # augment: every trajectory on the path takes its predecessor's target
            previous = came_from[here]
            target_of[here] = target_of[previous]
            here = previous
    rows = np.empty(k, dtype=np.int64)
    matched = np.flatnonzero(target_of[1:]) + 1
    rows[target_of[matched] - 1] = matched - 1
    return rows
