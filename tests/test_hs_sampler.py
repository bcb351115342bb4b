"""Event-chain / local swap sampler (jaxcomposite/prepare/_hs_ecmc.py, _hs_fast.py): the
stationary measure on tiny systems against direct rejection sampling, exact continuation
from a chain, threads, overlap-free dense runs, pressure against the reference EOS and the
checkerboard kernel, bad input."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from jaxcomposite.prepare import _hs_fast as hf  # noqa: E402
from jaxcomposite.prepare import (  # noqa: E402
    HSChain,
    count_overlaps,
    eos_polydisperse,
    hard_sphere_liquid,
    hard_sphere_liquids,
)
from jaxcomposite.prepare import packing_fraction, sample_diameters  # noqa: E402

# tiny system: 4 disks of 3 sizes in a periodic box of 3 cells of side > D_max
D4 = np.array([0.8, 1.0, 1.0, 1.25])
L4 = 3.0 * 1.25 * 1.001
EDGES = np.linspace(0.0, 0.5 * L4, 13)


def _observables(pos, lab, L):
    """(distance between the holders of labels 0 and 3, label carried by particle 0)."""
    h = np.empty_like(lab)
    h[lab] = np.arange(len(lab))
    b = pos[h[0]] - pos[h[3]]
    b = b - L * np.round(b / L)
    return np.sqrt(np.sum(b * b, axis=-1)), lab[0]


def _reference(n=400_000, seed=0):
    """Direct sampling: uniform positions and a uniform permutation, overlaps rejected.
    Returns the normalised histograms of r_03 (EDGES) and of particle 0's label."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, L4, (n, 4, 2))
    perm = np.argsort(rng.uniform(size=(n, 4)), axis=1)
    Dp = D4[perm]
    ok = np.ones(n, bool)
    for i in range(4):
        for j in range(i + 1, 4):
            b = x[:, i] - x[:, j]
            b -= L4 * np.round(b / L4)
            ok &= np.sum(b * b, axis=1) >= (0.5 * (Dp[:, i] + Dp[:, j])) ** 2
    x, perm = x[ok], perm[ok]
    h0 = np.argmax(perm == 0, axis=1)
    h3 = np.argmax(perm == 3, axis=1)
    b = x[np.arange(len(x)), h0] - x[np.arange(len(x)), h3]
    b -= L4 * np.round(b / L4)
    r = np.sqrt(np.sum(b * b, axis=1))
    return np.histogram(r, EDGES)[0] / len(r), np.bincount(perm[:, 0], minlength=4) / len(r)


@pytest.fixture(scope="module")
def reference():
    return _reference()


def _mcmc(opts, n_batches=20, per_batch=4000, stride=2, scale=1.0):
    """Histograms of the same observables from one long chain, per batch (batch means);
    ``scale`` multiplies the diameters the chain uses (not those of the reference)."""
    o = hf.check_options(opts)
    s0 = np.array([[0.1, 0.1], [0.6, 0.1], [0.1, 0.6], [0.6, 0.6]])
    w = hf.Work(s0, scale * D4, np.arange(4), scale * D4, L4, np.array([12345, 0], np.uint64))
    w.advance(2000, o, 0.5)
    hr, hl = np.zeros((n_batches, len(EDGES) - 1)), np.zeros((n_batches, 4))
    for b in range(n_batches):
        rs, ls = np.empty(per_batch), np.empty(per_batch, int)
        for t in range(per_batch):
            w.advance(stride, o, 0.5)
            rs[t], ls[t] = _observables(w.s * L4, w.lab, L4)
        hr[b] = np.histogram(rs, EDGES)[0] / per_batch
        hl[b] = np.bincount(ls, minlength=4) / per_batch
    return hr, hl


@pytest.mark.slow  # statistical or long chains
@pytest.mark.parametrize("opts", [
    dict(mode="ecmc", chain_length=0.7, swaps_per_chain=1, swap_window=1),
    dict(mode="ecmc", chain_length=2.5, swaps_per_chain=2, swap_window=0),
    dict(mode="local", p_swap=0.3, swap_window=2),
    dict(mode="ecmc", chain_length=1.5, swaps_per_chain=2, swap_window=1, swap_uniform=0.3),
])
def test_stationary_measure_matches_direct_sampling(reference, opts):
    """Pair distance (a hard-core observable of positions and sizes) and the size a given
    particle carries: batch means within 4.5 standard errors of the direct sampling."""
    ref_r, ref_l = reference
    hr, hl = _mcmc(opts)
    for h, ref in ((hr, ref_r), (hl, ref_l)):
        m = h.mean(0)
        se = h.std(0, ddof=1) / np.sqrt(len(h))
        assert np.all(np.abs(m - ref) < 4.5 * se + 2e-3), (m, ref, se)
    # the hard core is felt: no pair distance below sigma_03, and the reference has mass there
    assert hr.mean(0)[0] == 0.0 and ref_r[EDGES[1:] > 1.1].min() > 0.02


@pytest.mark.slow  # statistical or long chains
def test_measure_check_detects_a_wrong_hard_core(reference):
    """Power of the check above: a chain of disks 4% too small fails it."""
    ref_r, _ = reference
    hr, _ = _mcmc(dict(mode="ecmc", chain_length=0.7, swaps_per_chain=1, swap_window=1),
                  scale=0.96)
    m, se = hr.mean(0), hr.std(0, ddof=1) / np.sqrt(len(hr))
    assert np.any(np.abs(m - ref_r) > 4.5 * se + 2e-3)


ECMC = dict(mode="ecmc", chain_length=2.0, swaps_per_chain=100, events_per_chain=100.0)


@pytest.mark.slow  # statistical or long chains
@pytest.mark.parametrize("opts", [ECMC, dict(mode="local", p_swap=0.2)])
def test_continued_chain_equals_one_long_run(opts):
    """M + M production sweeps in two calls (``start=`` the first call's chain) end where
    one call of 2M sweeps ends, bit for bit, for both modes and a batch on two threads."""
    seeds, N, phi = [3, 5], 64, 0.7
    Ds = [sample_diameters(s, N, 2) for s in seeds]
    M = 50  # M N / (events + swaps per chain) = 16 whole cycles: 2 x 16 == 32
    kw = dict(n_equil_sweeps=20, grow_sweeps=20, record_every=1, sampler="ecmc",
              sampler_options=opts)
    one = hard_sphere_liquids(seeds, Ds, phi, 2, n_sweeps=2 * M, workers=1, **kw)
    first = hard_sphere_liquids(seeds, Ds, phi, 2, n_sweeps=M, workers=2, **kw)
    second = hard_sphere_liquids(seeds, Ds, phi, 2, n_sweeps=M, workers=2,
                                 start=[r[2].chain for r in first], **kw)
    for D, (p1, _, d1), (_, _, da), (p2, c2, db) in zip(Ds, one, first, second, strict=True):
        np.testing.assert_array_equal(p2, p1)
        np.testing.assert_array_equal(db.chain.s, d1.chain.s)
        np.testing.assert_array_equal(db.chain.lab, d1.chain.lab)
        np.testing.assert_array_equal(db.chain.rng, d1.chain.rng)
        assert da.trial_moves + db.trial_moves == d1.trial_moves
        assert db.n_grow_sweeps == 0 and db.n_equil_sweeps == 0  # straight to production
        assert db.n_overlaps == 0 and count_overlaps(p2, D, c2) == 0
    # two chains are different chains (the check above is not vacuous)
    assert not np.array_equal(one[0][2].chain.s, one[1][2].chain.s)


def test_chain_does_not_depend_on_the_cell_grid():
    """The same event chains on three cell grids (side a from ~D_max to a third of the box)
    end at the same positions up to round-off (100 chains: before chaos amplifies it): the
    step cap at the cell's far face plus a - sigma_max (kernel docstring) misses no
    collision, and the caps add few steps on any grid."""
    from jaxcomposite.prepare import _hs_ecmc as ek
    from jaxcomposite.prepare._hs_fast import Work
    D = sample_diameters(2, 256, 2)
    _, cell, dg = hard_sphere_liquid(2, D, 0.80, 2, n_sweeps=20, n_equil_sweeps=20,
                                     sampler="ecmc", sampler_options=ECMC)
    L, ch = float(cell[0, 0]), dg.chain
    ends, steps = [], []
    for nc in (None, 4, 3):
        w = Work(ch.s, D[ch.lab], ch.lab, D, L, ch.rng)
        if nc is not None:
            w.nc, w.nbrc = nc, ek.neighbour_table(nc, 2)
            w.rebuild()
        ok = ek.run_cycles(100, 0, 2.0 / L, 0, 0.0, 0, 0.0, 0.0, w.s, w.Ds, w.lab, w.rank,
                           w.holder, w.u, w.rng, w.nbrc, w.nc, w.sig_max, w.cell, w.slot,
                           w.members, w.count, w.cnt)
        assert ok and count_overlaps(w.positions(), D, cell) == 0
        ends.append(w.u * L)
        steps.append(int(w.cnt[0]))
    for u in ends[1:]:
        np.testing.assert_allclose(u, ends[0], rtol=0, atol=1e-9)
    assert np.abs(ends[0]).max() > 0.1  # the chains moved
    # the collisions are the same on every grid; the caps add ~1 step per cell crossed
    assert max(steps) < 1.05 * min(steps), steps


def test_threads_split_the_batch_without_changing_chains():
    """A batch on two threads equals each chain run alone."""
    seeds, N = [1, 2, 3], 64
    Ds = [sample_diameters(s, N, 2) for s in seeds]
    kw = dict(n_sweeps=200, n_equil_sweeps=20, grow_sweeps=20, sampler="ecmc",
              sampler_options=ECMC)
    batch = hard_sphere_liquids(seeds, Ds, 0.75, 2, workers=2, **kw)
    for s, D, (p, _, dg) in zip(seeds, Ds, batch, strict=True):
        p1, _, d1 = hard_sphere_liquid(s, D, 0.75, 2, workers=1, **kw)
        np.testing.assert_array_equal(p, p1)
        np.testing.assert_array_equal(dg.fs, d1.fs)


@pytest.mark.slow  # statistical or long chains
def test_chain_passes_between_samplers():
    """A checkerboard chain continues under the event-chain sampler (same diameters,
    overlap free) and back."""
    N, phi = 64, 0.7
    D = sample_diameters(4, N, 2)
    _, _, d0 = hard_sphere_liquid(4, D, phi, 2, n_sweeps=40, n_equil_sweeps=20,
                                  grow_sweeps=20, workers=1)
    p1, c1, d1 = hard_sphere_liquid(4, D, phi, 2, n_sweeps=100, start=[d0.chain],
                                    sampler="ecmc", sampler_options=ECMC)
    assert d1.n_overlaps == 0 and count_overlaps(p1, D, c1) == 0
    assert d1.chain.delta == d0.chain.delta  # the checkerboard step is carried along
    p2, c2, d2 = hard_sphere_liquid(4, D, phi, 2, n_sweeps=40, start=[d1.chain], workers=1)
    assert d2.n_overlaps == 0 and count_overlaps(p2, D, c2) == 0


@pytest.mark.slow  # statistical or long chains
def test_dense_pressure_against_eos():
    """phi_eq = 0.80, N = 256 from a lattice: overlap free, Z within the reference EOS
    accuracy plus 3 standard errors (SYH mapping, ~3 % at this density)."""
    D = sample_diameters(7, 256, 2)
    pos, cell, dg = hard_sphere_liquid(7, D, 0.80, 2, n_sweeps=20000, n_equil_sweeps=2000,
                                       sampler="ecmc", sampler_options=ECMC, n_z_blocks=8)
    assert abs(packing_fraction(D, cell) - 0.80) < 1e-12
    assert dg.n_overlaps == 0 and count_overlaps(pos, D, cell) == 0
    z_ref = eos_polydisperse(0.80, D, 2)
    assert abs(dg.z_mean - z_ref) < 0.03 * z_ref + 3 * dg.z_err, (dg.z_mean, dg.z_err, z_ref)
    assert dg.accept_swap > 0.02 and np.isfinite(dg.tau_alpha_sweeps)


def test_bad_sampler_options_before_work():
    D = sample_diameters(0, 64, 2)
    for bad, name in ((dict(mode="x"), "mode"), (dict(chain_length=-1.0), "chain_length"),
                      (dict(swaps_per_chain=1.5), "swaps_per_chain"),
                      (dict(swap_window=-1), "swap_window"), (dict(p_swap=1.0), "p_swap"),
                      (dict(swap_uniform=1.5), "swap_uniform"),
                      (dict(delta=2.0), "delta")):
        with pytest.raises(ValueError, match=f"sampler_options.{name}"):
            hard_sphere_liquid(0, D, 0.7, 2, sampler="ecmc", sampler_options=bad)
    with pytest.raises(ValueError, match="sampler"):
        hard_sphere_liquid(0, D, 0.7, 2, sampler="hmc")


def test_public_docstrings():
    """The entry points document shapes, units and the method (a literal docstring)."""
    from jaxcomposite.prepare import Sample, init_ctl

    for f, words in ((hard_sphere_liquids, ("Returns", "(N_b, d)", "Bernard", "balance")),
                     (hard_sphere_liquid, ("Returns", "(N, d)")), (Sample, ("key", "<D>")),
                     (init_ctl, ("n_rec",))):
        assert f.__doc__ is not None and all(w in f.__doc__ for w in words), f
