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
    lam: () growth cap D_i <= lam * D_target.
    rng: (2,) uint64 [seed word, counter] of the splitmix64 stream (:func:`splitmix64`).
    counts: (5,) int64 [disp trials, disp accepted, swap trials, swap accepted, skipped passes].
    """

    s: jnp.ndarray
    D: jnp.ndarray
    lab: jnp.ndarray
    L: jnp.ndarray
    delta: jnp.ndarray
    lam: jnp.ndarray
    rng: jnp.ndarray
    counts: jnp.ndarray


class Geometry(NamedTuple):
    """Static cell-grid tables (numpy), built once per (n, dim)."""

    n: int
    dim: int
    act: np.ndarray  # (2^d, A) flat ids of the active cells of each colour
    act_coords: np.ndarray  # (2^d, A, d) their integer coordinates


def make_geometry(n: int, dim: int) -> Geometry:
    """Colour classes by coordinate parity, in ``itertools.product((0, 1), repeat=d)``
    order; cells of a colour in lexicographic order (matches the colour blocks)."""
    if n < 4 or n % 2:
        raise ValueError(f"cell grid: need an even number >= 4 of cells per side, got {n}")
    coords = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim)
    act, act_coords = [], []
    for par in itertools.product((0, 1), repeat=dim):
        c = coords[np.all(coords % 2 == np.array(par), axis=1)]
        act.append(np.ravel_multi_index(tuple(c.T), (n,) * dim))
        act_coords.append(c)
    return Geometry(n, dim, np.stack(act), np.stack(act_coords))


@lru_cache(maxsize=None)
def geometry(n: int, dim: int) -> Geometry:
    return make_geometry(n, dim)


def _wrap(x):
    return x - jnp.round(x)


def _bin(s, off, n, dim):
    ci = jnp.clip(jnp.floor(jnp.mod(s - off[None, :], 1.0) * n).astype(jnp.int32), 0, n - 1)
    w = jnp.array([n ** (dim - 1 - k) for k in range(dim)], dtype=jnp.int32)
    return jnp.sum(ci * w[None, :], axis=-1)


def pair_scan_local(own, ov, X, Xv, hist_dx, nbins, full=True):
    """Pairs between the particles of a set of cells and their 3^d stencils.

    own (A, M, d+2), X (A, 3^d M, d+2) rows [t, D, label] in cell-local real coordinates
    (the own cell first in X), ov / Xv their valid slots. Returns per-slot min surface gap
    ``h = min_j (r_ij - sigma_ij)`` (A, M) (inf if none), the histogram (nbins,) of scaled
    gaps ``xi = r/sigma - 1`` in bins ``[k, k+1) hist_dx`` (unordered pairs: weight 1/2)
    and the number of overlapping unordered pairs (r < sigma).
    """
    A, M, F = own.shape
    d = F - 2
    dx = own[:, :, None, :d] - X[:, None, :, :d]
    r2 = jnp.sum(dx * dx, axis=-1)
    self_ = jnp.pad(jnp.eye(M, dtype=bool), ((0, 0), (0, X.shape[1] - M)))[None]
    valid = ov[:, :, None] & Xv[:, None, :] & ~self_
    sig = 0.5 * (own[:, :, None, d] + X[:, None, :, d])
    r = jnp.sqrt(jnp.where(valid, r2, 1.0))
    h = jnp.where(valid, r - sig, jnp.inf)
    if not full:  # gaps only (growth)
        return jnp.min(h, axis=-1), jnp.zeros(nbins), jnp.zeros(())
    idx = jnp.floor((r / jnp.where(valid, sig, 1.0) - 1.0) / hist_dx)
    inb = valid & (idx >= 0) & (idx < nbins)
    hist = (
        jnp.zeros(nbins, jnp.float64)
        .at[jnp.where(inb, idx, 0).astype(jnp.int32).reshape(-1)]
        .add(jnp.where(inb, 0.5, 0.0).reshape(-1))
    )
    n_ov = jnp.sum(jnp.where(valid & (r2 < sig * sig), 0.5, 0.0))
    return jnp.min(h, axis=-1), hist, n_ov


_GOLDEN = 0x9E3779B97F4A7C15
#: smallest surface gap the growth stage leaves (units of <D>)
GAP_FLOOR = 1e-9


def splitmix64(x):
    """SplitMix64 finaliser (Steele, Lea, Flood, OOPSLA 2014), uint64 -> uint64.

    Applied to the Weyl sequence ``seed + golden * (counter + i)`` this is the
    SplittableRandom / splitmix64 generator (passes BigCrush). Used here because XLA's
    CPU PRNGs cost ~10-30 ns per word while this fuses into the consumers.
    """
    x = (x ^ (x >> 30)) * jnp.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> 27)) * jnp.uint64(0x94D049BB133111EB)
    return x ^ (x >> 31)


def random_words(rng, shape):
    """(shape) uint64 words of the stream ``rng = [seed, counter]``; returns (words, rng')."""
    size = int(np.prod(shape))
    i = lax.iota(jnp.uint64, size).reshape(shape)
    w = splitmix64(rng[0] + (rng[1] + i) * jnp.uint64(_GOLDEN))
    return w, rng.at[1].add(jnp.uint64(size))


def _unit(w, shift):
    """24 bits of uint64 words -> floats on the symmetric grid (k + 1/2) 2^-24."""
    k = (w >> shift) & jnp.uint64(0xFFFFFF)
    return (k.astype(jnp.float64) + 0.5) * (1.0 / 16777216.0)


def _round(carry, rnd, *, nb, dim, w):
    """One simultaneous trial in every active cell of a colour (cell-local coordinates).

    carry: own (A, M, d+2) rows [t (position relative to the cell corner, real units), D,
    label] of each active cell; ov (A, M) valid slots; nacc (2, A) accepted
    [displacements, swaps]. nb: (rows (A, (3^d - 1) M, d+2), valid) of the neighbour
    cells (fixed during a colour).
    rnd: oh (A, M) picked slot, partner (A,), flag (A,) swap pair, disp (A, d),
    occ (A,) occupied, cmask (2, A) where an accepted trial is counted.
    """
    own, ov, nacc = carry
    oh, partner, flag, disp, occ, cmask = rnd
    nbx, nbv = nb
    P_i = jnp.sum(jnp.where(oh[..., None], own, 0.0), axis=1)  # (A, d+2)
    P_p = P_i[partner]
    t_new = P_i[:, :dim] + disp
    tail = jnp.where(flag[:, None], P_p[:, dim:], P_i[:, dim:])  # [D, label] after the trial
    ok = occ
    for k in range(dim):
        ok = ok & (t_new[:, k] >= 0.0) & (t_new[:, k] < w)

    def hits(X, V):
        dx = t_new[:, None, :] - X[..., :dim]
        sig = 0.5 * (tail[:, None, 0] + X[..., dim])
        return jnp.any((jnp.sum(dx * dx, axis=-1) < sig * sig) & V, axis=1)

    ok = ok & ~hits(own, ov & ~oh) & ~hits(nbx, nbv)
    acc = jnp.where(flag, ok & ok[partner], ok)
    row = jnp.concatenate([t_new, tail], axis=1)
    own = jnp.where((oh & acc[:, None])[..., None], row[:, None, :], own)
    nacc = nacc + (cmask & acc[None, :]).astype(nacc.dtype)
    return (own, ov, nacc), None


def mc_pass(st: MCState, p_swap, do_scan, hist_dx, *, geo: Geometry, M: int, R: int, nbins: int,
            full: bool = True):
    """One pass: new random grid offset, then for each colour R rounds of trials.

    If ``do_scan`` the final configuration is pair-scanned (:func:`pair_scan`).
    Returns (state, h (N,) per-particle min gap, hist (nbins,), n_overlaps ()).

    Randomness per trial: one 64-bit word (d x 24-bit displacement components on a
    symmetric grid, a 16-bit slot pick and a 16-bit swap flag; 3D uses two words). The pick
    and flag probabilities depend only on the slot index and the occupation, invariant
    during the pass, so their tiny discretisation bias cancels between a move and its
    reverse. Cell matching per round: the reflection ``c <-> (m - c) mod A`` with m
    uniform (state independent; its fixed points do not swap).
    """
    n, dim = geo.n, geo.dim
    N = st.s.shape[0]
    C, nc, A = n**dim, 2**dim, geo.act.shape[1]
    L = st.L
    nw = 1 if dim == 2 else 2
    words, rng = random_words(st.rng, (nc * R * A * nw + nc * R + dim,))
    wt = words[: nc * R * A * nw].reshape(nc, R, A, nw)
    mref = (words[nc * R * A * nw : nc * R * A * nw + nc * R] % jnp.uint64(A)).astype(jnp.int32)
    off = _unit(words[-dim:], 0) / n
    c = _bin(st.s, off, n, dim)
    kdt = jnp.int64 if C * N >= 2**31 else jnp.int32
    srt = lax.sort(c.astype(kdt) * N + jnp.arange(N, dtype=kdt))
    cs, order = (srt // N).astype(jnp.int32), (srt % N).astype(jnp.int32)
    ii = jnp.arange(N, dtype=jnp.int32)
    first = jnp.full(C, N, jnp.int32).at[cs].min(ii)[cs]  # first sorted index of each cell
    cnt = jnp.zeros(C, jnp.int32).at[cs].add(1)
    overflow = jnp.max(cnt) > M
    gid = jnp.zeros(N, jnp.int32).at[order].set(cs * M + jnp.minimum(ii - first, M - 1))
    # packed per-slot rows [s (fractional), D, label]
    rows = jnp.concatenate([st.s, st.D[:, None], st.lab.astype(jnp.float64)[:, None]], axis=1)
    G = jnp.zeros((C * M, dim + 2), jnp.float64).at[gid].set(rows).reshape(C, M, dim + 2)
    Gv = jnp.arange(M, dtype=jnp.int32)[None, :] < cnt[:, None]
    act = jnp.asarray(geo.act)
    lo_all = off[None, None, :] + jnp.asarray(geo.act_coords, jnp.float64) / n  # (nc, A, d)
    ar = jnp.arange(A, dtype=jnp.int32)[None, None, :]
    partner = jnp.mod(mref.reshape(nc, R, 1) - ar, A)
    leader = jnp.minimum(ar, partner)
    cnt_a = jnp.broadcast_to(cnt[act][:, None, :], (nc, R, A))
    occ = cnt_a > 0
    w0 = wt[..., 0]
    wflag = jnp.take_along_axis(w0, leader, -1) & jnp.uint64(0xFFFF)
    flag = (wflag.astype(jnp.float64) < p_swap * 65536.0) & (partner != ar)
    flag = flag & occ & jnp.take_along_axis(occ, partner, -1)
    lead = flag & (leader == ar)
    uslot = (((w0 >> 16) & jnp.uint64(0xFFFF)).astype(jnp.float64) + 0.5) * (1.0 / 65536.0)
    slot = jnp.minimum(jnp.floor(uslot * cnt_a.astype(jnp.float64)).astype(jnp.int32),
                       jnp.maximum(cnt_a - 1, 0))
    oh = jnp.arange(M, dtype=jnp.int32)[None, None, None, :] == slot[..., None]
    if dim == 2:
        u = jnp.stack([_unit(w0, 32), _unit(w0, 40)], axis=-1)
    else:
        w1 = wt[..., 1]
        u = jnp.stack([_unit(w1, 0), _unit(w1, 24), _unit(w0, 32)], axis=-1)
    disp = jnp.where(flag[..., None], 0.0, (2.0 * u - 1.0) * st.delta)
    cmask = jnp.stack([occ & ~flag, lead], axis=2)  # (nc, R, 2, A)
    n_dtry = jnp.sum(occ & ~flag)
    n_stry = jnp.sum(lead)
    scale = jnp.concatenate([jnp.full(dim, L), jnp.ones(2)])

    # colour blocks: cells (2 i + p) along each axis, p the parity (static slicing, no gathers)
    h2 = n // 2
    pars = list(itertools.product((0, 1), repeat=dim))
    offs = [o for o in itertools.product((-1, 0, 1), repeat=dim) if any(o)]

    def to_blocks(Z):  # (C, ...) -> {parity: (h2,)*d + ...}
        tail = Z.shape[1:]
        Z = Z.reshape(sum(((h2, 2) for _ in range(dim)), ()) + tail)
        return {p: Z[tuple(x for q in p for x in (slice(None), q))] for p in pars}

    def from_blocks(Bk):  # inverse of to_blocks
        Z = jnp.stack([Bk[p] for p in pars]).reshape((2,) * dim + Bk[pars[0]].shape)
        perm = [ax for k in range(dim) for ax in (dim + k, k)] + list(range(2 * dim, Z.ndim))
        return Z.transpose(perm).reshape((C,) + Z.shape[2 * dim :])

    def neighbours(Bk, p):  # (A, (3^d - 1) M, ...) rows of the neighbours of colour p
        out = []
        for o in offs:
            q = tuple((pi + oi) % 2 for pi, oi in zip(p, o))
            sh = tuple(-((pi + oi) // 2) for pi, oi in zip(p, o))
            out.append(jnp.roll(Bk[q], sh, axis=tuple(range(dim))))
        X = jnp.stack(out, axis=dim)
        return X.reshape((A, -1) + X.shape[dim + 2 :])

    B, Bv = to_blocks(G), to_blocks(Gv)
    nacc = jnp.zeros(2, jnp.int32)
    for k, p in enumerate(pars):
        lo = lo_all[k]
        lo_pad = jnp.concatenate([lo, jnp.zeros((A, 2))], axis=1)[:, None, :]

        def local(X):
            X = X - lo_pad
            return jnp.concatenate([_wrap(X[..., :dim]), X[..., dim:]], axis=-1) * scale[None, None, :]

        nb = (local(neighbours(B, p)), neighbours(Bv, p))
        body = partial(_round, nb=nb, dim=dim, w=L / n)
        own0 = local(B[p].reshape(A, M, dim + 2))
        (own, _, na), _ = lax.scan(
            body, (own0, Bv[p].reshape(A, M), jnp.zeros((2, A), jnp.int32)),
            (oh[k], partner[k], flag[k], disp[k], occ[k], cmask[k]),
        )
        own = own / scale[None, None, :]
        own = jnp.concatenate([jnp.mod(own[..., :dim] + lo[:, None, :], 1.0), own[..., dim:]], -1)
        B = {**B, p: own.reshape(B[p].shape)}
        nacc = nacc + jnp.sum(na, axis=1, dtype=nacc.dtype)
    G = from_blocks(B)

    def scan_fn(_):  # pair scan colour by colour, in cell-local coordinates
        hs, hist, n_ov = {}, jnp.zeros(nbins), jnp.zeros(())
        for k, p in enumerate(pars):
            lo_pad = jnp.concatenate([lo_all[k], jnp.zeros((A, 2))], axis=1)[:, None, :]

            def local(X):
                X = X - lo_pad
                return jnp.concatenate([_wrap(X[..., :dim]), X[..., dim:]], axis=-1) * scale[None, None, :]

            own = local(B[p].reshape(A, M, dim + 2))
            ov = Bv[p].reshape(A, M)
            X = jnp.concatenate([own, local(neighbours(B, p))], axis=1)
            Xv = jnp.concatenate([ov, neighbours(Bv, p)], axis=1)
            h, hh, no = pair_scan_local(own, ov, X, Xv, hist_dx, nbins, full)
            hs[p] = h.reshape(Bv[p].shape)
            hist, n_ov = hist + hh, n_ov + no
        return from_blocks(hs).reshape(-1)[gid], hist, n_ov

    def no_scan(_):
        return jnp.zeros(N), jnp.zeros(nbins), jnp.zeros(())

    h, hist, n_ov = lax.cond(do_scan & ~overflow, scan_fn, no_scan, None)
    dc = jnp.stack([x.astype(jnp.int64) for x in (n_dtry, nacc[0], n_stry, nacc[1], jnp.zeros((), jnp.int32))])
    dc = jnp.where(overflow, jnp.array([0, 0, 0, 0, 1], jnp.int64), dc)
    back = G.reshape(C * M, dim + 2)[gid]  # an overflowing pass is discarded (identity)
    s = jnp.where(overflow, st.s, back[:, :dim])
    D = jnp.where(overflow, st.D, back[:, dim])
    lab = jnp.where(overflow, st.lab, back[:, dim + 1].astype(jnp.int32))
    st = st._replace(s=s, D=D, lab=lab, rng=rng, counts=st.counts + dc)
    return st, h, hist, n_ov


class BlockOut(NamedTuple):
    hist: jnp.ndarray  # (nbins,) scaled-gap histogram of the block's final configuration
    n_overlaps: jnp.ndarray  # () overlapping pairs in that configuration (must be 0)
    min_gap: jnp.ndarray  # () min_i h_i, the smallest surface gap
    n_grown: jnp.ndarray  # () particles at their target diameter


@partial(jax.jit, static_argnames=("n", "dim", "M", "R", "nbins"))
def run_block(st, n_pass, p_swap, grow, adapt, lam_rate, target_acc, alpha, hist_dx, Dtab,
              measure, *, n, dim, M, R, nbins):
    """``n_pass`` passes in a ``lax.fori_loop`` plus one more pass that, if ``measure``,
    pair-scans its final configuration (``BlockOut``; zeros otherwise).

    grow: after every pass all diameters are rescaled together, D_i = lam D_t,i
        (``D_t = Dtab[lab]``), lam <- min(lam f, 1) with
        ``f = min(1 + alpha max(h_min - GAP_FLOOR, 0) / D_max, 1 + lam_rate)``, h_min the
        smallest surface gap: since sigma_ij <= D_max, no pair can overlap and every gap
        stays >= GAP_FLOOR (far above rounding). Uniform growth keeps the size
        distribution; its rate is limited by the closest pair (Lubachevsky-Stillinger-like
        compression interleaved with swap MC). A preparation step, not a Monte Carlo move.
    adapt: ``delta *= exp(acc - target_acc)`` after every pass (equilibration only; with
        adapt=False delta is frozen and the chain satisfies detailed balance).
    """
    geo = geometry(n, dim)
    step = partial(mc_pass, geo=geo, M=M, R=R, nbins=nbins)
    dmax = 0.45 / n  # fractional: a trial can never jump more than half a cell

    def body(i, st):
        c0 = st.counts
        st, h, _, _ = step(st, p_swap, grow, hist_dx, full=False)
        dc = st.counts - c0
        acc = dc[1] / jnp.maximum(dc[0], 1)
        new_delta = jnp.clip(st.delta * jnp.exp(acc - target_acc), 1e-6, dmax * st.L)
        hmin = jnp.maximum(jnp.min(h) - GAP_FLOOR, 0.0)
        f = jnp.minimum(1.0 + alpha * hmin / jnp.max(st.D), 1.0 + lam_rate)
        lam = jnp.minimum(st.lam * f, 1.0)
        target = Dtab[st.lab]
        Dg = jnp.where(lam >= 1.0, target, lam * target)
        return st._replace(
            delta=jnp.where(adapt & (dc[0] > 0), new_delta, st.delta),
            D=jnp.where(grow, Dg, st.D),
            lam=jnp.where(grow, lam, st.lam),
        )

    st = lax.fori_loop(0, n_pass, body, st)
    st, h, hist, n_ov = step(st, p_swap, measure, hist_dx)
    return st, BlockOut(hist, n_ov, jnp.min(h), jnp.sum(st.D == Dtab[st.lab]))
