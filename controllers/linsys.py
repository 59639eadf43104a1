"""The sampled forms of x' = F x + inputs, on scipy's matrix exponential and discretisations.

Used by the ESO (its observer matrices) and by ``pneuseal_mj.linearize`` (the ZOH plant).
Three ways to turn the continuous observer into one map per sample, all of the form

    x(k) = Phi x(k-1) + Gamma_u u(k-1) + Gamma_y0 y(k-1) + Gamma_y1 y(k),

``u`` being the command held over [t_{k-1}, t_k) and ``y`` the measured output:

* ``"foh"``: exact integration with ``u`` held and ``y`` interpolated linearly from y(k-1) to
  y(k) (first-order hold on the measurement; Gamma_y1 != 0, the newest sample is used);
* ``"zoh"``: exact integration with both ``u`` and ``y(k-1)`` held (Gamma_y1 = 0);
* ``"euler"``: ``substeps`` forward-Euler steps of dt / substeps (each
  ``cont2discrete(..., method="euler")``), fed the held u(k-1) and y(k-1) (Gamma_y1 = 0): what
  a simple embedded observer integrated at the physics rate does.

The exact ones ("foh", "zoh") exponentiate the augmented matrix with ``scipy.linalg.expm``
after balancing it (``scipy.linalg.matrix_balance``, powers of two: exact); ``hold_ramp`` does
that. ``cont2discrete``'s "zoh" and "foh" exponentiate it unbalanced: on the observer matrices
(gains up to 1e10 against eigenvalues of -400 s^-1) its "foh" loses about 1e-11 relative
against ~1e-15 balanced, and its "zoh" overflows at b0 = 1e300 where the balanced one does
not. Its "foh" also ramps every input, while here ``u`` is held.

scipy is imported by the functions, not by the module: ``import controllers`` (so the default
``pneuseal simulate``, whose TDE needs none of this) does not load it.
"""

import functools

import numpy as np

OBSERVER_DISCRETISATIONS = ("foh", "zoh", "euler")


def _finite(M):
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if not np.isfinite(M).all():
        raise ValueError("discretisation of a non-finite matrix (observer gains overflow?)")
    return M


def discretise(F, B, dt, method="zoh"):
    """(Phi, Gamma) of x' = F x + B u with u held over one period dt [s].

    x(k) = Phi x(k-1) + Gamma u(k-1).

    ``method`` "zoh" integrates exactly (``hold_ramp`` without ramped inputs: the same
    exponential as ``cont2discrete``'s "zoh", balanced first); "euler" is one forward-Euler
    step, (I + dt F, dt B), by ``scipy.signal.cont2discrete``.
    """
    F = _finite(F)
    n = F.shape[0]
    B = _finite(np.asarray(B, float).reshape(n, -1))
    if method == "zoh":
        Phi, Gamma, _, _ = hold_ramp(F, B, np.zeros((n, 0)), dt)
        return Phi, Gamma
    from scipy.signal import cont2discrete

    Phi, Gamma, _, _, _ = cont2discrete(
        (F, B, np.eye(n), np.zeros((n, B.shape[1]))), dt, method=method
    )
    return Phi, Gamma


@functools.cache
def _blas():
    """threadpoolctl's controller of the BLAS libraries loaded, made on first use (after
    scipy.linalg, so that it sees scipy's OpenBLAS)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _one_blas_thread():
    """A context in which scipy's BLAS and LAPACK run on the calling thread alone. On these
    small matrices (a few dozen rows at most) OpenBLAS's worker threads cost many times the
    arithmetic: ``expm`` of a 10 x 10 matrix took 2.5-8 ms with two threads on a 2-core
    machine and 0.1 ms on one. The previous limits are restored on leaving."""
    return _blas().limit(limits=1, user_api="blas")


def hold_ramp(F, B_hold, G_ramp, dt):
    """Exact discretisation of x' = F x + B_hold u + G_ramp y over one period dt [s].

    ``u`` is held constant; ``y`` ramps linearly from y(k-1) to y(k). Returns
    (Phi, Gamma_u, Gamma_y0, Gamma_y1) with
    x(k) = Phi x(k-1) + Gamma_u u(k-1) + Gamma_y0 y(k-1) + Gamma_y1 y(k).
    """
    from scipy.linalg import expm, matrix_balance

    F = _finite(F)
    n = F.shape[0]
    Bu = _finite(np.asarray(B_hold, float).reshape(n, -1))
    Gy = _finite(np.asarray(G_ramp, float).reshape(n, -1))
    m, p = Bu.shape[1], Gy.shape[1]
    # augmented state (x, u, y, y'): u' = 0, y' = r, r' = 0 with r = (y(k) - y(k-1)) / dt
    N = n + m + 2 * p
    M = np.zeros((N, N))
    M[:n, :n] = F
    M[:n, n : n + m] = Bu
    M[:n, n + m : n + m + p] = Gy
    M[n + m : n + m + p, n + m + p :] = np.eye(p)
    # exp(D^-1 M D) = D^-1 exp(M) D; D holds powers of two, so undoing it is exact. With
    # extreme gains (1e300) scipy casts the unused permutation slots of huge scale factors to
    # int, warning "invalid value in cast"; permute=False never reads them.
    with np.errstate(invalid="ignore"), _one_blas_thread():
        Mb, (d, _) = matrix_balance(M * dt, permute=False, separate=True)
        E = expm(Mb) * d[:, None] / d[None, :]
    Phi = E[:n, :n]
    Gu = E[:n, n : n + m]
    G0 = E[:n, n + m : n + m + p]
    Gr = E[:n, n + m + p :] / dt  # per unit of (y(k) - y(k-1))
    return Phi, Gu, G0 - Gr, Gr


def observer_matrices(F, B_hold, G_meas, dt, scheme="foh", substeps=10):
    """(Phi, Gamma_u, Gamma_y0, Gamma_y1) of x' = F x + B_hold u + G_meas y sampled by ``scheme``.

    ``scheme`` is one of ``OBSERVER_DISCRETISATIONS`` (module docstring); ``substeps`` is used
    by "euler" only. ``u`` and ``y`` are scalars here (one input, one measurement).
    """
    if scheme not in OBSERVER_DISCRETISATIONS:
        raise ValueError(
            f"discretization must be one of {OBSERVER_DISCRETISATIONS}, got {scheme!r}"
        )
    F = _finite(F)
    n = F.shape[0]
    b = np.asarray(B_hold, float).reshape(n)
    g = np.asarray(G_meas, float).reshape(n)
    if scheme == "foh":
        Phi, Gu, G0, G1 = hold_ramp(F, b, g, dt)
        return Phi, Gu[:, 0], G0[:, 0], G1[:, 0]
    if scheme == "zoh":
        Phi, G = discretise(F, np.column_stack((b, g)), dt)
        return Phi, G[:, 0], G[:, 1], np.zeros(n)
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    S, inputs = discretise(F, np.column_stack((b, g)), dt / substeps, method="euler")
    Phi = np.eye(n)
    Gamma = np.zeros((n, 2))
    for _ in range(substeps):  # x_{j+1} = S x_j + h (b u + g y)
        Gamma = S @ Gamma + inputs
        Phi = S @ Phi
    return Phi, Gamma[:, 0], Gamma[:, 1], np.zeros(n)
