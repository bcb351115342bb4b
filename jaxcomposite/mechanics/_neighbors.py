"""Candidate contact pairs: all pairs for small N, a skin-checked pair list for large N.

The contract (as jax-md's ``partition`` docstring loop): the capacity P is chosen on the
host (:func:`allocate`), the list is rebuilt on device with that capacity
(:func:`rebuild`), and an ``overflow`` flag is returned as a value; the host checks it,
reallocates a larger capacity and reruns (:func:`jaxcomposite.minimize.relax` does this).

A pair (i, j) is listed when r_ij < D_ij + skin at build time. The list stays exact
while no unlisted pair can have come into contact since the build. With the cell C_0
and positions at build time and the current C, s (fractional coordinates), an unlisted
pair has r_ij >= (D_ij + skin)(1 - ||C C_0^{-1} - I||_2) - 2 max_k |C (s_k - s_k0)|, so

    (D_max + skin) ||C C_0^{-1} - I||_2 + 2 max_k |C (s_k - s_k0)| < skin

guarantees exactness (:func:`is_stale`). This covers an affine tilt or compression of
the cell, which leaves fractional coordinates unchanged (a pitfall of jax-md's lists),
and is checked at every iteration of a minimisation, so avalanches cannot tunnel
through unlisted neighbours.

Two builds give the same list: an O(N^2) distance scan in row blocks, and an O(N) cell
list in the fractional coordinates of the reduced cell (:mod:`jaxcomposite.mechanics`,
exact for any tilt). :func:`allocate` picks the cell list for N >= :data:`CELL_LIST_MIN_N`
when every axis of the reduced cell holds at least 3 bins of width D_max + skin and there
are enough bins for it to pay (:func:`plan_grid`), the scan otherwise; the choice and the bin grid travel with the list (the shape of
``NeighborList.bins``), so :func:`update` and :func:`jaxcomposite.minimize.relax` rebuild it the
same way. A full bin or a grid made invalid by compression/shear sets ``overflow`` like a
full pair list, and :func:`grow` re-plans on the host.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _celllist
from ._energy import Pairs, periodic_displacement

Array = jnp.ndarray

#: "auto" uses the cell-list build from this many particles on, and only with at least
#: CELL_LIST_MIN_BINS x 3^d bins (the 3^d searched bins are then <= 1/8 of the cell);
#: below, the all-pairs scan is faster (``benchmarks/bench_pairs.py``, docs/benchmarks.md).
CELL_LIST_MIN_N = 512
CELL_LIST_MIN_BINS = 8


class NeighborList(NamedTuple):
    """Pair list plus the reference frame it was built in.

    pairs: :class:`~jaxcomposite.mechanics.Pairs` of capacity P;
    ref_frac: ``(N, d)`` fractional coordinates at build; ref_cell: ``(d, d)``;
    n_pairs: number of valid pairs found at the last build (may exceed P: overflow);
    overflow: bool, True if the last build needed more than P slots.
    skin: scalar skin width (length units of <D>);
    bins: ``(*nbins, M)`` particle indices per bin at the last cell-list build (N on
    empty slots), or shape ``(0,)`` for the O(N^2) build; its *shape* is the static grid.
    """

    pairs: Pairs
    ref_frac: Array
    ref_cell: Array
    n_pairs: Array
    overflow: Array
    skin: Array
    bins: Array


def all_pairs(n: int) -> Pairs:
    """Every pair i < j, shape (n(n-1)/2, 2): the dense reference for small N."""
    i, j = np.triu_indices(n, 1)
    idx = np.stack([i, j], axis=1).astype(np.int64)
    return Pairs(jnp.asarray(idx), jnp.ones((idx.shape[0],), bool))


def _frac(positions, cell):
    return positions @ jnp.linalg.inv(cell).T


def rebuild(positions: Array, cell: Array, diameters: Array, skin, capacity: int,
            block: int = 2048, grid: tuple | None = None) -> NeighborList:
    """Build a pair list with fixed ``capacity`` (jittable; ``capacity``, ``grid`` static).

    ``grid=None``: O(N^2) distance test, rows in blocks of ``block`` (memory O(N block)).
    ``grid=(nbins, bin_capacity)`` (from :func:`jaxcomposite.mechanics.plan`): O(N) cell
    list; same pairs in the same order.
    """
    n, d = positions.shape
    if grid is not None:
        nbins, mcap = grid
        idx, valid, count, over, table = _celllist.build(
            positions, cell, diameters, skin, capacity, tuple(nbins), int(mcap))
        skin = jnp.asarray(skin, positions.dtype)
        return NeighborList(Pairs(idx, valid), _frac(positions, cell), cell, count, over,
                            skin, table)
    disp = periodic_displacement(cell)
    skin = jnp.asarray(skin, positions.dtype)
    idx_all = jnp.arange(n)

    def row_mask(i):
        dr = jax.vmap(lambda rj: disp(positions[i], rj))(positions)
        r2 = jnp.sum(dr * dr, axis=-1)
        cut = 0.5 * (diameters[i] + diameters) + skin
        return (r2 < cut * cut) & (idx_all > i)

    mask = jax.lax.map(row_mask, idx_all, batch_size=min(block, n))
    count = jnp.sum(mask)
    ii, jj = jnp.nonzero(mask, size=capacity, fill_value=0)
    valid = jnp.arange(capacity) < count
    pairs = Pairs(jnp.stack([ii, jj], axis=1), valid)
    return NeighborList(pairs, _frac(positions, cell), cell, count, count > capacity, skin,
                        jnp.zeros((0,), jnp.int32))


def grid_of(nl: NeighborList) -> tuple | None:
    """The static build choice of ``nl``: ``(nbins, bin_capacity)`` or None (O(N^2))."""
    sh = nl.bins.shape
    if len(sh) == 1:
        return None
    return tuple(int(x) for x in sh[:-1]), int(sh[-1])


def rebuild_like(nl: NeighborList, positions: Array, cell: Array,
                 diameters: Array) -> NeighborList:
    """Rebuild with the capacity, skin and build (grid) of ``nl``; jittable."""
    return rebuild(positions, cell, diameters, nl.skin, nl.pairs.idx.shape[0],
                   grid=grid_of(nl))


def is_stale(nl: NeighborList, positions: Array, cell: Array, d_max) -> Array:
    """True when the list may miss a contact (the bound in the module docstring)."""
    d = cell.shape[-1]
    A = cell @ jnp.linalg.inv(nl.ref_cell) - jnp.eye(d, dtype=cell.dtype)
    a_norm = jnp.linalg.norm(A, ord=2)
    ds = _frac(positions, cell) - nl.ref_frac
    ds = ds - jnp.round(ds)
    move = jnp.max(jnp.linalg.norm(ds @ cell.T, axis=-1))
    return (d_max + nl.skin) * a_norm + 2.0 * move >= nl.skin


def update(nl: NeighborList, positions: Array, cell: Array, diameters: Array) -> NeighborList:
    """Rebuild in place (same capacity) if stale; jittable. Check ``overflow`` after."""
    d_max = jnp.max(diameters)
    return jax.lax.cond(
        is_stale(nl, positions, cell, d_max),
        lambda: rebuild_like(nl, positions, cell, diameters),
        lambda: nl,
    )


def plan_grid(positions, cell, diameters, skin: float = 0.3, slack: float = 1.5,
              method: str = "auto") -> tuple | None:
    """Host-side build choice: a cell-list grid ``(nbins, bin_capacity)`` or None (O(N^2)).

    method: ``"auto"`` (cell list for N >= :data:`CELL_LIST_MIN_N` with >= 3 bins per axis
    and >= :data:`CELL_LIST_MIN_BINS` x 3^d bins in all),
    ``"cells"`` (cell list whenever >= 3 bins per axis), ``"dense"`` (always O(N^2)).
    """
    if method not in ("auto", "cells", "dense"):
        raise ValueError(f"method: must be 'auto', 'cells' or 'dense', got {method!r}")
    n, d = np.shape(positions)
    if method == "dense" or (method == "auto" and n < CELL_LIST_MIN_N):
        return None
    grid = _celllist.plan(positions, cell, diameters, skin, slack)
    if method == "auto" and grid is not None and np.prod(grid[0]) < CELL_LIST_MIN_BINS * 3**d:
        return None  # so few bins that the 3^d-bin search covers most of the cell
    return grid


def allocate(positions, cell, diameters, skin: float = 0.3, slack: float = 1.5,
             min_capacity: int = 64, method: str = "auto") -> NeighborList:
    """Host-side allocation: plan the build (:func:`plan_grid`), count pairs now, set
    capacity = slack * count. Bad arguments raise ValueError naming them."""
    if not skin > 0:
        raise ValueError(f"skin: must be > 0, got {skin}")
    if not slack >= 1:
        raise ValueError(f"slack: must be >= 1, got {slack}")
    grid = plan_grid(positions, cell, diameters, skin, slack, method)
    # jitted (capacity static): an eager rebuild would dispatch lax.map op by op
    probe = _rebuild_jit(positions, cell, diameters, skin, 1, grid=grid)
    cap = max(min_capacity, int(np.ceil(int(probe.n_pairs) * slack)))
    return _rebuild_jit(positions, cell, diameters, skin, cap, grid=grid)


_rebuild_jit = jax.jit(rebuild, static_argnames=("capacity", "block", "grid"))


def grow(nl: NeighborList, positions, cell, diameters, slack: float = 1.5) -> NeighborList:
    """Host-side reallocation after an overflow (pairs or bins): re-plans the build with
    the automatic choice from :data:`CELL_LIST_MIN_N` particles on (the cell may have
    changed enough to change it), the build of ``nl`` below."""
    n = np.shape(positions)[0]
    if n >= CELL_LIST_MIN_N:
        method = "auto"
    else:
        method = "dense" if grid_of(nl) is None else "cells"
    return allocate(positions, cell, diameters, float(nl.skin), slack, method=method)


class HostStale:
    """:func:`is_stale` for one list and a fixed cell, in numpy on host positions (no device
    round trip per Newton step): True when the list may miss a contact at R. Always False
    without a list (all pairs)."""

    def __init__(self, nl, cell, d_max: float):
        self.nl = nl
        if nl is None:
            return
        cell = np.asarray(cell)
        d = cell.shape[-1]
        A = cell @ np.linalg.inv(np.asarray(nl.ref_cell)) - np.eye(d)
        self.skin = float(nl.skin)
        self.base = (d_max + self.skin) * float(np.linalg.norm(A, 2))
        self.inv_t, self.cell_t = np.linalg.inv(cell).T, cell.T
        self.ref = np.asarray(nl.ref_frac)

    def __call__(self, R) -> bool:
        if self.nl is None:
            return False
        ds = np.asarray(R) @ self.inv_t - self.ref
        ds -= np.round(ds)
        move = float(np.sqrt(np.max(np.sum((ds @ self.cell_t) ** 2, axis=-1))))
        return self.base + 2.0 * move >= self.skin
