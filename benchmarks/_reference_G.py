"""Independent reference for G = dtau/dGamma: closed-form bond Hessians in numpy, scipy solves.

Nothing of the package's linear-response path is used (no ``hessian``, ``linsolve`` or
``response`` code, no autodiff): only the state's arrays, its minimum-image branch vectors
(recomputed here in numpy with the reduced cell) and the package's *convention* for the
mechanically active set (``response.active_particles``: non-rattlers by the iterative
(d + 1)-contact rule, plus every particle held by a spring).

Per bond b = (i, j) with branch vector dr = r_i - r_j, r = |dr|, n = dr / r:

    Hertz  V = (2/5)(1 - r/s)^(5/2):  V' = -(1/s)(1 - r/s)^(3/2),  V'' = (3/(2 s^2))(1 - r/s)^(1/2)
    spring V = (1/2) e (1 - r/l)^2:   V' = -(e/l)(1 - r/l),          V'' = e / l^2
    K_b = V'' n n^T + (V'/r)(I - n n^T)

Simple shear of the current cell by Gamma moves dr -> dr + Gamma dr_z e_x (x = axis 0,
z = last axis), so

    Born = sum_b dr_z^2 K_b[x, x],   Xi_i = sum_b (+-) K_b[:, x] dr_z   (+ for i, - for j),
    H = sum_b B_b^T K_b B_b,         G = (Born - Xi^T H^+ Xi) / V.

Convention (= the package's): bonds touching an inactive particle carry no stiffness, the
inactive degrees of freedom are removed, and the d translations of the active set are
removed. Two solves:

* ``sparse``: scipy ``splu`` of H restricted to the active degrees of freedom with one
  active particle pinned (removes the translations; sum_i Xi_i = 0, so G is unchanged);
* ``pinv`` (small N): numpy ``eigh`` of the dense restricted H, pseudo-inverse with the d
  smallest |eigenvalues| (the translations) dropped; also returns the condition number on
  the non-zero-mode subspace.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla


def _branch(R, cell, i, j):
    """Minimum-image r_i - r_j by rounding in a Gauss-reduced basis (numpy)."""
    c = np.array(cell, float)
    d = c.shape[0]
    for _ in range(4):  # pairwise Gauss reduction (an integer change of basis)
        for a in range(d):
            for b in range(d):
                if a != b:
                    c[:, b] -= np.round(c[:, b] @ c[:, a] / (c[:, a] @ c[:, a])) * c[:, a]
    s = (R[i] - R[j]) @ np.linalg.inv(c).T
    return (s - np.round(s)) @ c.T


def bonds(state, pairs_idx, pairs_valid, active):
    """(i, j, dr, K) of every stiff bond between active particles (numpy arrays)."""
    R = np.asarray(state.positions)
    D = np.asarray(state.diameters)
    cell = np.asarray(state.cell)
    d = R.shape[1]
    idx = np.asarray(pairs_idx)[np.asarray(pairs_valid)]
    i, j = idx[:, 0], idx[:, 1]
    dr = _branch(R, cell, i, j)
    r = np.linalg.norm(dr, axis=1)
    s = 0.5 * (D[i] + D[j])
    on = (r < s) & active[i] & active[j]
    i, j, dr, r, s = i[on], j[on], dr[on], r[on], s[on]
    x = 1.0 - r / s
    v1 = -(1.0 / s) * x**1.5
    v2 = 1.5 / s**2 * np.sqrt(x)
    I_, J_, DR, V1, V2, RR = [i], [j], [dr], [v1], [v2], [r]
    sp = np.asarray(state.springs)
    if sp.shape[0]:
        e = float(state.kappa_m) * np.asarray(state.spring_weights)
        lr = np.asarray(state.rest_lengths)
        keep = (e > 0) & active[sp[:, 0]] & active[sp[:, 1]]
        si, sj, e, lr = sp[keep, 0], sp[keep, 1], e[keep], lr[keep]
        sdr = _branch(R, cell, si, sj)
        sr = np.linalg.norm(sdr, axis=1)
        I_.append(si), J_.append(sj), DR.append(sdr), RR.append(sr)
        V1.append(-(e / lr) * (1.0 - sr / lr)), V2.append(e / lr**2)
    i, j, dr, r = (np.concatenate(a) for a in (I_, J_, DR, RR))
    v1, v2 = np.concatenate(V1), np.concatenate(V2)
    n = dr / r[:, None]
    nn = n[:, :, None] * n[:, None, :]
    K = v2[:, None, None] * nn + (v1 / r)[:, None, None] * (np.eye(d)[None] - nn)
    return i, j, dr, K


def assemble(state, pairs_idx, pairs_valid, active):
    """(H sparse CSR (Nd x Nd), Xi (Nd,), Born, V)."""
    n, d = np.asarray(state.positions).shape
    i, j, dr, K = bonds(state, pairs_idx, pairs_valid, active)
    rows, cols, vals = [], [], []
    for a in range(d):
        for b in range(d):
            k = K[:, a, b]
            for p, q, sgn in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
                rows.append(p * d + a), cols.append(q * d + b), vals.append(sgn * k)
    H = sps.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n * d, n * d))
    dz = dr[:, d - 1]
    born = float(np.sum(dz**2 * K[:, 0, 0]))
    col = K[:, :, 0] * dz[:, None]  # (B, d)
    xi = np.zeros((n, d))
    np.add.at(xi, i, col)
    np.add.at(xi, j, -col)
    V = abs(float(np.linalg.det(np.asarray(state.cell))))
    return H, xi.reshape(-1), born, V


def _active_dofs(active, d):
    return np.repeat(np.asarray(active, bool), d)


def G_sparse(state, pairs_idx, pairs_valid, active):
    """(G, relative residual of the pinned solve) by scipy splu."""
    d = np.asarray(state.positions).shape[1]
    active = np.asarray(active, bool)
    H, xi, born, V = assemble(state, pairs_idx, pairs_valid, active)
    dofs = np.nonzero(_active_dofs(active, d))[0]
    pin = int(np.nonzero(active)[0][0])
    keep = dofs[(dofs // d) != pin]
    Hk = H[keep][:, keep].tocsc()
    b = xi[keep]
    u = spla.splu(Hk).solve(b)
    res = float(np.linalg.norm(Hk @ u - b) / np.linalg.norm(b))
    return (born - float(b @ u)) / V, res


def G_pinv(state, pairs_idx, pairs_valid, active):
    """(G, condition number on the non-zero-mode subspace) by a dense eigen-decomposition."""
    d = np.asarray(state.positions).shape[1]
    active = np.asarray(active, bool)
    H, xi, born, V = assemble(state, pairs_idx, pairs_valid, active)
    m = _active_dofs(active, d)
    Ha = H[m][:, m].toarray()
    w, Q = np.linalg.eigh(Ha)
    order = np.argsort(np.abs(w))
    nz = order[d:]  # drop the d translations
    c = Q[:, nz].T @ xi[m]
    G = (born - float(np.sum(c**2 / w[nz]))) / V
    cond = float(np.max(np.abs(w[nz])) / np.min(np.abs(w[nz])))
    return G, cond
