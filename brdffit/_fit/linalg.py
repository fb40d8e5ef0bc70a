"""Small symmetric positive definite solves written out elementwise (Cholesky, unrolled).

The start grid's linear systems are tiny (2×2 amplitude problems) and come in large batches
(grid points × active sets × the items of a batch). LAPACK's ``potrf``/``getrf`` custom calls
run once per matrix with a fixed cost of microseconds each; written out as elementwise
operations over the batch axes, XLA fuses the whole solve into a few loops. The LM solver
solves its damped P×P system here too, once per trial step, and its termination test the
undamped one (NaN when JᵀJ is not positive definite, which simply does not stop the solve).
Timings: benchmarks/README.md, "Fit engine measurements".
"""

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

UNROLL_MAX = 8  # larger systems use jnp.linalg (the unrolled code grows as n³)


def spd_solve(a: Array, b: Array) -> Array:
    """x with a x = b for symmetric positive definite ``a`` (..., n, n), ``b`` (..., n).

    Cholesky a = L Lᵀ (Golub & Van Loan, *Matrix Computations*, Alg. 4.2.1), then forward
    and back substitution, every entry an elementwise expression over the batch axes. A
    matrix that is not positive definite gives NaN (the callers test ``isfinite``).
    """
    n = a.shape[-1]
    if n > UNROLL_MAX:
        return jnp.linalg.solve(a, b[..., None])[..., 0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[..., j, j] - sum((L[j][k] * L[j][k] for k in range(j)), jnp.zeros_like(a[..., 0, 0]))
        d = jnp.sqrt(s)
        L[j][j] = d
        for i in range(j + 1, n):
            t = a[..., i, j] - sum((L[i][k] * L[j][k] for k in range(j)),
                                   jnp.zeros_like(a[..., 0, 0]))
            L[i][j] = t / d
    z = []
    for i in range(n):
        t = b[..., i] - sum((L[i][k] * z[k] for k in range(i)), jnp.zeros_like(b[..., 0]))
        z.append(t / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        t = z[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(b[..., 0]))
        x[i] = t / L[i][i]
    return jnp.stack(x, axis=-1)


def block_arrow_solve(amp: np.ndarray, shared: np.ndarray, a: Array, b: Array) -> Array:
    """x with a x = b for a symmetric positive definite block-arrow ``a`` (P, P).

    ``amp`` (C, A): the rows of each channel's amplitudes (A per channel), ``shared`` (S,):
    the rows every channel couples to. The entries between two channels' amplitudes must
    be zero (as in the JᵀJ of a fit with per-channel amplitudes and shared shape
    parameters, :func:`.normal._slot_scatter`). With the diagonal blocks A_c, the coupling
    blocks B_c (A × S) and the shared block D, eliminating the amplitudes gives the Schur
    complement system (Golub & Van Loan, *Matrix Computations*, §4.5 block elimination)
        (D − Σ_c B_cᵀ A_c⁻¹ B_c) x_s = b_s − Σ_c B_cᵀ A_c⁻¹ b_c,   x_c = A_c⁻¹ (b_c − B_c x_s),
    every solve small and batched over the channels (:func:`spd_solve`): C·(A³ + A²S) + S³
    operations instead of P³ for the dense system. NaN where a block is not positive
    definite, as :func:`spd_solve`.
    """
    c, n_a = amp.shape
    Ac = a[amp[:, :, None], amp[:, None, :]]  # (C, A, A)
    if shared.size == 0:  # block diagonal: the channels' systems are independent
        xc = spd_solve(Ac, b[amp])
        return jnp.zeros_like(b).at[amp.reshape(-1)].set(xc.reshape(-1))
    Bc = a[amp[:, :, None], shared[None, None, :]]  # (C, A, S)
    D = a[shared[:, None], shared[None, :]]  # (S, S)
    bc, bs = b[amp], b[shared]  # (C, A), (S,)
    # A_c⁻¹ [B_c | b_c]: one solve per right-hand side, batched over (C, S + 1)
    rhs = jnp.concatenate([jnp.swapaxes(Bc, 1, 2), bc[:, None, :]], axis=1)  # (C, S+1, A)
    Ab = jnp.broadcast_to(Ac[:, None], (c, rhs.shape[1], n_a, n_a))
    X = spd_solve(Ab, rhs)  # (C, S+1, A)
    XB, Xb = X[:, :-1, :], X[:, -1, :]  # (C, S, A): rows (A_c⁻¹B_c)ᵀ; (C, A)
    schur = D - jnp.einsum("cas,cta->st", Bc, XB)
    xs = spd_solve(schur, bs - jnp.einsum("cas,ca->s", Bc, Xb))
    xc = Xb - jnp.einsum("csa,s->ca", XB, xs)
    return jnp.zeros_like(b).at[amp.reshape(-1)].set(xc.reshape(-1)).at[shared].set(xs)
