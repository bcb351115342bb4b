"""Equilibrium polydisperse hard-disk / hard-sphere liquid by swap Monte Carlo (SPEC §4.1).

Algorithm (kernel in :mod:`jaxcomposite.prepare._hs_moves`, all JAX):

* Moves: uniform displacements in a cube of half-width ``delta`` and swap moves that
  exchange the diameters of two particles (Berthier, Coslovich, Ninarello, Ozawa, PRL 116,
  238002 (2016)); the fraction of swap trials is ``swap_fraction``.
* Parallelism with detailed balance: checkerboard cell decomposition as in HOOMD-blue
  HPMC (Anderson, Irrgang, Glotzer, Comput. Phys. Commun. 197, 235 (2016)): cells of side
  >= D_max, 2^d colours, one trial per active cell at a time, moves leaving the cell
  rejected, swap partners in two active cells of the same colour, random grid offset each
  pass. See the kernel docstring for the detailed-balance argument.
* Reaching phi_eq: the box is fixed at its final size (:func:`cell_for_phi`); particles
  start on a lattice with all diameters scaled by lam0 < 1 and, interleaved with swap-MC
  passes, all grow together, D_i = lam D_i^target, lam <- lam (1 + alpha h_min / D_max)
  after each pass (h_min the smallest surface gap, so no overlap can appear; at most a
  factor 1 + ln(1/lam0)/grow_passes per pass). This is a preparation step
  (Lubachevsky-Stillinger-like compression without dynamics, not part of the chain). Then ``n_equil_sweeps`` of MC with the step size tuned to the
  target acceptance, then ``n_sweeps`` of production with the step frozen.

Pressure (compressibility factor) by virtual compression (Eppenga & Frenkel, Mol. Phys.
52, 1303 (1984)) expressed with the scaled surface gap xi_ij = r_ij / sigma_ij - 1,
sigma_ij = (D_i + D_j)/2, valid for any additive polydisperse mixture:

    Z = beta P / rho = 1 + rho_xi(0+) / (d N),

where rho_xi(xi) is the number of unordered pairs per unit xi (a contact-value estimate:
the gap histogram is fitted with exp(a + b xi + c xi^2) and extrapolated to xi = 0).
Monodisperse check: rho_xi(0) = N rho S_d sigma^d g(sigma) / 2 gives the usual
Z = 1 + 2^(d-1) eta g(sigma) (eta = phi).

Reference EOS for tests: 2D Santos-Yuste-Lopez de Haro (Mol. Phys. 96, 1 (1999)) with
Henderson's monocomponent Z_s (Mol. Phys. 30, 971 (1975)); 3D BMCSL (Boublik, J. Chem.
Phys. 53, 471 (1970); Mansoori et al., J. Chem. Phys. 54, 1523 (1971)).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._hs_moves import MCState, run_block
from ._hs_analysis import (
    compressibility_from_gaps,
    count_overlaps,
    eos_polydisperse,
    pair_correlation,
)
from .sizes import _check_diameters, _check_dim, cell_for_phi

__all__ = [
    "PHI_EQ_MAX",
    "HSDiagnostics",
    "compressibility_from_gaps",
    "count_overlaps",
    "eos_polydisperse",
    "hard_sphere_liquid",
    "pair_correlation",
]

#: Exclusive upper bounds for phi_eq: monodisperse close packing (hexagonal 2D pi/sqrt(12),
#: fcc 3D pi/sqrt(18)). A polydisperse *fluid* cannot be prepared near them in practice;
#: the growth stage raises RuntimeError if phi_eq is not reached.
PHI_EQ_MAX = {2: math.pi / math.sqrt(12.0), 3: math.pi / math.sqrt(18.0)}


class HSDiagnostics(NamedTuple):
    """Diagnostics of :func:`hard_sphere_liquid` (numpy values).

    accept_displacement, accept_swap: production acceptance ratios.
    step_size: frozen displacement half-width delta (units of <D>).
    compressibility: (n_z_blocks,) Z = beta P / rho per production block.
    sweeps: (n_rec,) production time in sweeps (trial moves / N) at each record.
    msd: (n_rec,) mean-squared displacement <|dr - dr_com|^2> (units <D>^2).
    fs: (n_rec,) self-intermediate scattering F_s(k, t) = < cos(k . (dr_i - dr_com)) >,
        k = 2 pi / <D> along each axis, averaged over particles and axes.
    tau_alpha_sweeps: first time F_s < 1/e (linear interpolation; nan if never).
    n_overlaps: exact overlap count of the final configuration (0).
    trial_moves: all trial moves of the call (growth + equilibration + production).
    wall_seconds: wall time of the call (includes compilation).
    moves_per_second: production trial moves per wall second (no compilation).
    z_mean, z_err: mean of ``compressibility`` and its standard error.
    n_grow_sweeps, n_equil_sweeps: sweeps spent growing and equilibrating.
    n_skipped_passes: passes discarded because a cell exceeded its capacity.
    gap_hist: (nbins,) production scaled-gap histogram summed over measurements;
    gap_dx: its bin width; n_gap_configs: number of measured configurations.
    snapshots: (n_snapshots, N, d) production configurations (positions ordered like
        ``diameters``), empty if not requested.
    phase_seconds: wall seconds of (growth incl. compilation, equilibration, production).
    moves_per_cpu_second: production trial moves per second of process CPU time.
    """

    accept_displacement: float
    accept_swap: float
    step_size: float
    compressibility: np.ndarray
    sweeps: np.ndarray
    msd: np.ndarray
    fs: np.ndarray
    tau_alpha_sweeps: float
    n_overlaps: int
    trial_moves: int
    wall_seconds: float
    moves_per_second: float
    z_mean: float
    z_err: float
    n_grow_sweeps: float
    n_equil_sweeps: float
    n_skipped_passes: int
    gap_hist: np.ndarray
    gap_dx: float
    n_gap_configs: int
    snapshots: np.ndarray
    phase_seconds: np.ndarray | None = None
    moves_per_cpu_second: float = float("nan")


# ----------------------------------------------------------------------------- driver


def _validate(seed, diameters, phi_eq, dim, n_sweeps, swap_fraction):
    d = _check_dim(dim)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    D = _check_diameters(diameters)
    p = float(phi_eq)
    if not math.isfinite(p) or not (0.0 < p < PHI_EQ_MAX[d]):
        raise ValueError(f"phi_eq: must lie in (0, {PHI_EQ_MAX[d]:.4f}) for dim={d}, got {phi_eq!r}")
    if isinstance(n_sweeps, bool) or not isinstance(n_sweeps, (int, np.integer)) or n_sweeps < 1:
        raise ValueError(f"n_sweeps: must be an integer >= 1, got {n_sweeps!r}")
    q = float(swap_fraction)
    if not (0.0 <= q < 1.0):
        raise ValueError(f"swap_fraction: must lie in [0, 1), got {swap_fraction!r}")
    L = cell_for_phi(D, p, d)[0, 0]
    n = int(math.floor(L / D.max() * (1 - 1e-12)))
    n -= n % 2
    if n < 4:
        raise ValueError(
            f"diameters: N={len(D)} is too small at phi_eq={p} in {d}D: the box side L={L:.3f} "
            f"must hold >= 4 cells of side D_max={D.max():.3f} (use more particles)"
        )
    return d, D, p, q, L, n


def _lattice(N, d, rng):
    m = int(math.ceil(N ** (1.0 / d) - 1e-9))
    g = np.stack(np.meshgrid(*[np.arange(m)] * d, indexing="ij"), -1).reshape(-1, d)
    g = g[rng.permutation(len(g))[:N]]
    return (g + 0.5) / m, m


def _tau(sweeps, fs):
    below = np.nonzero(fs < np.exp(-1.0))[0]
    if len(below) == 0:
        return float("nan")
    k = below[0]
    if k == 0:
        return float(sweeps[0])
    t0, t1, f0, f1 = sweeps[k - 1], sweeps[k], fs[k - 1], fs[k]
    return float(t0 + (np.exp(-1.0) - f0) * (t1 - t0) / (f1 - f0))


def hard_sphere_liquid(
    seed: int,
    diameters,
    phi_eq: float,
    dim: int,
    *,
    n_sweeps: int = 2000,
    swap_fraction: float = 0.2,
    progress: bool = False,
    n_equil_sweeps: int | None = None,
    grow_sweeps: int = 200,
    max_grow_sweeps: int = 200_000,
    growth_alpha: float = 0.5,
    target_accept: float = 0.35,
    record_every: int | None = None,
    n_z_blocks: int = 10,
    n_snapshots: int = 0,
    rounds: int | None = None,
    max_occupancy: int | None = None,
    nbins: int = 24,
) -> tuple[np.ndarray, np.ndarray, HSDiagnostics]:
    """Equilibrium hard-sphere (d=3) / hard-disk (d=2) fluid at packing fraction phi_eq.

    Args:
        seed: non-negative integer (lattice, JAX PRNG); same seed, same result.
        diameters: (N,) diameters (e.g. :func:`sample_diameters`; mean 1 is the unit).
        phi_eq: packing fraction in (0, PHI_EQ_MAX[dim]).
        dim: 2 or 3.
        n_sweeps: production sweeps (1 sweep = N trial moves, counted exactly).
        swap_fraction: probability that a trial is (part of) a swap, in [0, 1).
        progress: tqdm bar on stderr.
        n_equil_sweeps: tuned-step equilibration after growth (default n_sweeps // 2).
        grow_sweeps: fastest growth lam0 -> 1 allowed, in sweeps (more: gentler).
        max_grow_sweeps: give up (RuntimeError) if phi_eq is not reached by then.
        growth_alpha: fraction of the smallest scaled gap closed per pass (< 1).
        target_accept: displacement acceptance targeted while tuning delta.
        record_every: passes between F_s / MSD records (default ~ n_sweeps / 200).
        n_z_blocks: blocks over which Z is estimated (``compressibility``).
        n_snapshots: production configurations to keep in the diagnostics.
        rounds: trials per cell per colour per pass (default ~ mean cell occupation).
        max_occupancy: slots per cell M (default from the occupation statistics).
        nbins: bins of the scaled-gap histogram.
    Returns:
        positions (N, d) in [0, L)^d with positions[i] carrying diameters[i],
        cell (d, d) = L I with phi = phi_eq, and :class:`HSDiagnostics`.
    Raises:
        ValueError: bad input (before any work).  RuntimeError: phi_eq not reached.
    """
    d, D, phi, q, L, n = _validate(seed, diameters, phi_eq, dim, n_sweeps, swap_fraction)
    t_start = time.perf_counter()
    N = len(D)
    n_equil = n_sweeps // 2 if n_equil_sweeps is None else int(n_equil_sweeps)
    mean_occ = N / n**d
    R = int(rounds) if rounds is not None else max(1, int(round(mean_occ)))
    M = int(max_occupancy) if max_occupancy is not None else int(math.ceil(mean_occ + 3.0 * math.sqrt(mean_occ))) + 1
    rng = np.random.default_rng(int(seed))
    s0, m = _lattice(N, d, rng)
    lam0 = min(1.0, 0.999 * (L / m) / D.max())
    perm = rng.permutation(N)  # particle i carries diameter label perm[i]
    z_ref = eos_polydisperse(phi, D, d)
    dx = 2.5 / (d * max(z_ref, 1.0)) / nbins
    Dtab = jnp.asarray(D)
    st = MCState(
        s=jnp.asarray(s0), D=jnp.asarray(lam0 * D[perm]), lab=jnp.asarray(perm, jnp.int32),
        L=jnp.asarray(L, jnp.float64), delta=jnp.asarray(0.1 * L / n, jnp.float64),
        lam=jnp.asarray(lam0, jnp.float64),
        rng=jnp.asarray([_seed_word(int(seed)), 0], jnp.uint64), counts=jnp.zeros(5, jnp.int64),
    )
    st = jax.device_put(st)
    kw = dict(n=n, dim=d, M=M, R=R, nbins=nbins)
    f64 = np.float64

    def block(st, n_pass, grow, adapt, p_swap, lam_rate=0.0, measure=True):
        return run_block(st, np.int32(n_pass - 1), f64(p_swap), np.bool_(grow), np.bool_(adapt),
                         f64(lam_rate), f64(target_accept), f64(growth_alpha), f64(dx), Dtab,
                         np.bool_(measure), **kw)

    def moves(st):
        c = np.asarray(st.counts)
        return int(c[0] + c[2])

    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=n_equil + n_sweeps, unit="sweep", desc="hard spheres: grow")

    # 1. growth from the lattice to phi_eq
    passes_per_sweep = max(1, round(N / max(1, moves_per_pass_estimate(N, n, d, R))))
    lam_rate = math.log(1.0 / lam0) / max(1, grow_sweeps * passes_per_sweep)  # max growth/pass
    blk = 20
    grown = False
    while moves(st) < max_grow_sweeps * N:
        st, out = block(st, blk, True, True, q, lam_rate)
        if int(out.n_overlaps) != 0:
            raise RuntimeError("hard_sphere_liquid: overlap detected during growth (internal error)")
        if int(out.n_grown) == N:
            grown = True
            break
    if not grown:
        raise RuntimeError(
            f"phi_eq={phi}: growth did not reach the target within max_grow_sweeps="
            f"{max_grow_sweeps} sweeps (too dense for this N / polydispersity?)"
        )
    n_grow = moves(st) / N
    t_grown = time.perf_counter()
    # 2. equilibration with step-size tuning
    if bar is not None:
        bar.set_description("hard spheres: equilibrate")
    m0 = moves(st)
    while moves(st) - m0 < n_equil * N:
        st, out = block(st, blk, False, True, q, measure=False)
        if bar is not None:
            bar.n = min(n_equil, (moves(st) - m0) // N)
            bar.refresh()
    n_eq_done = (moves(st) - m0) / N
    # 3. production with frozen step
    if bar is not None:
        bar.set_description("hard spheres: production")
    delta = float(st.delta)
    bound = max(1, int(0.4 * L / (R * delta * math.sqrt(d))))  # displacement per block < L/2
    if record_every is None:
        record_every = max(1, int(n_sweeps * passes_per_sweep / 200))
    b = max(1, min(int(record_every), bound))
    c0 = np.asarray(st.counts).copy()
    s_prev = np.asarray(st.s)
    u = np.zeros((N, d))
    kvec = 2.0 * np.pi / float(D.mean())
    rec_sweeps, rec_msd, rec_fs, z_hists, snaps = [], [], [], [], []
    hist_tot = np.zeros(nbins)
    n_cfg = 0
    t_prod = time.perf_counter()
    cpu_prod = time.process_time()
    target_moves = n_sweeps * N
    snap_at = set(np.linspace(0, target_moves, n_snapshots + 1)[1:].astype(np.int64)) if n_snapshots else set()
    snap_marks = sorted(snap_at)
    z_every = max(1, math.ceil(20 / b))  # a pair scan costs ~2 passes: measure every >= 20
    i_blk = 0
    while True:
        meas = i_blk % z_every == z_every - 1
        i_blk += 1
        st, out = block(st, b, False, False, q, measure=meas)
        s_now = np.asarray(st.s)
        ds = s_now - s_prev
        u += (ds - np.round(ds)) * L
        s_prev = s_now
        if meas:
            hist = np.asarray(out.hist)
            if int(out.n_overlaps) != 0:
                raise RuntimeError("hard_sphere_liquid: overlap detected (internal error)")
            hist_tot += hist
            z_hists.append(hist)
            n_cfg += 1
        done = moves(st) - int(c0[0] + c0[2])
        du = u - u.mean(axis=0)
        rec_sweeps.append(done / N)
        rec_msd.append(float(np.mean(np.sum(du * du, axis=1))))
        rec_fs.append(float(np.mean(np.cos(kvec * du))))
        while snap_marks and done >= snap_marks[0]:
            snap_marks.pop(0)
            snaps.append(_ordered(st, L))
        if bar is not None:
            bar.n = min(n_equil + n_sweeps, int(n_equil + done // N))
            bar.refresh()
        if done >= target_moves:
            break
    jax.block_until_ready(st)
    t_end = time.perf_counter()
    cpu_end = time.process_time()
    if bar is not None:
        bar.close()
    c = np.asarray(st.counts) - c0
    if not z_hists:
        z_hists = [np.asarray(block(st, 1, False, False, q)[1].hist)]
        n_cfg = 1
    zh = np.array_split(np.array(z_hists), max(1, min(n_z_blocks, len(z_hists))))
    zs = np.array([compressibility_from_gaps(h.sum(0), dx, N, d, len(h)) for h in zh])
    pos = _ordered(st, L)
    sweeps_a, fs_a = np.array(rec_sweeps), np.array(rec_fs)
    total = int(np.asarray(st.counts)[0] + np.asarray(st.counts)[2])
    diag = HSDiagnostics(
        accept_displacement=float(c[1] / max(c[0], 1)),
        accept_swap=float(c[3] / max(c[2], 1)),
        step_size=delta,
        compressibility=zs,
        sweeps=sweeps_a,
        msd=np.array(rec_msd),
        fs=fs_a,
        tau_alpha_sweeps=_tau(sweeps_a, fs_a),
        n_overlaps=count_overlaps(pos, D, np.eye(d) * L),
        trial_moves=total,
        wall_seconds=time.perf_counter() - t_start,
        moves_per_second=float((c[0] + c[2]) / (t_end - t_prod)),
        z_mean=float(np.mean(zs)),
        z_err=float(np.std(zs, ddof=1) / np.sqrt(len(zs))) if len(zs) > 1 else float("nan"),
        n_grow_sweeps=float(n_grow),
        n_equil_sweeps=float(n_eq_done),
        n_skipped_passes=int(np.asarray(st.counts)[4]),
        gap_hist=hist_tot,
        gap_dx=float(dx),
        n_gap_configs=n_cfg,
        snapshots=np.array(snaps) if snaps else np.zeros((0, N, d)),
        phase_seconds=np.array([t_grown - t_start, t_prod - t_grown, t_end - t_prod]),
        moves_per_cpu_second=float((c[0] + c[2]) / max(cpu_end - cpu_prod, 1e-9)),
    )
    return pos, np.eye(d) * L, diag


def _seed_word(seed: int) -> int:
    """splitmix64 of the seed (host side) as the stream's seed word."""
    m = (1 << 64) - 1
    z = (seed * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & m
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
    return z ^ (z >> 31)


def moves_per_pass_estimate(N: int, n: int, d: int, R: int) -> float:
    """Expected trials per pass: every occupied cell tries R times per pass."""
    C = n**d
    return C * (1.0 - math.exp(-N / C)) * R


def _ordered(st: MCState, L: float) -> np.ndarray:
    """Real-space positions reordered so that row k carries input diameter k."""
    s = np.asarray(st.s)
    lab = np.asarray(st.lab)
    out = np.empty_like(s)
    out[lab] = np.mod(s, 1.0) * L
    return out
