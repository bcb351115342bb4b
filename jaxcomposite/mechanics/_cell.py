"""Periodic cells and affine deformations (SPEC §2).

``cell`` is a (d, d) matrix whose columns are the lattice vectors: r = cell @ s with
fractional s in [0, 1)^d. Deformation gradients F act on the left: cell -> F cell,
r -> F r (positions move affinely with the cell).

* simple shear by Gamma in the x-(last axis) plane: F = I + Gamma e_x e_last^T;
* pure shear with axial strain eps: F = diag((1-eps)^(-1/(d-1)), ..., (1-eps)),
  compression along the last axis (volume preserving);
* isotropic rescaling to a packing fraction phi.

Strongly sheared cells are kept usable by :func:`reduce_cell`, a lattice reduction that
replaces the basis by an equivalent, more orthogonal one (the Lees-Edwards remap of an
accumulated tilt Gamma -> Gamma - round(Gamma)); the lattice, hence the periodic system, is
unchanged, and minimum images stay exact (see :func:`min_height`).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ._state import State

Array = jnp.ndarray


def volume(cell: Array) -> Array:
    """Cell volume |det cell| (area in 2D)."""
    return jnp.abs(jnp.linalg.det(cell))


def heights(cell: Array) -> Array:
    """Distances between opposite faces, h_k = V / |face_k|, shape (d,).

    h_k = 1 / |row k of cell^{-1}|. A vector shorter than min(h)/2 is its own minimum
    image under rounding in fractional coordinates.
    """
    inv = jnp.linalg.inv(cell)
    return 1.0 / jnp.linalg.norm(inv, axis=1)


def min_height(cell: Array) -> Array:
    """Smallest cell height h_min = min_k h_k (length units, scalar; see :func:`heights`).

    Minimum images found by rounding fractional coordinates are exact for vectors shorter
    than h_min / 2.

    Examples:
      >>> import jax.numpy as jnp
      >>> float(min_height(jnp.array([[4.0, 0.0], [0.0, 2.0]])))
      2.0
    """
    return jnp.min(heights(cell))


def simple_shear(gamma, dim: int) -> Array:
    """F = I + gamma e_x e_last^T, shape (dim, dim)."""
    if isinstance(gamma, (int, float, np.integer, np.floating)):  # a number: no device ops
        F = np.eye(dim)
        F[0, dim - 1] = float(gamma)
        return jnp.asarray(F)
    g = jnp.asarray(gamma, jnp.float64)
    return jnp.eye(dim, dtype=jnp.float64).at[0, dim - 1].add(g)


def pure_shear(eps, dim: int) -> Array:
    """F = diag((1-eps)^(-1/(dim-1)), ..., (1-eps)): compress the last axis, det F = 1."""
    e = jnp.asarray(eps, jnp.float64)
    lam = 1.0 - e
    other = lam ** (-1.0 / (dim - 1))
    diag = jnp.concatenate([jnp.full((dim - 1,), other), lam[None]])
    return jnp.diag(diag)


def deform(state: State, F: Array) -> State:
    """Affine deformation: cell -> F cell, positions -> F r. Springs' rest lengths unchanged."""
    return state._replace(positions=state.positions @ F.T, cell=F @ state.cell)


def shear(state: State, dgamma) -> State:
    """Affine simple-shear step by ``dgamma`` (either sign) of the current cell."""
    return deform(state, simple_shear(dgamma, state.positions.shape[-1]))


def packing_fraction(diameters: Array, cell: Array) -> Array:
    """phi = sum(pi D^2/4)/V (2D) or sum(pi D^3/6)/V (3D)."""
    d = cell.shape[-1]
    vol = jnp.sum(jnp.pi * diameters**2 / 4.0) if d == 2 else jnp.sum(jnp.pi * diameters**3 / 6.0)
    return vol / volume(cell)


def rescale_to_phi(state: State, phi) -> State:
    """Isotropic affine rescaling of cell and positions to packing fraction ``phi``.

    Spring rest lengths are left unchanged (the matrix is strained by the rescaling).
    """
    d = state.positions.shape[-1]
    phi0 = packing_fraction(state.diameters, state.cell)
    lam = (phi0 / phi) ** (1.0 / d)
    return deform(state, lam * jnp.eye(d, dtype=jnp.float64))


def reduce_cell(cell: Array, sweeps: int = 4) -> Array:
    """Equivalent, more orthogonal basis of the same lattice (pairwise Gauss reduction).

    Each pass replaces column j by c_j - round(<c_j, c_i>/<c_i, c_i>) c_i for i != j, an
    integer unimodular change of basis, so the lattice is unchanged. For a simple-shear
    tilt this is the Lees-Edwards remap Gamma -> Gamma - round(Gamma * L_last / L_x) L_x /
    L_last. Jittable; a fixed number of passes.

    Returns ``cell @ U`` with U the accumulated integer matrix (:func:`reduction_matrix`,
    found with the gradient stopped: its entries are piecewise constant in ``cell``), so
    derivatives with respect to ``cell`` are those of one matmul. Every displacement
    function reduces its cell, so the ``sweeps d (d - 1)`` unrolled updates are traced
    under vmap and up to third-order autodiff (keep ``sweeps`` small).
    """
    return cell @ reduction_matrix(jax.lax.stop_gradient(cell), sweeps)


@partial(jax.jit, static_argnames="sweeps")
def reduction_matrix(cell: Array, sweeps: int = 4) -> Array:
    """The integer (unimodular) U of :func:`reduce_cell`, as floats: one ``fori_loop``
    over the ``sweeps d (d - 1)`` column updates c_j -= k c_i, U_j -= k U_i. Jitted, so
    the many displacement functions of one program share one trace."""
    d = cell.shape[-1]
    ij = np.asarray([(i, j) for i in range(d) for j in range(d) if i != j])
    I_, J_ = jnp.asarray(ij[:, 0]), jnp.asarray(ij[:, 1])

    def body(t, cu):
        c, u = cu
        i, j = I_[t % len(ij)], J_[t % len(ij)]
        ci, cj = c[:, i], c[:, j]
        k = jnp.round(jnp.dot(cj, ci) / jnp.dot(ci, ci))
        return c.at[:, j].set(cj - k * ci), u.at[:, j].set(u[:, j] - k * u[:, i])

    u0 = jnp.eye(d, dtype=cell.dtype)
    return jax.lax.fori_loop(0, sweeps * len(ij), body, (cell, u0))[1]


def reduce_state_cell(state: State) -> State:
    """``state`` with its cell replaced by :func:`reduce_cell` (same periodic system)."""
    return state._replace(cell=reduce_cell(state.cell))


def wrap(positions: Array, cell: Array) -> Array:
    """Positions mapped into the cell: cell @ (s mod 1)."""
    s = positions @ jnp.linalg.inv(cell).T
    return (s - jnp.floor(s)) @ cell.T


def interaction_range(state: State) -> float:
    """Host-side: the longest distance at which two particles can interact now.

    max D_ij for contacts; for springs, the current longest spring length (stretched
    springs are still minimum images as long as they stay below h_min/2).
    """
    d_max = float(np.max(np.asarray(state.diameters)))
    r = d_max
    if state.springs.shape[-2]:
        c = reduce_cell(state.cell)
        sp = np.asarray(state.springs)
        R = state.positions
        ds = (R[sp[:, 0]] - R[sp[:, 1]]) @ jnp.linalg.inv(c).T
        dr = (ds - jnp.round(ds)) @ c.T
        r = max(r, float(jnp.max(jnp.linalg.norm(dr, axis=-1))))
    return r


def check_cell(state: State, margin: float = 0.0) -> None:
    """Raise ValueError if the (reduced) cell is too small for exact minimum images.

    Requires interaction_range + margin < h_min/2 of the reduced cell.
    """
    c = reduce_cell(state.cell)
    h = float(min_height(c))
    r = interaction_range(state) + margin
    if not r < h / 2:
        raise ValueError(
            f"cell: too small for this system: the interaction range {r:.4g} must be below "
            f"half the smallest cell height ({h / 2:.4g}); use more particles (N) or a "
            "larger cell"
        )
