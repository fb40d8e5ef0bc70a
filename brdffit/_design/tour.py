"""Visiting order: a short tour over the arm positions (an open travelling-salesman path).

The arms move at once at ``arm_speed_deg_s``, so a move costs max(∠light, ∠detector)/speed
plus the settle time (the simulator's budget, :func:`brdffit._simulate.instrument.account`).
That cost is a metric on arm positions; the tour is the nearest-neighbour path from the
position closest to normal incidence, improved by 2-opt segment reversals until none
shortens it (Lin, "Computer solutions of the traveling salesman problem", Bell System
Technical Journal 44, 1965; Johnson & McGeoch 1997 measure 2-opt within ~5 % of optimal on
random Euclidean instances).
"""

import numpy as np

from .candidates import angle_deg

MAX_2OPT_PASSES = 50


def move_times(L: np.ndarray, D: np.ndarray, speed_deg_s: float, settle_s: float) -> np.ndarray:
    """(K, K) seconds to move between every two positions (0 on the diagonal)."""
    a = np.maximum(angle_deg(L[:, None, :], L[None, :, :]), angle_deg(D[:, None, :], D[None, :, :]))
    return a / speed_deg_s + np.where(a > 1e-9, settle_s, 0.0)


def path_time(T: np.ndarray, order: np.ndarray) -> float:
    return float(np.sum(T[order[:-1], order[1:]])) if len(order) > 1 else 0.0


def tour(
    L: np.ndarray,
    D: np.ndarray,
    speed_deg_s: float,
    settle_s: float,
    start: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """A visiting order (K,) of the positions (L[k], D[k]) with a short total move time.

    ``start``: the arms' current position (the tour then begins nearest to it)."""
    K = len(L)
    if K <= 2:
        return np.arange(K)
    T = move_times(L, D, speed_deg_s, settle_s)
    if start is None:
        first = int(np.argmax(L[:, 2] + D[:, 2]))
    else:
        first = int(np.argmin(np.maximum(angle_deg(L, start[0]), angle_deg(D, start[1]))))
    order = [first]
    left = np.ones(K, bool)
    left[first] = False
    for _ in range(K - 1):
        d = np.where(left, T[order[-1]], np.inf)
        nxt = int(np.argmin(d))
        order.append(nxt)
        left[nxt] = False
    o = np.array(order)
    for _ in range(MAX_2OPT_PASSES):
        improved = False
        for i in range(K - 2):
            a, b = o[i], o[i + 1]
            c = o[i + 2 :]  # reverse o[i+1..j] for j ≥ i+2: edges (a,b),(c,d) → (a,c),(b,d)
            d = np.append(o[i + 3 :], -1)
            old = T[a, b] + np.where(d >= 0, T[c, np.maximum(d, 0)], 0.0)
            new = T[a, c] + np.where(d >= 0, T[b, np.maximum(d, 0)], 0.0)
            gain = old - new
            j = int(np.argmax(gain))
            if gain[j] > 1e-9:
                o[i + 1 : i + 3 + j] = o[i + 1 : i + 3 + j][::-1]
                improved = True
        if not improved:
            break
    return o
