"""jaxcomposite.neighbors: staleness under affine shear/compression (the fractional-
coordinate pitfall), rebuilt lists reproduce all-pairs energies, overflow flag, and a
large-N 3D jitted-vs-eager energy guard (jax 0.10.2 miscompiled this; jax<0.10 is pinned)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import energy_j, random_state

from jaxcomposite import cell as cl
from jaxcomposite import energy as en
from jaxcomposite import neighbors as nb

_rebuild = jax.jit(nb.rebuild, static_argnames=("capacity", "block"))
_stale = jax.jit(nb.is_stale)
_update = jax.jit(nb.update)


@pytest.mark.parametrize("which", ["pack2d", "pack3d"])
def test_stale_after_affine_shear_and_compression(which, request):
    s = request.getfixturevalue(which)
    skin = 0.3
    nl = nb.allocate(s.positions, s.cell, s.diameters, skin=skin)
    dmax = jnp.max(s.diameters)
    assert not bool(nl.overflow)
    assert not bool(_stale(nl, s.positions, s.cell, dmax))
    # a tiny move is not stale
    t = cl.shear(s, 1e-4)
    assert not bool(_stale(nl, t.positions, t.cell, dmax))
    comp = cl.deform(s, 0.99 * jnp.eye(s.dim, dtype=jnp.float64))
    # 1% compression moves pair distances by ~0.01 (D + skin): not stale with skin 0.3, and
    # indeed the old list is still exact; with skin 0.01 it must be flagged
    assert not bool(_stale(nl, comp.positions, comp.cell, dmax))
    assert float(energy_j(comp, nl.pairs)) == pytest.approx(float(energy_j(comp)), rel=1e-13)
    nl_thin = nb.allocate(s.positions, s.cell, s.diameters, skin=0.01)
    for t, lst in ((cl.shear(s, 0.2), nl), (comp, nl_thin)):
        assert bool(_stale(lst, t.positions, t.cell, dmax))  # affine: fractional s unchanged
        nl2 = _update(lst, t.positions, t.cell, t.diameters)
        assert not bool(nl2.overflow)
        assert not bool(_stale(nl2, t.positions, t.cell, dmax))
        assert float(energy_j(t, nl2.pairs)) == pytest.approx(float(energy_j(t)), rel=1e-13)
        assert float(energy_j(t, nl2.pairs)) > 0
    # particle displacements alone trigger it too (2 * max move >= skin)
    R = s.positions.at[3, 0].add(0.16)
    assert bool(_stale(nl, R, s.cell, dmax))


def test_overflow_flag(pack2d):
    s = pack2d
    full = _rebuild(s.positions, s.cell, s.diameters, 0.3, capacity=2000)
    n = int(full.n_pairs)
    assert not bool(full.overflow) and int(full.pairs.valid.sum()) == n
    small = _rebuild(s.positions, s.cell, s.diameters, 0.3, capacity=n - 1)
    assert bool(small.overflow)
    grown = nb.grow(small, s.positions, s.cell, s.diameters)
    assert not bool(grown.overflow) and grown.pairs.idx.shape[0] >= n
    with pytest.raises(ValueError, match="skin"):
        nb.allocate(s.positions, s.cell, s.diameters, skin=0.0)
    with pytest.raises(ValueError, match="slack"):
        nb.allocate(s.positions, s.cell, s.diameters, slack=0.5)


def test_large_n_3d_jit_vs_eager():
    """N = 2000 3D at phi 0.64: eager, jitted and jit(vmap) energies agree to 1e-12."""
    s = random_state(2000, 3, 0.64, seed=11)
    nl = nb.allocate(s.positions, s.cell, s.diameters, skin=0.1)
    assert not bool(nl.overflow)
    u_eager = float(en.energy(s, nl.pairs))
    u_jit = float(jax.jit(en.energy)(s, nl.pairs))
    s2 = s._replace(positions=cl.wrap(s.positions + 0.37, s.cell))  # same energy
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b]), s, s2)
    u_vm = np.asarray(jax.jit(jax.vmap(en.energy, in_axes=(0, None)))(batch, nl.pairs))
    assert u_eager > 1.0
    assert u_jit == pytest.approx(u_eager, rel=1e-12)
    np.testing.assert_allclose(u_vm, [u_eager, u_eager], rtol=1e-12)
