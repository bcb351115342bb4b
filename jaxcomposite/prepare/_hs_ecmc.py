"""Compiled host kernel of the event-chain + swap sampler (private; driver in ``_hs_fast.py``).

Configuration: N hard disks (d = 2) or spheres (d = 3) in the periodic unit cube, fractional
positions ``s in [0, 1)^d``, diameters ``Ds = D / L`` in box units (a cubic box of side L),
hard-core contact distance ``sigma_ij = (1 + EPS_CONTACT) (Ds_i + Ds_j) / 2``. The target
measure is uniform over non-overlapping configurations (``r_ij >= sigma_ij`` for all pairs)
and over the permutations of the N diameters among the particles (the swap ensemble of
Berthier, Coslovich, Ninarello, Ozawa, PRL 116, 238002 (2016)).

Moves (each one is a Markov kernel that leaves that measure invariant, so does any sequence):

* **Event chain** (straight, irreversible ECMC; Bernard, Krauth, Wilson, PRE 80, 056704
  (2009)): pick a particle uniformly and an axis ``k`` uniformly, lifting direction ``+e_k``.
  The active particle moves along ``+e_k`` until it touches another particle ``j``
  (displacement ``l_j = b_par - sqrt(sigma_ij^2 - b_perp^2)`` for ``b = r_j - r_i``,
  ``b_par > 0``, ``|b_perp| < sigma_ij``); ``j`` becomes the active particle (lifting) and
  continues; the chain stops when the displacements add up to ``ell``. Rejection free. The
  straight, one-direction chain satisfies *global* balance in the lifted space (position,
  active particle, direction), and a chain of fixed total length started from a uniformly
  chosen particle leaves the uniform measure on configurations invariant (BKW 2009 §III;
  Michel, Kapfer, Krauth, J. Chem. Phys. 140, 054116 (2014)). Unlike a local move it is not
  reversible: only ``+e_k`` moves, so the centre of mass drifts (observables remove it).
* **Local displacement** (Metropolis 1953): ``s_i -> s_i + delta u / L``, ``u ~ U[-1, 1]^d``,
  accepted iff overlap free. Detailed balance (symmetric proposal, acceptance 0 or 1).
* **Swap**: particle ``i`` uniformly, a partner ``j`` either uniformly among the others
  (``window = 0``, or with probability ``p_uni``) or as the holder of the diameter of rank
  ``rank_i + m``, ``m`` uniform in ``{-w..-1, 1..w}`` (``window = w``; a rank outside
  ``0..N-1`` is a rejected trial), then
  ``i`` and ``j`` exchange diameters iff both are overlap free with their new ones (the pair
  ``i, j`` itself keeps its ``sigma_ij``). The proposal is symmetric (``i -> j`` and
  ``j -> i`` have the same probability), so swaps satisfy detailed balance.

Balance of the whole sampler: a cycle (one chain, then swap trials; or one local / swap
trial) is a product of kernels each leaving the target measure invariant, so the chain
satisfies global balance (not detailed balance: the event chains are irreversible). Test:
``tests/test_hs_sampler.py`` compares the stationary distribution of a pair distance and
of the size one particle carries, on 4 disks of 3 sizes, with direct rejection sampling
(uniform positions and permutations, overlaps rejected), and checks that the comparison
fails for disks 4 % too small.

``EPS_CONTACT`` (1e-12) makes the sampled system hard disks of diameters ``(1 + 1e-12) D``:
a chain stops a particle at contact up to round-off, and the margin keeps every such pair
strictly non-overlapping at the true diameters.

Candidates come from a cell list of side ``a = 1 / nc >= max(sigma)``: the ``3^d`` cells
around the active particle's cell hold every particle within ``sigma_max`` of any point that
lies less than ``a - sigma_max`` past that cell along the chain's axis. A chain step is capped
there, at ``(far face of the cell - s_i,k) + a - sigma_max`` (and at ``1/2 - sigma_max``, so a
partner within reach is ahead in minimum image); then the candidates are re-read, so no
collision is missed. The cap is at least ``a - sigma_max`` and about one per cell crossed: a
box whose side is barely a multiple of ``sigma_max`` (``a - sigma_max`` << the free path)
does not split every flight into many capped steps. With ``nc >= 4`` the column of cells
behind the active particle along ``k`` is not read: every particle there is behind it in
minimum image (``b_par < 0``, exactly, since ``cell_of`` is monotone), so the chain is the
same bit for bit, from 2/3 of the candidates in 2D and 3D.

Randomness: the counter-based splitmix64 stream ``word_k = mix(seed + golden (counter + k))``
(Steele, Lea, Flood, OOPSLA 2014), the same stream as the JAX kernel: the chain's state is
(positions, diameter labels, ``[seed, counter]``) and any run continues exactly from it.
All functions are numba ``njit(nogil=True)``: independent chains run in parallel threads.
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: relative enlargement of every contact distance (see the module docstring)
EPS_CONTACT = 1e-12
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE = np.uint64(1)
_jit = nb.njit(cache=True, nogil=True, fastmath=False)

# counts: [chain steps, chains, swap trials, swap accepted, disp trials, disp accepted]
N_COUNTS = 6


@_jit
def next_word(rng):
    """Next uint64 of the stream ``rng = [seed, counter]`` (counter advanced in place)."""
    x = rng[0] + (rng[1]) * _GOLDEN
    rng[1] += _ONE
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@_jit
def uniform(rng):
    """Float in (0, 1) from 53 bits: (k + 1/2) 2^-53."""
    return ((next_word(rng) >> _S11) + 0.5) * (1.0 / 9007199254740992.0)


@_jit
def randint(rng, n):
    """Integer uniform in 0..n-1 (n << 2^53, so the bias is below 1e-12)."""
    k = int(uniform(rng) * n)
    return min(k, n - 1)


@_jit
def _mic(b):
    """Minimum image of a fractional difference b in (-1, 1) (no floor call)."""
    if b > 0.5:
        return b - 1.0
    if b < -0.5:
        return b + 1.0
    return b


@_jit
def cell_of(s_i, nc):
    """Flat cell index of fractional position ``s_i`` (d,) on an nc^d grid."""
    c = 0
    for k in range(s_i.shape[0] - 1, -1, -1):
        ck = min(int(s_i[k] * nc), nc - 1)
        c = c * nc + ck
    return c


@_jit
def build_cells(s, nc, cap, cell, slot, members, count):
    """Fill the cell list of positions ``s`` (N, d): ``cell`` (N,), ``slot`` (N,), ``members``
    (nc^d, cap), ``count`` (nc^d,). Returns False if a cell would exceed ``cap``."""
    count[:] = 0
    for i in range(s.shape[0]):
        c = cell_of(s[i], nc)
        if count[c] >= cap:
            return False
        cell[i] = c
        slot[i] = count[c]
        members[c, count[c]] = i
        count[c] += 1
    return True


@_jit
def move_cell(i, c_new, cell, slot, members, count):
    """Move particle ``i`` to cell ``c_new`` (O(1): the last member fills its slot).
    Returns False on capacity overflow (``members`` too narrow)."""
    c_old = cell[i]
    if c_new == c_old:
        return True
    if count[c_new] >= members.shape[1]:
        return False
    last = members[c_old, count[c_old] - 1]
    members[c_old, slot[i]] = last
    slot[last] = slot[i]
    count[c_old] -= 1
    members[c_new, count[c_new]] = i
    slot[i] = count[c_new]
    count[c_new] += 1
    cell[i] = c_new
    return True


def neighbour_table(nc: int, dim: int) -> np.ndarray:
    """(nc^d, 3^d) int64 flat indices of the 3^d cells around each cell (periodic; host)."""
    grid = np.stack(np.meshgrid(*[np.arange(nc)] * dim, indexing="ij"), -1).reshape(-1, dim)
    offs = np.stack(np.meshgrid(*[np.arange(-1, 2)] * dim, indexing="ij"), -1).reshape(-1, dim)
    w = nc ** np.arange(dim)  # flat index = sum_k c_k nc^k (as in cell_of)
    table = np.empty((nc**dim, len(offs)), np.int64)
    table[grid @ w] = np.mod(grid[:, None, :] + offs[None, :, :], nc) @ w
    return table


@_jit
def overlaps(p, s_p, d_p, skip, s, Ds, nbrc, nc, members, count):
    """True if a particle of diameter ``d_p`` at ``s_p`` overlaps any particle other than
    ``p`` and ``skip`` (contact distance ``(1 + EPS_CONTACT) (d_p + Ds_j) / 2``)."""
    dim = s.shape[1]
    c = cell_of(s_p, nc)
    f = 0.5 * (1.0 + EPS_CONTACT)
    for o in range(nbrc.shape[1]):
        cc = nbrc[c, o]
        for m in range(count[cc]):
            j = members[cc, m]
            if j == p or j == skip:
                continue
            r2 = 0.0
            for k in range(dim):
                b = s[j, k] - s_p[k]
                b = _mic(b)
                r2 += b * b
            sig = f * (d_p + Ds[j])
            if r2 < sig * sig:
                return True
    return False


@_jit
def event_chain(i, k, ell, s, Ds, u, nbrc, nc, sig_max, cell, slot, members, count, cnt):
    """One straight event chain of total displacement ``ell`` (box units) along ``+e_k``
    started by particle ``i`` (module docstring). Updates s, u, the cell list and
    ``cnt[0]`` (chain steps: collisions and capped steps), ``cnt[1]`` (chains).
    Returns False on a cell-capacity overflow (the state is then invalid)."""
    dim = s.shape[1]
    a = 1.0 / nc
    margin = a - sig_max  # >= 0: how far past its cell a step may reach (module docstring)
    half = 0.5 - sig_max  # every candidate ahead within reach is ahead in minimum image
    f = 0.5 * (1.0 + EPS_CONTACT)
    # the cells one column behind along k (offset -1 on axis k of neighbour_table's order)
    # hold only particles behind the active one when nc >= 4: they are not read
    stride = 1
    for _q in range(dim - 1 - k):
        stride *= 3
    behind = nc >= 4
    rem = ell
    while rem > 0.0:
        edge = (min(int(s[i, k] * nc), nc - 1) + 1) * a - s[i, k]  # to the cell's far face
        # smallest raw collision distance so far (may be ~ -1e-16 at contact)
        best = min(rem, edge + margin, half)
        hit = -1
        c = cell[i]
        for o in range(nbrc.shape[1]):
            if behind and (o // stride) % 3 == 0:
                continue
            cc = nbrc[c, o]
            for m in range(count[cc]):
                j = members[cc, m]
                if j == i:
                    continue
                bpar = s[j, k] - s[i, k]
                bpar = _mic(bpar)
                if bpar <= 0.0:
                    continue
                perp2 = 0.0
                for q in range(dim):
                    if q != k:
                        b = s[j, q] - s[i, q]
                        b = _mic(b)
                        perp2 += b * b
                sig = f * (Ds[i] + Ds[j])
                h2 = sig * sig - perp2
                if h2 <= 0.0:
                    continue
                lj = bpar - np.sqrt(h2)
                if lj < best:  # the raw minimum: the result does not depend on the order
                    best = lj
                    hit = j
        lam = max(best, 0.0)
        if lam > 0.0:
            x = s[i, k] + lam
            s[i, k] = x - 1.0 if x >= 1.0 else x
            u[i, k] += lam
            if not move_cell(i, cell_of(s[i], nc), cell, slot, members, count):
                return False
        rem -= lam
        cnt[0] += 1
        if hit >= 0:
            i = hit
    cnt[1] += 1
    return True


@_jit
def swap_trial(rng, window, p_uni, s, Ds, lab, rank, holder, nbrc, nc, members, count, cnt):
    """One swap trial (module docstring): ``window = 0`` uniform partner, else a partner
    within ``window`` ranks of the diameter order, or with probability ``p_uni`` a uniform
    one (a mixture of symmetric proposals is symmetric). Updates Ds, lab, rank, holder,
    cnt[2:4]."""
    N = s.shape[0]
    i = randint(rng, N)
    cnt[2] += 1
    if window == 0 or (p_uni > 0.0 and uniform(rng) < p_uni):
        j = randint(rng, N - 1)
        if j >= i:
            j += 1
    else:
        m = randint(rng, 2 * window)
        r = rank[i] + (m - window if m < window else m - window + 1)
        if r < 0 or r >= N:
            return
        j = holder[r]
    di, dj = Ds[i], Ds[j]
    if overlaps(i, s[i], dj, j, s, Ds, nbrc, nc, members, count):
        return
    if overlaps(j, s[j], di, i, s, Ds, nbrc, nc, members, count):
        return
    Ds[i], Ds[j] = dj, di
    lab[i], lab[j] = lab[j], lab[i]
    rank[i], rank[j] = rank[j], rank[i]
    holder[rank[i]] = i
    holder[rank[j]] = j
    cnt[3] += 1


@_jit
def displacement_trial(rng, dl, s, Ds, u, nbrc, nc, cell, slot, members, count, cnt, tmp):
    """One local trial ``s_i -> s_i + dl (2 U - 1)`` per axis (box units), accepted iff
    overlap free. Updates s, u, the cell list, cnt[4:6]. Returns False on overflow."""
    N, dim = s.shape
    i = randint(rng, N)
    cnt[4] += 1
    for k in range(dim):
        x = s[i, k] + dl * (2.0 * uniform(rng) - 1.0)
        tmp[k] = x - np.floor(x)
        tmp[dim + k] = x - s[i, k]
    if overlaps(i, tmp[:dim], Ds[i], -1, s, Ds, nbrc, nc, members, count):
        return True
    for k in range(dim):
        s[i, k] = min(tmp[k], np.nextafter(1.0, 0.0))
        u[i, k] += tmp[dim + k]
    cnt[5] += 1
    return move_cell(i, cell_of(s[i], nc), cell, slot, members, count)


@_jit
def run_cycles(n_cycles, mode, ell, n_swap, p_swap, window, p_uni, dl, s, Ds, lab, rank,
               holder, u, rng, nbrc, nc, sig_max, cell, slot, members, count, cnt):
    """``n_cycles`` cycles of the sampler. mode 0 (event chain): a cycle is one chain of
    length ``ell`` from a uniform particle along a uniform axis, then ``n_swap`` swap
    trials. mode 1 (local): a cycle is one trial, a swap with probability ``p_swap``, else
    a displacement of half-width ``dl``. Returns False on a cell overflow (internal)."""
    N, dim = s.shape
    tmp = np.empty(2 * dim)
    for _ in range(n_cycles):
        if mode == 0:
            i = randint(rng, N)
            k = randint(rng, dim)
            if not event_chain(i, k, ell, s, Ds, u, nbrc, nc, sig_max, cell, slot, members,
                               count, cnt):
                return False
            for _q in range(n_swap):
                swap_trial(rng, window, p_uni, s, Ds, lab, rank, holder, nbrc, nc, members,
                           count, cnt)
        elif uniform(rng) < p_swap:
            swap_trial(rng, window, p_uni, s, Ds, lab, rank, holder, nbrc, nc, members, count,
                       cnt)
        elif not displacement_trial(rng, dl, s, Ds, u, nbrc, nc, cell, slot, members, count,
                                    cnt, tmp):
            return False
    return True


@_jit
def min_gaps(s, Ds, nbrc, nc, members, count, h_cap, h):
    """(N,) smallest surface gap ``h_i = min_j (r_ij - (Ds_i + Ds_j)/2)`` over the cell
    neighbours, capped at ``h_cap`` (box units), written to ``h``."""
    N, dim = s.shape
    for i in range(N):
        best = h_cap
        c = cell_of(s[i], nc)
        for o in range(nbrc.shape[1]):
            cc = nbrc[c, o]
            for m in range(count[cc]):
                j = members[cc, m]
                if j == i:
                    continue
                r2 = 0.0
                for k in range(dim):
                    b = s[j, k] - s[i, k]
                    b = _mic(b)
                    r2 += b * b
                best = min(best, np.sqrt(r2) - 0.5 * (Ds[i] + Ds[j]))
        h[i] = best
