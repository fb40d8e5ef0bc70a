"""Greedy selection and Fedorov exchange over a candidate set (docs/physics.md (P61)–(P62)).

The design ξ is a set of K pairs with n_k shots each; its information matrix under prior
draw θ_s is M_s = R + Σ_k n_k x_sk x_skᵀ (:mod:`brdffit._design.fisher`). Criteria, averaged
over the S draws (the Bayesian criteria of Chaloner & Verdinelli 1995, §2.1–2.2):

* ``"d"``: maximise (1/S) Σ_s log det M_s;
* ``"a"`` and targeted: minimise (1/S) Σ_s tr(C_sᵀ M_s⁻¹ C_s) — the sum of the variances of
  the targeted linear combinations (A-optimal: C = diag(1/θ), the relative variances).

Adding x with n shots changes them by (matrix determinant lemma, Sherman–Morrison)

    Δ log det = log(1 + n xᵀM⁻¹x),    Δ tr(CᵀM⁻¹C) = −n xᵀM⁻¹CCᵀM⁻¹x / (1 + n xᵀM⁻¹x),

so one pass over every candidate is two batched matrix products. The greedy start adds the
best candidate K times (the sequential construction of Atkinson, Donev & Tobias 2007,
§11.2); the exchange passes then try, for each design point in turn, the best replacement
among all candidates and keep it if the criterion improves (the modified Fedorov exchange:
Fedorov 1972, §2.5; Cook & Nachtsheim, Technometrics 22, 1980). Candidates closer than the
minimum separation to a chosen pair (in arm travel) are not eligible.
"""

import dataclasses

import numpy as np

EXCHANGE_RTOL = 1e-6  # an exchange must improve the criterion by this relative amount
MAX_PASSES = 4
CRITERIA = ("d", "a", "targeted")


@dataclasses.dataclass
class _State:
    X: np.ndarray  # (S, N, P) scaled rows
    W: np.ndarray | None  # (S, P, P) C Cᵀ for the trace criteria; None for D
    R: np.ndarray  # (P, P)
    L: np.ndarray  # (N, 3) light arm of each candidate
    Dd: np.ndarray  # (N, 3) detector arm
    cos_sep: float


def criterion_value(M: np.ndarray, W: np.ndarray | None) -> float:
    """Larger is better: mean log det M (D) or −mean tr(W M⁻¹) (A, targeted)."""
    if W is None:
        sign, logdet = np.linalg.slogdet(M)
        return float(np.mean(np.where(sign > 0, logdet, -np.inf)))
    return -float(np.mean(np.einsum("spq,sqp->s", W, np.linalg.inv(M))))


def gains(st: _State, M: np.ndarray, n: float | np.ndarray = 1.0) -> np.ndarray:
    """(N,) improvement of the criterion from adding each candidate with n shots."""
    Minv = np.linalg.inv(M)
    A = st.X @ Minv  # batched BLAS products: einsum here is ~10× slower
    q = np.sum(A * st.X, axis=-1)
    if st.W is None:
        g = np.mean(np.log1p(np.maximum(n * q, -1.0 + 1e-300)), axis=0)
        return np.where(np.isfinite(g), g, -np.inf)
    B = A @ st.W
    g = np.mean(n * np.sum(B * A, axis=-1) / (1.0 + n * q), axis=0)
    return np.where(np.isfinite(g), g, -np.inf)


def _closeness(st: _State, i: int) -> np.ndarray:
    """(N,) min of the cosines between candidate i's arms and every candidate's."""
    return np.minimum(st.L @ st.L[i], st.Dd @ st.Dd[i])


def _top_two(close: np.ndarray):
    """(largest, its row, second largest) closeness per candidate column."""
    if len(close) < 2:
        return close[0], np.zeros(close.shape[1], int), np.full(close.shape[1], -np.inf)
    row = np.argmax(close, axis=0)
    second = np.partition(close, len(close) - 2, axis=0)[-2]
    return close[row, np.arange(close.shape[1])], row, second


def _add(M, st, i, n):
    return M + n * np.einsum("sp,sq->spq", st.X[:, i], st.X[:, i])


def select(X, R, L, Dd, K, *, W=None, shots=None, min_sep_deg=1.0, exchange=True, fixed_M=None):
    """Greedy + exchange: (indices (K,), information (S, P, P), passes, swaps).

    ``shots`` (K,) are the shots of the k-th chosen pair (default one each); ``fixed_M``
    (S, P, P) is information already held (added to R)."""
    S, N, P = X.shape
    X = np.where(np.isfinite(X), X, 0.0)
    st = _State(X=X, W=W, R=R, L=L, Dd=Dd, cos_sep=float(np.cos(np.deg2rad(min_sep_deg))))
    shots = np.ones(K) if shots is None else np.asarray(shots, dtype=float)
    base = np.broadcast_to(R, (S, P, P)) + (0.0 if fixed_M is None else fixed_M)
    M = np.array(base, dtype=float)
    close = np.full((K, N), -np.inf)  # per chosen slot: its closeness to every candidate
    chosen = np.full(K, -1)
    for k in range(min(K, N)):
        g = gains(st, M, shots[k])
        g[np.max(close[:k], axis=0) > st.cos_sep if k else np.zeros(N, bool)] = -np.inf
        i = int(np.argmax(g))
        if not np.isfinite(g[i]):
            raise ValueError(
                f"design: only {k} candidates are at least {min_sep_deg}° apart; "
                "lower min_sep_deg or use more candidates"
            )
        chosen[k] = i
        close[k] = _closeness(st, i)
        M = _add(M, st, i, shots[k])
    passes = swaps = 0
    top = _top_two(close)
    while exchange and passes < MAX_PASSES:
        passes += 1
        improved = False
        current = criterion_value(M, W)
        for k in range(K):
            i = chosen[k]
            M_minus = _add(M, st, i, -shots[k])
            g = gains(st, M_minus, shots[k])
            # the closest other chosen pair: the top closeness, or the second where k is top
            others = np.where(top[1] == k, top[2], top[0]) if K > 1 else np.full(N, -np.inf)
            g[others > st.cos_sep] = -np.inf
            j = int(np.argmax(g))
            if j == i or not np.isfinite(g[j]):
                continue
            M_new = _add(M_minus, st, j, shots[k])
            new = criterion_value(M_new, W)
            if new > current + EXCHANGE_RTOL * max(abs(current), 1.0):
                chosen[k], close[k], M, current = j, _closeness(st, j), M_new, new
                top = _top_two(close)
                swaps += 1
                improved = True
        if not improved:
            break
    return chosen, M - base + (0.0 if fixed_M is None else fixed_M), passes, swaps


def select_budget(
    X,
    R,
    L,
    Dd,
    cost_new,
    cost_repeat,
    exposures,
    *,
    seconds,
    shots,
    W=None,
    min_sep_deg=1.0,
    speed_deg_s=10.0,
    fixed_M=None,
    max_repeats=32,
):
    """Cost-aware greedy: add a new pair or one more shot at a chosen pair, whichever gains
    most per second, until the time or shot budget is spent (repeats: the exposure as a
    design variable). Returns (indices, shots per index, information).

    ``cost_new`` (N,): settle + readout + exposure seconds of a new position (the move is
    added from the nearest chosen pair); ``cost_repeat`` (N,): readout + exposure;
    ``exposures`` (N,): shutter actuations per shot (the HDR brackets)."""
    S, N, P = X.shape
    X = np.where(np.isfinite(X), X, 0.0)
    st = _State(X=X, W=W, R=R, L=L, Dd=Dd, cos_sep=float(np.cos(np.deg2rad(min_sep_deg))))
    base = np.broadcast_to(R, (S, P, P)) + (0.0 if fixed_M is None else fixed_M)
    M = np.array(base, dtype=float)
    nearest = np.full(N, 1.0 - 1e-12)  # largest closeness to a chosen pair (cos of the travel)
    blocked = np.zeros(N, bool)
    chosen: list[int] = []
    n_shots: dict[int, int] = {}
    t_left, s_left = float(seconds), float(shots)
    while True:
        g = gains(st, M, 1.0)
        move = (
            np.rad2deg(np.arccos(np.clip(nearest, -1.0, 1.0))) / speed_deg_s
            if chosen
            else np.zeros(N)
        )
        c_new = cost_new + move
        score = np.where(blocked, -np.inf, g / c_new)
        ok_new = (c_new <= t_left) & (exposures <= s_left) & ~blocked
        score[~ok_new] = -np.inf
        rep = np.array([i for i in chosen if n_shots[i] < max_repeats], dtype=int)
        best_rep, rep_score = -1, -np.inf
        if len(rep):
            r_ok = (cost_repeat[rep] <= t_left) & (exposures[rep] <= s_left)
            rs = np.where(r_ok, g[rep] / cost_repeat[rep], -np.inf)
            if np.isfinite(rs).any():
                best_rep, rep_score = int(rep[np.argmax(rs)]), float(np.max(rs))
        j = int(np.argmax(score))
        if not np.isfinite(score[j]) and best_rep < 0:
            break
        if best_rep >= 0 and rep_score >= score[j]:
            i = best_rep
            n_shots[i] += 1
            t_left -= cost_repeat[i]
        else:
            i = j
            chosen.append(i)
            n_shots[i] = 1
            t_left -= c_new[i]
            c = _closeness(st, i)
            nearest = np.maximum(nearest if len(chosen) > 1 else c, c)
            blocked |= c > st.cos_sep
        s_left -= exposures[i]
        M = _add(M, st, i, 1.0)
    idx = np.array(chosen, dtype=int)
    return (
        idx,
        np.array([n_shots[i] for i in chosen], dtype=int),
        M - base + (0.0 if fixed_M is None else fixed_M),
    )
