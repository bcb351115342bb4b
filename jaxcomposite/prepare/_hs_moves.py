"""JAX kernel of the hard-sphere swap Monte Carlo (private; see ``hardsphere.py``).

Scheme (checkerboard cell decomposition of HOOMD-blue HPMC: J. A. Anderson, M. E.
Irrgang, S. C. Glotzer, Comput. Phys. Commun. 197, 235 (2016); Anderson et al., J.
Comput. Phys. 254, 27 (2013)):

* A *pass* draws a uniform random grid offset ``o in [0, 1/n)^d`` (fractional units) and
  bins the particles into the ``n^d`` cells of side ``L/n >= D_max`` (``n`` even, >= 4).
  Cells are coloured by the parity of their integer coordinates (``2^d`` colours).
  Two cells of the same colour are separated by at least one whole cell, i.e. by more
  than any contact distance, so particles of same-colour cells never interact.
* For each colour in turn, ``R`` *rounds* are played; in a round every active cell of
  that colour performs one trial, all cells simultaneously:
  - the active cells are paired by a uniformly random perfect matching (a fresh random
    permutation, independent of the configuration); each pair is a *swap pair* with
    probability ``p_swap`` and otherwise both cells do *displacement* trials;
  - each cell picks one of its ``n_c`` particles uniformly at random;
  - displacement: ``r -> r + delta u``, ``u ~ U[-1, 1]^d``; rejected if the particle
    would leave its cell or overlap any particle (own cell + ``3^d - 1`` neighbours);
  - swap (Berthier et al., PRL 116, 238002 (2016)): the two picked particles exchange
    diameters; accepted iff *both* are overlap-free with their new diameters.
* Detailed balance: for a fixed offset the cell occupations ``n_c`` are invariant
  (moves leaving a cell are rejected, swaps do not move particles), so the probability
  of proposing a move equals that of proposing its reverse (``q(delta)`` symmetric,
  ``1/n_c`` picks, matching independent of the configuration); the hard-core
  acceptance ``min(1, e^{-beta dU})`` is 1 or 0 by overlap. Trials executed together act
  on non-interacting particles (same colour) and on disjoint particle sets, so a round
  is the product of commuting single-trial kernels, each of which satisfies detailed
  balance. The offset is drawn independently of the state, so the pass kernel is a
  mixture of such kernels and the uniform hard-sphere measure is stationary.
  A pass in which some cell would hold more than ``M`` particles is skipped (identity);
  since occupations are invariant under the pass this is a state partition that
  preserves detailed balance too; such passes are counted (``n_overflow``).

Positions are fractional ``s in [0, 1)^d`` in a cubic box of side ``L`` (r = L s).
"""

from __future__ import annotations

import itertools
from functools import lru_cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax


class MCState(NamedTuple):
    """Carry of the sampler; particle i keeps index i (its trajectory), diameters move.

    s: (N, d) fractional positions in [0, 1] (r = L s).   D: (N,) current diameters.
    lab: (N,) int32 index of the input diameter a particle carries (swaps exchange it).
    L: () box side.   delta: () displacement half-width (real units).
    lam: () growth cap D_i <= lam * D_target.   key: PRNG key.
    counts: (5,) int64 [disp trials, disp accepted, swap trials, swap accepted, skipped passes].
    """

    s: jnp.ndarray
    D: jnp.ndarray
    lab: jnp.ndarray
    L: jnp.ndarray
    delta: jnp.ndarray
    lam: jnp.ndarray
    key: jnp.ndarray
    counts: jnp.ndarray


class Geometry(NamedTuple):
    """Static cell-grid tables (numpy), built once per (n, dim)."""

    n: int
    dim: int
    act: np.ndarray  # (2^d, A) flat ids of the active cells of each colour
    act_coords: np.ndarray  # (2^d, A, d) their integer coordinates
    nbr: np.ndarray  # (2^d, A, 3^d - 1) flat ids of their neighbour cells
    stencil: np.ndarray  # (C, 3^d) every cell: itself first, then its neighbours
    partner_pos: np.ndarray  # (A,) i ^ 1 (i itself for the last of an odd A)


def make_geometry(n: int, dim: int) -> Geometry:
    if n < 4 or n % 2:
        raise ValueError(f"cell grid: need an even number >= 4 of cells per side, got {n}")
    shape = (n,) * dim
    coords = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim)
    offs = np.array([o for o in itertools.product((-1, 0, 1), repeat=dim) if any(o)])

    def flat(c):
        return np.ravel_multi_index(tuple((c % n).T), shape)

    stencil = np.concatenate([flat(coords)[:, None], np.stack([flat(coords + o) for o in offs], 1)], 1)
    act, act_coords, nbr = [], [], []
    for par in itertools.product((0, 1), repeat=dim):
        c = coords[np.all(coords % 2 == np.array(par), axis=1)]
        act.append(flat(c))
        act_coords.append(c)
        nbr.append(np.stack([flat(c + o) for o in offs], 1))
    A = len(act[0])
    pp = np.arange(A) ^ 1
    pp = np.where(pp < A, pp, np.arange(A))
    return Geometry(n, dim, np.stack(act), np.stack(act_coords), np.stack(nbr), stencil, pp)


@lru_cache(maxsize=None)
def geometry(n: int, dim: int) -> Geometry:
    return make_geometry(n, dim)


def _wrap(x):
    return x - jnp.round(x)


def _bin(s, off, n, dim):
    ci = jnp.clip(jnp.floor(jnp.mod(s - off[None, :], 1.0) * n).astype(jnp.int32), 0, n - 1)
    w = jnp.array([n ** (dim - 1 - k) for k in range(dim)], dtype=jnp.int32)
    return jnp.sum(ci * w[None, :], axis=-1)


def pair_scan(Gs, GD, Gv, L, stencil, hist_dx, nbins):
    """All pairs within the 3^d stencil of every cell.

    Returns per-slot min surface gap ``h = min_j (r_ij - sigma_ij)`` (C, M) (inf if none),
    the histogram (nbins,) of scaled gaps ``xi = r/sigma - 1`` in bins ``[k, k+1) hist_dx``
    over unordered pairs, and the number of overlapping unordered pairs (r < sigma).
    """
    C, M, d = Gs.shape
    X = Gs[stencil].reshape(C, -1, d)
    XD = GD[stencil].reshape(C, -1)
    Xv = Gv[stencil].reshape(C, -1)
    dx = _wrap(Gs[:, :, None, :] - X[:, None, :, :]) * L
    r2 = jnp.sum(dx * dx, axis=-1)
    self_ = (jnp.arange(M)[:, None] == jnp.arange(X.shape[1])[None, :])[None]
    valid = Gv[:, :, None] & Xv[:, None, :] & ~self_
    sig = 0.5 * (GD[:, :, None] + XD[:, None, :])
    r = jnp.sqrt(jnp.where(valid, r2, 1.0))
    h = jnp.where(valid, r - sig, jnp.inf)
    idx = jnp.floor((r / jnp.where(valid, sig, 1.0) - 1.0) / hist_dx)
    inb = valid & (idx >= 0) & (idx < nbins)
    hist = (
        jnp.zeros(nbins, jnp.float64)
        .at[jnp.where(inb, idx, 0).astype(jnp.int32)]
        .add(jnp.where(inb, 0.5, 0.0))
    )
    n_ov = jnp.sum(jnp.where(valid & (r2 < sig * sig), 0.5, 0.0))
    return jnp.min(h, axis=-1), hist, n_ov


def _round(carry, rnd, *, nb, w):
    """One simultaneous trial in every active cell of a colour (cell-local coordinates).

    carry: T (A, M, d) positions relative to each cell's lower corner (real units),
    OD (A, M) diameters, Ol (A, M) labels, Ov (A, M) valid slots, nacc (2, A) counters.
    rnd: oh (A, M) picked slot, partner (A,), flag (A,) swap pair, disp (A, d), lead (A,).
    """
    T, OD, Ol, Ov, nacc = carry
    oh, partner, flag, disp, lead = rnd
    NT, ND, Nv = nb
    t_i = jnp.sum(jnp.where(oh[..., None], T, 0.0), axis=1)
    D_i = jnp.sum(jnp.where(oh, OD, 0.0), axis=1)
    l_i = jnp.sum(jnp.where(oh, Ol, 0), axis=1).astype(Ol.dtype)
    occ = jnp.any(oh & Ov, axis=1)
    D_new = jnp.where(flag, D_i[partner], D_i)
    l_new = jnp.where(flag, l_i[partner], l_i)
    t_new = t_i + disp
    ok = occ & jnp.all((t_new >= 0.0) & (t_new < w), axis=-1)

    def free(X, XD, Xv):
        dx = t_new[:, None, :] - X
        sig = 0.5 * (D_new[:, None] + XD)
        return ~jnp.any((jnp.sum(dx * dx, axis=-1) < sig * sig) & Xv, axis=1)

    ok = ok & free(T, OD, Ov & ~oh) & free(NT, ND, Nv)
    acc = jnp.where(flag, ok & ok[partner], ok)
    upd = oh & acc[:, None]
    T = jnp.where(upd[..., None], t_new[:, None, :], T)
    OD = jnp.where(upd, D_new[:, None], OD)
    Ol = jnp.where(upd, l_new[:, None], Ol)
    nacc = nacc + jnp.stack([acc & ~flag, acc & lead]).astype(nacc.dtype)
    return (T, OD, Ol, Ov, nacc), None


def _u24(bits):
    """uint32 words -> uniform floats on the symmetric grid (k + 1/2) 2^-24, k < 2^24."""
    return ((bits >> 8).astype(jnp.float64) + 0.5) * (1.0 / 16777216.0)


def mc_pass(st: MCState, p_swap, do_scan, hist_dx, *, geo: Geometry, M: int, R: int, nbins: int):
    """One pass: new random grid offset, then for each colour R rounds of trials.

    If ``do_scan`` the final configuration is pair-scanned (:func:`pair_scan`).
    Returns (state, h (N,) per-particle min gap, hist (nbins,), n_overlaps ()).

    Randomness per trial: d + 1 uint32 words (displacement on a symmetric 2^-24 grid,
    slot pick and swap flag). The pick and flag probabilities depend only on the slot
    index and the occupation, both invariant during the pass, so their (tiny) bias
    cancels between a move and its reverse. Cell matching per round: the reflection
    ``c <-> (m - c) mod A`` with m uniform (state independent; fixed points do not swap).
    """
    n, dim = geo.n, geo.dim
    N = st.s.shape[0]
    C, nc, A = n**dim, 2**dim, geo.act.shape[1]
    L = st.L
    key, k_off, k_u = jax.random.split(st.key, 3)
    off = jax.random.uniform(k_off, (dim,), jnp.float64) / n
    c = _bin(st.s, off, n, dim)
    kdt = jnp.int64 if C * N >= 2**31 else jnp.int32
    srt = lax.sort(c.astype(kdt) * N + jnp.arange(N, dtype=kdt))
    cs, order = (srt // N).astype(jnp.int32), (srt % N).astype(jnp.int32)
    ii = jnp.arange(N, dtype=jnp.int32)
    first = lax.cummax(jnp.where(jnp.concatenate([jnp.ones(1, bool), cs[1:] != cs[:-1]]), ii, 0))
    cnt = jnp.zeros(C, jnp.int32).at[cs].add(1)
    overflow = jnp.max(cnt) > M
    gid = jnp.zeros(N, jnp.int32).at[order].set(cs * M + jnp.minimum(ii - first, M - 1))

    def grid(x):
        z = jnp.zeros((C * M,) + x.shape[1:], x.dtype).at[gid].set(x)
        return z.reshape((C, M) + x.shape[1:])

    Gv = jnp.arange(M, dtype=jnp.int32)[None, :] < cnt[:, None]
    act, nbr = jnp.asarray(geo.act), jnp.asarray(geo.nbr)
    lo_all = off[None, None, :] + jnp.asarray(geo.act_coords, jnp.float64) / n  # (nc, A, d) cell corners
    # all randomness of the pass at once
    bits = jax.random.bits(k_u, (nc, R, A, dim + 1), jnp.uint32)
    mref = jax.random.randint(jax.random.fold_in(k_u, 1), (nc, R, 1), 0, A, dtype=jnp.int32)
    ar = jnp.arange(A, dtype=jnp.int32)[None, None, :]
    partner = jnp.mod(mref - ar, A)
    leader = jnp.minimum(ar, partner)
    cnt_a = jnp.broadcast_to(cnt[act][:, None, :], (nc, R, A))
    occ = cnt_a > 0
    wflag = jnp.take_along_axis(bits[..., dim], leader, -1) & jnp.uint32(0xFFFF)
    flag = (wflag.astype(jnp.float64) < p_swap * 65536.0) & (partner != ar)
    flag = flag & occ & jnp.take_along_axis(occ, partner, -1)
    lead = flag & (leader == ar)
    uslot = ((bits[..., dim] >> 16).astype(jnp.float64) + 0.5) * (1.0 / 65536.0)
    slot = jnp.minimum(jnp.floor(uslot * cnt_a.astype(jnp.float64)).astype(jnp.int32), jnp.maximum(cnt_a - 1, 0))
    oh = jnp.arange(M, dtype=jnp.int32)[None, None, None, :] == slot[..., None]
    disp = jnp.where(flag[..., None], 0.0, (2.0 * _u24(bits[..., :dim]) - 1.0) * st.delta)
    n_dtry = jnp.sum(occ & ~flag)
    n_stry = jnp.sum(lead)

    def colour(k, carry):
        Gs, GD, Gl, nacc = carry
        a, nb_ids, lo = act[k], nbr[k], lo_all[k]
        T = _wrap(Gs[a] - lo[:, None, :]) * L
        nb = (
            _wrap(Gs[nb_ids].reshape(A, -1, dim) - lo[:, None, :]) * L,
            GD[nb_ids].reshape(A, -1),
            Gv[nb_ids].reshape(A, -1),
        )
        body = partial(_round, nb=nb, w=L / n)
        init = (T, GD[a], Gl[a], Gv[a], jnp.zeros((2, A), jnp.int32))
        (T, OD, Ol, _, na), _ = lax.scan(body, init, (oh[k], partner[k], flag[k], disp[k], lead[k]))
        Gs = Gs.at[a].set(jnp.mod(lo[:, None, :] + T / L, 1.0))
        return Gs, GD.at[a].set(OD), Gl.at[a].set(Ol), nacc + jnp.sum(na, axis=1, dtype=nacc.dtype)

    Gs, GD, Gl = grid(st.s), grid(st.D), grid(st.lab)
    Gs, GD, Gl, nacc = lax.fori_loop(0, nc, colour, (Gs, GD, Gl, jnp.zeros(2, jnp.int32)))

    def scan_fn(_):
        h, hist, n_ov = pair_scan(Gs, GD, Gv, L, jnp.asarray(geo.stencil), hist_dx, nbins)
        return h.reshape(-1)[gid], hist, n_ov

    def no_scan(_):
        return jnp.zeros(N), jnp.zeros(nbins), jnp.zeros(())

    h, hist, n_ov = lax.cond(do_scan & ~overflow, scan_fn, no_scan, None)
    dc = jnp.stack([x.astype(jnp.int64) for x in (n_dtry, nacc[0], n_stry, nacc[1], jnp.zeros((), jnp.int32))])
    dc = jnp.where(overflow, jnp.array([0, 0, 0, 0, 1], jnp.int64), dc)

    def back(G, x):  # an overflowing pass is discarded (identity move)
        return jnp.where(overflow, x, G.reshape((C * M,) + G.shape[2:])[gid])

    st = st._replace(s=back(Gs, st.s), D=back(GD, st.D), lab=back(Gl, st.lab), key=key,
                     counts=st.counts + dc)
    return st, h, hist, n_ov


class BlockOut(NamedTuple):
    hist: jnp.ndarray  # (nbins,) scaled-gap histogram of the block's final configuration
    n_overlaps: jnp.ndarray  # () overlapping pairs in that configuration (must be 0)
    min_gap: jnp.ndarray  # () min_i h_i, the smallest surface gap
    n_grown: jnp.ndarray  # () particles at their target diameter


@partial(jax.jit, static_argnames=("n", "dim", "M", "R", "nbins"))
def run_block(st, n_pass, p_swap, grow, adapt, lam_rate, target_acc, alpha, hist_dx, Dtab,
              *, n, dim, M, R, nbins):
    """``n_pass`` passes in a ``lax.fori_loop`` plus one measuring pass.

    grow: after every pass each diameter grows to ``min(D_i + alpha h_i, lam D_t, D_t)``
        (``D_t = Dtab[lab]``, h_i the particle's smallest surface gap), which cannot create
        an overlap since sigma_ij grows by at most (h_i + h_j)/2 <= h_ij; ``lam += lam_rate``.
        A preparation step, not a Monte Carlo move.
    adapt: ``delta *= exp(acc - target_acc)`` after every pass (equilibration only; with
        adapt=False delta is frozen and the chain satisfies detailed balance).
    """
    geo = geometry(n, dim)
    step = partial(mc_pass, geo=geo, M=M, R=R, nbins=nbins)
    dmax = 0.45 / n  # fractional: a trial can never jump more than half a cell

    def body(i, st):
        c0 = st.counts
        st, h, _, _ = step(st, p_swap, grow, hist_dx)
        dc = st.counts - c0
        acc = dc[1] / jnp.maximum(dc[0], 1)
        new_delta = jnp.clip(st.delta * jnp.exp(acc - target_acc), 1e-6, dmax * st.L)
        target = Dtab[st.lab]
        Dg = jnp.minimum(jnp.minimum(st.D + alpha * jnp.maximum(h, 0.0), st.lam * target), target)
        return st._replace(
            delta=jnp.where(adapt & (dc[0] > 0), new_delta, st.delta),
            D=jnp.where(grow, Dg, st.D),
            lam=jnp.where(grow, jnp.minimum(st.lam + lam_rate, 1.0), st.lam),
        )

    st = lax.fori_loop(0, n_pass, body, st)
    st, h, hist, n_ov = step(st, p_swap, True, hist_dx)
    return st, BlockOut(hist, n_ov, jnp.min(h), jnp.sum(st.D == Dtab[st.lab]))
