"""Small linear-systems toolbox: matrix exponential and the sampled forms of x' = F x + inputs.

Used by the ESO (its observer matrices) and by ``pneuseal_mj.linearize`` (the ZOH plant).
Three ways to turn the continuous observer into one map per sample, all of the form

    x(k) = Phi x(k-1) + Gamma_u u(k-1) + Gamma_y0 y(k-1) + Gamma_y1 y(k),

``u`` being the command held over [t_{k-1}, t_k) and ``y`` the measured output:

* ``"foh"``: exact integration with ``u`` held and ``y`` interpolated linearly from y(k-1) to
  y(k) (first-order hold on the measurement; Gamma_y1 != 0, the newest sample is used);
* ``"zoh"``: exact integration with both ``u`` and ``y(k-1)`` held (Gamma_y1 = 0);
* ``"euler"``: ``substeps`` forward-Euler steps of dt / substeps, fed the held u(k-1) and
  y(k-1) (Gamma_y1 = 0): what a simple embedded observer integrated at the physics rate does.
"""

import math

import numpy as np

OBSERVER_DISCRETISATIONS = ("foh", "zoh", "euler")


def _balance(M):
    """Diagonal D (powers of two) making D^-1 M D better scaled (Parlett-Reinsch)."""
    n = M.shape[0]
    d = np.ones(n)
    M = M.copy()
    for _ in range(100):
        done = True
        for i in range(n):
            c = np.abs(M[:, i]).sum() - abs(M[i, i])
            r = np.abs(M[i, :]).sum() - abs(M[i, i])
            if c == 0.0 or r == 0.0:
                continue
            f = 1.0
            while c < r / 2.0:
                c, r, f = c * 2.0, r / 2.0, f * 2.0
            while c >= r * 2.0:
                c, r, f = c / 2.0, r * 2.0, f / 2.0
            if f != 1.0:
                done = False
                d[i] *= f
                M[:, i] *= f
                M[i, :] /= f
        if done:
            break
    return d


def expm(M):
    """Matrix exponential by balancing, scaling and squaring, and a degree-20 Taylor series.

    The observer matrices are far from normal (gains up to 1e7 against eigenvalues of -30 s^-1);
    balancing first keeps the squaring accurate.
    """
    M = np.asarray(M, dtype=float)
    if not np.isfinite(M).all():
        raise ValueError("matrix exponential of a non-finite matrix (observer gains overflow?)")
    d = _balance(M)
    Mb = M * d[None, :] / d[:, None]
    norm = np.abs(Mb).sum(axis=0).max()
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    X = Mb / 2.0**s
    E = np.eye(len(M))
    term = np.eye(len(M))
    for j in range(1, 21):
        term = term @ X / j
        E = E + term
    for _ in range(s):
        E = E @ E
    return E * d[:, None] / d[None, :]


def zoh_discretise(F, B_hold, G_ramp, dt):
    """Exact discretisation of x' = F x + B_hold u + G_ramp y over one period dt [s].

    ``u`` is held constant; ``y`` ramps linearly from y(k-1) to y(k). Returns
    (Phi, Gamma_u, Gamma_y0, Gamma_y1) with
    x(k) = Phi x(k-1) + Gamma_u u(k-1) + Gamma_y0 y(k-1) + Gamma_y1 y(k).
    ``G_ramp`` may have zero columns (pure ZOH system).
    """
    F = np.atleast_2d(np.asarray(F, float))
    n = F.shape[0]
    Bu = np.asarray(B_hold, float).reshape(n, -1)
    Gy = np.asarray(G_ramp, float).reshape(n, -1)
    m, p = Bu.shape[1], Gy.shape[1]
    # augmented state (x, u, y, y'): u' = 0, y' = r, r' = 0 with r = (y(k) - y(k-1)) / dt
    N = n + m + 2 * p
    M = np.zeros((N, N))
    M[:n, :n] = F
    M[:n, n:n + m] = Bu
    M[:n, n + m:n + m + p] = Gy
    M[n + m:n + m + p, n + m + p:] = np.eye(p)
    E = expm(M * dt)
    Phi = E[:n, :n]
    Gu = E[:n, n:n + m]
    G0 = E[:n, n + m:n + m + p]
    Gr = E[:n, n + m + p:] / dt          # per unit of (y(k) - y(k-1))
    return Phi, Gu, G0 - Gr, Gr


def observer_matrices(F, B_hold, G_meas, dt, scheme="foh", substeps=10):
    """(Phi, Gamma_u, Gamma_y0, Gamma_y1) of x' = F x + B_hold u + G_meas y sampled by ``scheme``.

    ``scheme`` is one of ``OBSERVER_DISCRETISATIONS`` (module docstring); ``substeps`` is used
    by "euler" only. ``u`` and ``y`` are scalars here (one input, one measurement).
    """
    F = np.atleast_2d(np.asarray(F, float))
    n = F.shape[0]
    b = np.asarray(B_hold, float).reshape(n)
    g = np.asarray(G_meas, float).reshape(n)
    if scheme == "foh":
        Phi, Gu, G0, G1 = zoh_discretise(F, b, g, dt)
        return Phi, Gu[:, 0], G0[:, 0], G1[:, 0]
    if scheme == "zoh":
        Phi, G, _, _ = zoh_discretise(F, np.column_stack((b, g)), np.zeros((n, 0)), dt)
        return Phi, G[:, 0], G[:, 1], np.zeros(n)
    if scheme == "euler":
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        h = dt / substeps
        S = np.eye(n) + h * F
        Phi = np.eye(n)
        Gamma = np.zeros((n, 2))
        inputs = h * np.column_stack((b, g))
        for _ in range(substeps):       # x_{j+1} = S x_j + h (b u + g y)
            Gamma = S @ Gamma + inputs
            Phi = S @ Phi
        return Phi, Gamma[:, 0], Gamma[:, 1], np.zeros(n)
    raise ValueError(f"discretization must be one of {OBSERVER_DISCRETISATIONS}, got {scheme!r}")
