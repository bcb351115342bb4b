"""JAX kernel of the hard-sphere swap Monte Carlo (private; driver in ``hardsphere.py``).

Scheme (checkerboard cell decomposition of HOOMD-blue HPMC: J. A. Anderson, M. E.
Irrgang, S. C. Glotzer, Comput. Phys. Commun. 197, 235 (2016); Anderson et al., J.
Comput. Phys. 254, 27 (2013)), with overlap checks over a Verlet neighbour list:

* A *pass* draws a uniform random grid offset ``o in [0, 1/n)^d`` (fractional units) and
  bins the particles into the ``n^d`` cells of side ``L/n >= D_max`` (``n`` even, >= 4).
  Cells are coloured by the parity of their integer coordinates (``2^d`` colours); two
  cells of one colour are separated by a whole cell, i.e. by more than any contact
  distance, so particles of same-colour cells never interact.
* For each colour in turn, ``R`` *rounds* are played; in a round every active cell of the
  colour performs one trial, all cells simultaneously:
  - the active cells are paired by a state-independent random matching (the reflection
    ``c <-> (m - c) mod A``, m uniform); each pair is a *swap pair* with probability
    ``p_swap``, otherwise both cells do *displacement* trials;
  - each cell picks one of its ``n_c`` particles uniformly at random;
  - displacement: ``r -> r + delta u``, ``u ~ U[-1, 1]^d``; rejected if the particle would
    leave its cell or overlap any particle;
  - swap (Berthier et al., PRL 116, 238002 (2016)): the two picked particles exchange
    diameters; accepted iff *both* are overlap-free with their new diameters.
* Detailed balance: for a fixed offset the occupations ``n_c`` are invariant (moves
  leaving a cell are rejected, swaps do not move particles), so the probability of
  proposing a move equals that of proposing its reverse (``q(delta)`` symmetric, ``1/n_c``
  picks, matching independent of the configuration); the hard-core acceptance
  ``min(1, e^{-beta dU})`` is 1 or 0 by overlap. Trials executed together act on
  non-interacting particles of distinct cells, so a round is a product of commuting
  single-trial kernels, each in detailed balance. The offset is drawn independently of
  the state, so the pass kernel is a mixture of such kernels and the uniform hard-sphere
  measure is stationary.
* Overlap candidates come from a Verlet list (all pairs within ``r_nl = D_max + skin``
  of the positions ``s_ref`` at its build). It is rebuilt *before* a pass whenever
  ``2 (max_i |r_i - r_ref,i| + R delta sqrt(d)) + delta sqrt(d) > skin`` (a particle moves
  at most ``R delta sqrt(d)`` per pass), so every particle within ``D_max`` of any trial
  position is listed and the overlap test is exact. The chain therefore does not depend
  on the skin, the list capacity ``K`` or on when the list is rebuilt; a list that would
  overflow ``K`` (or a build cell its capacity ``Mb``) raises a flag and the host reruns
  the block with more capacity, so overflow never changes a trajectory.

Positions are fractional ``s in [0, 1)^d`` in a cubic box of side ``L`` (r = L s).
Randomness: the splitmix64 stream of :func:`random_words` (counter based, so a batch of
samples gives each sample exactly the numbers it would get alone).
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

_GOLDEN = 0x9E3779B97F4A7C15
#: smallest surface gap the growth stage leaves (units of <D>)
GAP_FLOOR = 1e-9


class MCState(NamedTuple):
    """One sample; particle i keeps index i (its trajectory), diameters move with swaps.

    s: (N, d) fractional positions in [0, 1).   D: (N,) current diameters.
    lab: (N,) int32 index of the input diameter a particle carries (swaps exchange it).
    L: () box side.   delta: () displacement half-width (real units).
    rng: (2,) uint64 [seed word, counter] of the splitmix64 stream.
    counts: (5,) int64 [disp trials, disp accepted, swap trials, swap accepted, list builds].
    nbr: (N, K) int32 Verlet list (N = empty slot).   s_ref: (N, d) positions at its build.
    far: () upper bound of max_i |r_i - r_ref,i| (real units; a running max).
    skin: () skin of the current list (it holds all pairs closer than D_max + skin at s_ref).
    u: (N, d) unwrapped displacement since the start (real units; r(t) - r(0)).
    overflow: () bool, a list build exceeded K or Mb (the host must rerun with more).
    """

    s: jnp.ndarray
    D: jnp.ndarray
    lab: jnp.ndarray
    L: jnp.ndarray
    delta: jnp.ndarray
    rng: jnp.ndarray
    counts: jnp.ndarray
    nbr: jnp.ndarray
    s_ref: jnp.ndarray
    far: jnp.ndarray
    skin: jnp.ndarray
    u: jnp.ndarray
    overflow: jnp.ndarray


class Geometry(NamedTuple):
    """Static tables (numpy) of the checkerboard: n cells per side, 2^d colours."""

    n: int
    dim: int
    act: np.ndarray  # (2^d, A) flat ids of the active cells of each colour


@lru_cache(maxsize=None)
def geometry(n: int, dim: int) -> Geometry:
    if n < 4 or n % 2:
        raise ValueError(f"cell grid: need an even number >= 4 of cells per side, got {n}")
    coords = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim)
    act = [np.ravel_multi_index(tuple(coords[np.all(coords % 2 == np.array(par), 1)].T), (n,) * dim)
           for par in itertools.product((0, 1), repeat=dim)]
    return Geometry(n, dim, np.stack(act).astype(np.int32))


def splitmix64(x):
    """SplitMix64 finaliser (Steele, Lea, Flood, OOPSLA 2014), uint64 -> uint64.

    Applied to the Weyl sequence ``seed + golden * (counter + i)`` this is the
    SplittableRandom / splitmix64 generator (passes BigCrush); it fuses into its consumers.
    """
    x = (x ^ (x >> 30)) * jnp.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> 27)) * jnp.uint64(0x94D049BB133111EB)
    return x ^ (x >> 31)


def random_words(rng, size: int):
    """(size,) uint64 words of the stream ``rng = [seed, counter]``; returns (words, rng')."""
    i = lax.iota(jnp.uint64, size)
    w = splitmix64(rng[0] + (rng[1] + i) * jnp.uint64(_GOLDEN))
    return w, rng.at[1].add(jnp.uint64(size))


def _unit(w, shift):
    """24 bits of uint64 words -> floats on the symmetric grid (k + 1/2) 2^-24."""
    k = (w >> shift) & jnp.uint64(0xFFFFFF)
    return (k.astype(jnp.float64) + 0.5) * (1.0 / 16777216.0)


def _wrap(x):
    return x - jnp.round(x)


def _flat(ci, n, dim):
    w = jnp.array([n ** (dim - 1 - k) for k in range(dim)], dtype=jnp.int32)
    return jnp.sum(ci * w.reshape((1,) * (ci.ndim - 1) + (dim,)), axis=-1, dtype=jnp.int32)


def _bin(s, off, n, dim):
    o = off.reshape((1,) * (s.ndim - 1) + (dim,))
    ci = jnp.clip(jnp.floor(jnp.mod(s - o, 1.0) * n).astype(jnp.int32), 0, n - 1)
    return _flat(ci, n, dim)


def _cell_lists(c, C):
    """Particles sorted by cell: (order (N,), first (C,) index into order, count (C,))."""
    N = c.shape[0]
    kdt = jnp.int64 if C * N >= 2**31 else jnp.int32
    srt = lax.sort(c.astype(kdt) * N + jnp.arange(N, dtype=kdt))
    cs, order = (srt // N).astype(jnp.int32), (srt % N).astype(jnp.int32)
    ii = jnp.arange(N, dtype=jnp.int32)
    first = jnp.full(C, N, jnp.int32).at[cs].min(ii)
    cnt = jnp.zeros(C, jnp.int32).at[cs].add(1)
    return order, cs, ii, first, cnt


# ----------------------------------------------------------------------------- neighbour list
def build_list(st: MCState, r_nl, skin, *, nb: int, Mb: int, K: int) -> MCState:
    """Verlet list of all pairs closer than ``r_nl = D_max + skin`` (cells of side
    L/nb >= r_nl, nb >= 3, or all pairs with nb = 0; D_max the largest target diameter)."""
    N, dim = st.s.shape
    ii = jnp.arange(N, dtype=jnp.int32)
    if nb == 0:  # small systems: all pairs are candidates
        cand = jnp.broadcast_to(ii[None, :], (N, N))
        cnt = jnp.zeros(1, jnp.int32)
    else:
        C = nb**dim
        ci = jnp.clip(jnp.floor(jnp.mod(st.s, 1.0) * nb).astype(jnp.int32), 0, nb - 1)
        order, cs, ii, first, cnt = _cell_lists(_flat(ci, nb, dim), C)
        slot = ii - first[cs]
        table = jnp.full((C, Mb), N, jnp.int32).at[cs, jnp.where(slot < Mb, slot, Mb)].set(
            order, mode="drop")
        offs = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=dim)), jnp.int32)
        ncell = _flat(jnp.mod(ci[:, None, :] + offs[None, :, :], nb), nb, dim)  # (N, 3^d)
        cand = table[ncell].reshape(N, -1)
    valid = (cand < N) & (cand != ii[:, None])
    dx = _wrap(st.s[:, None, :] - st.s[jnp.minimum(cand, N - 1)]) * st.L
    within = valid & (jnp.sum(dx * dx, axis=-1) < r_nl * r_nl)
    pos = jnp.cumsum(within, axis=1, dtype=jnp.int32) - 1
    col = jnp.where(within & (pos < K), pos, K)
    nbr = jnp.full((N, K), N, jnp.int32).at[ii[:, None], col].set(cand, mode="drop")
    over = (jnp.max(cnt) > Mb) | (jnp.max(pos[:, -1]) + 1 > K)
    return st._replace(nbr=nbr, s_ref=st.s, far=jnp.zeros_like(st.far), skin=skin,
                       overflow=st.overflow | over, counts=st.counts.at[4].add(1))


def needs_build(st: MCState, margin=0.0):
    """The list must be rebuilt before the next trial round: ``2 far + delta sqrt(d) > skin``
    (module docstring); ``margin`` > 0 asks for pairs up to ``D_max + margin`` instead."""
    step = st.delta * np.sqrt(st.s.shape[1])
    return 2.0 * st.far + jnp.maximum(step, margin) > st.skin


def min_gaps(st: MCState):
    """(N,) smallest surface gap h_i = min_j (r_ij - sigma_ij) over the listed pairs."""
    N = st.s.shape[0]
    j = jnp.minimum(st.nbr, N - 1)
    v = st.nbr < N
    dx = _wrap(st.s[:, None, :] - st.s[j]) * st.L
    r = jnp.sqrt(jnp.sum(dx * dx, axis=-1))
    h = r - 0.5 * (st.D[:, None] + st.D[j])
    return jnp.min(jnp.where(v, h, jnp.inf), axis=1)


def pair_scan(st: MCState, hist_dx, nbins: int):
    """Scaled-gap histogram (nbins,) of xi = r/sigma - 1 in bins [k, k+1) hist_dx over
    unordered pairs, and the number of overlapping pairs (r < sigma), from the list."""
    N = st.s.shape[0]
    j = jnp.minimum(st.nbr, N - 1)
    v = st.nbr < N
    dx = _wrap(st.s[:, None, :] - st.s[j]) * st.L
    r2 = jnp.sum(dx * dx, axis=-1)
    sig = 0.5 * (st.D[:, None] + st.D[j])
    xi = jnp.sqrt(r2) / sig - 1.0
    idx = jnp.floor(xi / hist_dx)
    inb = v & (idx >= 0) & (idx < nbins)
    hist = jnp.zeros(nbins, jnp.float64).at[jnp.where(inb, idx, 0).astype(jnp.int32).reshape(-1)].add(
        jnp.where(inb, 0.5, 0.0).reshape(-1))
    n_ov = jnp.sum(jnp.where(v & (r2 < sig * sig), 0.5, 0.0))
    return hist, n_ov



# ----------------------------------------------------------------------------- one pass
class PassPlan(NamedTuple):
    """What a pass fixes before its rounds: per-round random words, cell lists."""

    wt: jnp.ndarray  # (T, A, nw) uint64 trial words, T = 2^d R rounds
    mref: jnp.ndarray  # (T,) int32 reflection parameter of each round's matching
    off: jnp.ndarray  # (d,) grid offset (fractional)
    order: jnp.ndarray  # (N,) particles sorted by cell
    first: jnp.ndarray  # (C,) index into order of each cell's first particle
    cnt: jnp.ndarray  # (C,) occupations


def plan_pass(st: MCState, *, n: int, R: int):
    """Draw the pass's offset and words, bin the particles; returns (plan, state')."""
    N, dim = st.s.shape
    nc, A = geometry(n, dim).act.shape
    T = nc * R
    nw = 1 if dim == 2 else 2
    words, rng = random_words(st.rng, T * A * nw + T + dim)
    wt = words[: T * A * nw].reshape(T, A, nw)
    mref = (words[T * A * nw : T * A * nw + T] % jnp.uint64(A)).astype(jnp.int32)
    off = _unit(words[-dim:], 0) / n
    order, _, _, first, cnt = _cell_lists(_bin(st.s, off, n, dim), n**dim)
    return PassPlan(wt, mref, off, order, first, cnt), st._replace(rng=rng)


def trial_round(st: MCState, plan: PassPlan, t, p_swap, active, *, n: int, R: int) -> MCState:
    """Round ``t`` of the pass (colour t // R): one trial in every active cell.

    Randomness per trial: one 64-bit word in 2D (two 24-bit displacement components, a
    16-bit slot pick, a 16-bit swap flag), two in 3D. Pick and flag probabilities depend
    only on the slot index and the occupation, invariant during the pass, so their tiny
    discretisation bias cancels between a move and its reverse. Requires a valid list
    (:func:`needs_build` false). ``active`` () bool: False makes the round a no-op (a
    finished member of a batch).
    """
    N, dim = st.s.shape
    geo = geometry(n, dim)
    A = geo.act.shape[1]
    cells = jnp.asarray(geo.act)[t // R]
    w, m = plan.wt[t], plan.mref[t]
    ar = jnp.arange(A, dtype=jnp.int32)
    cnt_a = plan.cnt[cells]
    occ = (cnt_a > 0) & active
    partner = jnp.mod(m - ar, A)
    leader = jnp.minimum(ar, partner)
    w0 = w[:, 0]
    flag = (w0[leader] & jnp.uint64(0xFFFF)).astype(jnp.float64) < p_swap * 65536.0
    flag = flag & (partner != ar) & occ & occ[partner]
    pick = (((w0 >> 16) & jnp.uint64(0xFFFF)).astype(jnp.float64) + 0.5) * (1.0 / 65536.0)
    slot = jnp.minimum(jnp.floor(pick * cnt_a.astype(jnp.float64)).astype(jnp.int32),
                       jnp.maximum(cnt_a - 1, 0))
    i = plan.order[jnp.minimum(plan.first[cells] + slot, N - 1)]
    if dim == 2:
        e = jnp.stack([_unit(w0, 32), _unit(w0, 40)], axis=-1)
    else:
        w1 = w[:, 1]
        e = jnp.stack([_unit(w1, 0), _unit(w1, 24), _unit(w0, 32)], axis=-1)
    disp = jnp.where(flag[:, None], 0.0, (2.0 * e - 1.0) * st.delta)
    s_i, D_i = st.s[i], st.D[i]
    D_new = jnp.where(flag, D_i[partner], D_i)
    s_new = jnp.mod(s_i + disp / st.L, 1.0)
    ok = occ & (_bin(s_new, plan.off, n, dim) == cells)
    nbj = st.nbr[i]
    j = jnp.minimum(nbj, N - 1)
    dx = _wrap(s_new[:, None, :] - st.s[j]) * st.L
    sig = 0.5 * (D_new[:, None] + st.D[j])
    ok = ok & ~jnp.any((nbj < N) & (jnp.sum(dx * dx, axis=-1) < sig * sig), axis=1)
    acc = jnp.where(flag, ok & ok[partner], ok)
    tgt = jnp.where(acc, i, N)
    tsw = jnp.where(acc & flag, i, N)
    dref = _wrap(s_new - st.s_ref[i]) * st.L
    far = jnp.maximum(st.far, jnp.sqrt(jnp.max(jnp.where(acc, jnp.sum(dref * dref, -1), 0.0))))
    disp_try = occ & ~flag
    lead = flag & (leader == ar)
    dc = jnp.stack([jnp.sum(x, dtype=jnp.int64) for x in
                    (disp_try, disp_try & acc, lead, lead & acc, jnp.zeros((), bool))])
    return st._replace(
        s=st.s.at[tgt].set(s_new, mode="drop"),
        D=st.D.at[tsw].set(D_new, mode="drop"),
        lab=st.lab.at[tsw].set(st.lab[i][partner], mode="drop"),
        far=far, counts=st.counts + dc,
    )
