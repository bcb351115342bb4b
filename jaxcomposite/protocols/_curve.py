"""Quasi-static simple shear with the damped Newton loop on the host and a stress-placed
schedule (CPU): every relaxed step is a recorded point.

Each step shears the relaxed state by dGamma, starts from the tangent prediction
R F^T + dGamma u_na (u_na = -H^+ Xi of the previous point, Maloney & Lemaitre, PRE 74,
016118 (2006); kept only where it lowers the energy below the affine start) and relaxes with
:class:`jaxcomposite.minimize.Minimiser` (trust-region Newton, sparse host factorisation,
trust region carried from step to step). The point is then measured: tau, p, z_nr, ... by
:func:`jaxcomposite.mechanics.response`'s definitions, G and u_na by one factorisation of the
rattler-free Hessian on the same sparsity pattern (iterative refinement to a relative
residual <= 1e-10, else the device solve of ``response``). That u_na is the next step's
predictor: nothing is solved twice.

Schedule (:class:`Schedule`), decided before each step from the point just measured:

    dGamma = min(dgamma_max, Gamma (10^(1/per_decade) - 1), stress_step tau / slope)

with slope = max(G, the secant dtau/dGamma of the last step); the stress term applies once
a contact network exists (z_nr > 0; not at a zero-energy state, whose contacts are the
relaxation's residue: :meth:`Schedule.network`) and tau, slope > 0, so in the stiffening
regime every step raises tau by at most ~stress_step (10 points per half decade of stress
at the default 0.1). After an event (:meth:`Schedule.surprise`: tau off its tangent
prediction by more than stress_step |tau| (or stress_step stress_floor p where that is larger:
:meth:`Schedule.stress_scale`), e.g. a stress drop; z_nr jumping by more than ``dz``; a relaxation
that needed more than ``hard_steps`` Newton steps) the next step is at most
``event_factor`` times the last. Steps never go below ``dgamma_min``. The first point
(strain 0) is the relaxed start; then strain_min, and on to strain_max. Strains in
``Schedule.common`` are landed on exactly (:meth:`Schedule.land`), so the curves of an
ensemble share them and can be averaged at fixed strain. With explicit
``strains`` the steps are those strains, split into steps of at most ``dgamma_max`` (the
path of :func:`jaxcomposite.protocols.shear_curve`), every step recorded.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..mechanics import _hessian as hs
from ..mechanics import _neighbors as nb
from ..mechanics._cell import deform, simple_shear, volume
from ..mechanics._contacts import contact_info
from ..mechanics._energy import energy
from ..mechanics._response import active_particles, response, stress_tau_pressure
from ..mechanics._state import State
from ..minimize._host import Minimiser, Region, _project
from ..minimize._relax import RelaxParams
from . import _checkpoint as _ck
from ._paths import CURVE_KEYS, EXTRA_KEYS
from ._schedule import Schedule, check_strains
from ..minimize._host import _rebuild, _stale
from ..io import _results as io
from ..mechanics._cell import packing_fraction
from ..io import _atomic


def _observe(state: State, pairs):
    """Everything of a point but the solve: (scalars dict, masked bonds, Xi, active)."""
    n = state.positions.shape[0]
    V = volume(state.cell)
    b = hs.bonds(state, pairs)
    ci = contact_info(state, pairs)
    f = hs.bond_forces(b, n)
    fn = jnp.linalg.norm(f, axis=-1)
    _, tau, p = stress_tau_pressure(b, V)
    act = active_particles(state, ci.rattler)
    Km = jnp.where((act[b.i] & act[b.j])[:, None, None], b.K, 0.0)
    bm = b._replace(K=Km)
    out = dict(tau=tau, pressure=p, born=hs.shear_born(bm) / V, z_nr=ci.z_nr,
               n_rattlers=ci.n_rattlers, n_contacts=ci.n_contacts, energy=energy(state, pairs),
               mean_force=jnp.mean(fn), max_force=jnp.max(fn), V=V,
               mean_d=jnp.mean(state.diameters))
    return out, Km, b.i, b.j, hs.shear_xi(bm, n), act


_observe_jit = jax.jit(_observe)
_response_jit = jax.jit(response, static_argnames=("method", "with_G"))
_energy_jit = jax.jit(lambda s, pairs: energy(s, pairs))


def _pairs(state, nl):
    return nl.pairs if nl is not None else nb.all_pairs(state.positions.shape[0])


def measure_point(state: State, nl, mini: Minimiser, rtol: float = 1e-10):
    """(row dict of CURVE/EXTRA keys without strain and counters, u_na (N, d)); the row
    also says whether the state is at zero energy by the minimiser's rule (``zero_energy``:
    U/N <= its u_floor, or u_floor_springs with springs)."""
    n, d = state.positions.shape
    out, K, i, j, xi, act = jax.device_get(_observe_jit(state, _pairs(state, nl)))
    row = {k: float(v) for k, v in out.items()}
    row["zero_energy"] = bool(row["energy"] <= mini.p.floor_for(state) * n)
    on = np.any(K != 0.0, axis=(1, 2))
    u, res = None, np.inf
    if on.any() and act.any():
        H = mini.pattern_of(n, d, i[on], j[on], np.asarray(state.springs), K[on])
        pat = mini.pattern
        actd = np.repeat(act, d)
        s = max(float(np.mean(np.abs(H[pat.diag][actd]))), 1e-300)
        shift = np.where(actd, 1e-12 * s, s)
        A = H.copy()
        A[pat.diag] += shift
        if mini.factor(A):
            b = _project(-xi.reshape(-1), act, d)
            nb_ = np.linalg.norm(b)
            x = np.zeros_like(b)
            for _ in range(4):  # refinement against the unshifted Q H Q
                r = b - _project(pat.matvec(H, x), act, d)
                res = np.linalg.norm(r) / nb_ if nb_ > 0 else 0.0
                if res <= 1e-13:
                    break
                x = x + _project(mini.fac.solve(r), act, d)
            r = b - _project(pat.matvec(H, x), act, d)
            res = np.linalg.norm(r) / nb_ if nb_ > 0 else 0.0
            u = x.reshape(n, d)
    if u is not None and res <= rtol:
        G = row["born"] + float(np.vdot(xi, u)) / row["V"]
        una2 = float(np.mean(np.sum((u / row["mean_d"]) ** 2, axis=-1)))
    else:  # floppy or ill-conditioned: the package's device solve decides (and reports)
        r = _response_jit(state, _pairs(state, nl), method="auto", rtol=rtol, with_G=True)
        u = np.asarray(r.u_na)
        G, una2, res = float(r.G), float(r.U_na2), float(r.solve.residual)
    row.update(G=G, U_na2=una2, solve_residual=float(res))
    for k in ("n_rattlers", "n_contacts"):
        row[k] = int(row[k])
    del row["V"], row["mean_d"]
    return row, u


_FRACTIONS = (1.0, 0.5, 0.0)


def _candidates(state, nl, F, u, dg):
    """The starts R F^T + t dg u_na for t in ``_FRACTIONS`` in one device call: (their
    positions (3, N, d), the deformed cell, U of each (3,), whether the list is stale at
    each (3,); all False without a list)."""
    aff = deform(state, F)
    ts = jnp.asarray(_FRACTIONS)
    Rs = aff.positions[None] + (ts * dg)[:, None, None] * u[None]
    Us = jax.vmap(lambda R: energy(aff, _pairs(state, nl), positions=R))(Rs)
    if nl is None:
        return Rs, aff.cell, Us, jnp.zeros(len(_FRACTIONS), bool)
    dmax = jnp.max(state.diameters)
    st = jax.vmap(lambda R: nb.is_stale(nl, R, aff.cell, dmax))(Rs)
    return Rs, aff.cell, Us, st


_candidates_jit = jax.jit(_candidates)


def _predicted(state, nl, F, u, dg, fractions=_FRACTIONS):
    """(start, nl, U(start)): the affine start plus t dg u_na for the t of ``fractions``
    with the lowest energy (t = 0: the affine start), all judged on one list that covers
    them. The usual case (a finite u_na, a list that covers all three) is one device call
    (:func:`_candidates`)."""
    if u is not None and fractions == _FRACTIONS and np.all(np.isfinite(u)):
        Rs, cell, Us, st = jax.device_get(_candidates_jit(state, nl, F, jnp.asarray(u), dg))
        if not np.any(st):
            k = int(np.argmin(Us))
            return state._replace(positions=jnp.asarray(Rs[k]), cell=jnp.asarray(cell)), nl, \
                float(Us[k])
    aff = deform(state, F)
    ts = fractions if u is not None and np.all(np.isfinite(u)) else (0.0,)
    cands = [aff._replace(positions=aff.positions + t * dg * jnp.asarray(u)) if t else aff
             for t in ts]
    if nl is not None:
        dmax = jnp.max(state.diameters)
        for c in cands:
            if bool(_stale(nl, c.positions, c.cell, dmax)):
                nl = _rebuild(nl, c.positions, c.cell, c.diameters)
                if bool(nl.overflow):
                    nl = nb.grow(nl, c.positions, c.cell, c.diameters)
        cands = [c for c in cands if not bool(_stale(nl, c.positions, c.cell, dmax))]
        cands = cands or [aff]
    pairs = _pairs(state, nl)
    Us = [float(_energy_jit(c, pairs)) for c in cands]
    k = int(np.argmin(Us))
    return cands[k], nl, Us[k]


def _along(row, direction):
    """The point with tau measured along the shear direction (what the schedule reads)."""
    return None if row is None else dict(row, tau=direction * row["tau"])


def _start(state, nl, u, dg, direction, row, schedule, adapt):
    """(start, nl, dg) of the next step (``row``: the last point, tau along the shear): the best predicted start (:func:`_predicted`);
    with ``adapt`` (the stress-placed schedule), dg is halved (at most
    ``schedule.max_halvings`` times, not below dgamma_min) while the start lies above
    the tangent's energy (:meth:`Schedule.predicted_ok`): a step the tangent cannot
    predict costs many Newton steps, two shorter ones few."""
    d = state.positions.shape[1]
    U0 = float(_energy_jit(state, _pairs(state, nl)))
    V = float(volume(state.cell))
    for k in range(schedule.max_halvings + 1):
        start, nl, Us = _predicted(state, nl, simple_shear(direction * dg, d), u,
                                   direction * dg)
        last = not adapt or k == schedule.max_halvings or dg < 2 * schedule.dgamma_min
        if last or schedule.predicted_ok(U0, Us, row, dg, V):
            return start, nl, dg
        dg = 0.5 * dg
    return start, nl, dg


def shear_curve_host(state: State, strains=None, direction: int = 1,
                     schedule: Schedule = Schedule(), params: RelaxParams | None = None,
                     backend: str = "auto", strain_max: float | None = None,
                     dense_max: int = 128, skin: float = 0.3, save_at=(0, -1), save_strains=(),
                     save_z=(), return_stats: bool = False, progress: bool = False,
                     checkpoint: str | None = None, checkpoint_s: float = 600.0):
    """Quasi-static simple shear of ``state`` on the host path (see the module docstring).

    Args:
      state: a (relaxed or not) State; strains: explicit accumulated strains (then every
        step of at most ``schedule.dgamma_max`` towards them is recorded), or None for the
        stress-placed :class:`Schedule`; direction: +1 or -1; strain_max: overrides
        ``schedule.strain_max``; backend: the factorisation
        (:func:`jaxcomposite.mechanics.factorisation`); save_at: row indices (negative from
        the end) whose states are returned; save_strains: also the states at these
        strains (|Gamma|, e.g. points of ``schedule.common``); save_z: also, for each z,
        the state of the first point with z_nr >= z (4 = z_iso in 2D: the crossing);
        progress: print a line per point; checkpoint: a file the curve writes at most every
        ``checkpoint_s`` seconds and continues from when it exists (deleted at the end;
        :mod:`jaxcomposite.protocols._checkpoint`).
    Returns:
      (curves: dict of 1-D arrays with CURVE_KEYS + EXTRA_KEYS, [(row, State)], final
      State), and with ``return_stats`` a dict of counters (newton_steps, factorisations,
      evaluations, patterns, fallback_iterations).
    """
    if direction not in (1, -1):
        raise ValueError(f"direction: must be +1 or -1, got {direction}")
    if any(not 0 < z <= 12 for z in save_z):
        raise ValueError(f"save_z: contact numbers must lie in (0, 12], got {list(save_z)}")
    if strain_max is not None:
        schedule = schedule._replace(strain_max=float(strain_max))
    schedule = schedule.check()
    mini = Minimiser(params, backend)
    targets = None if strains is None else list(check_strains(strains))
    kept = _ck.Kept(save_at, save_strains, save_z)
    fp = None if checkpoint is None else _ck.fingerprint(
        state, direction, schedule, targets, mini.p, backend, dense_max, skin)
    saver = _ck.Saver(checkpoint, fp, checkpoint_s)
    rows, state, nl, u, loop = _begin(state, mini, kept, checkpoint, fp, dense_max, skin)
    g, last_dg, event, ns = loop["g"], loop["last_dg"], loop["event"], loop["ns"]
    row, prev = rows[-1], (rows[-2] if len(rows) > 1 else None)
    g_end = targets[-1] if targets is not None else schedule.strain_max
    while g < g_end * (1 - 1e-12):
        if targets is not None:
            nxt = next(t for t in targets if t > g * (1 + 1e-12))
            dg = min(nxt - g, schedule.dgamma_max)
            if nxt - g - dg < 1e-12 * nxt:
                dg = nxt - g
        else:
            dg = min(schedule.next_step(g, _along(row, direction), _along(prev, direction),
                                        last_dg, event, ns), g_end - g)
        dg, on = schedule.land(g, dg) if targets is None else (dg, None)
        start, nl, dg_taken = _start(state, nl, u, dg, direction, _along(row, direction),
                                     schedule, targets is None)
        on, dg = (on if dg_taken == dg else None), dg_taken
        fb0 = mini.stats["fallback_iterations"] + mini.stats["fire_iterations"]
        state, nl, ok, ns = mini.relax(start, nl)
        new, u = measure_point(state, nl, mini)
        g = on if on is not None else g + dg
        new.update(strain=direction * g, converged=ok, newton_steps=ns,
                   iterations=mini.stats["fallback_iterations"] + mini.stats["fire_iterations"]
                   - fb0)
        event = schedule.surprise(_along(row, direction), _along(new, direction), dg, ns)
        prev, row, last_dg = row, new, dg
        rows.append(row)
        kept.add(len(rows) - 1, row, state)
        saver.maybe(rows, kept, state, u, dict(g=g, last_dg=last_dg, event=bool(event),
                                               ns=int(ns)), mini)
        if progress:
            print(f"shear: strain {g:.4e} tau {row['tau']:.3e} G {row['G']:.3e} z_nr "
                  f"{row['z_nr']:.2f} newton {ns} converged {ok} {mini.stats}", flush=True)
    curves = {k: np.asarray([r[k] for r in rows]) for k in CURVE_KEYS + EXTRA_KEYS}
    saved = [(k, kept.states[k]) for k in _saved_rows(curves, save_at, save_strains, save_z)]
    saver.done()
    if return_stats:
        return curves, saved, state, dict(mini.stats, points=len(rows))
    return curves, saved, state


def _begin(state, mini, kept, checkpoint, fp, dense_max, skin):
    """(rows, state, nl, u, loop scalars) where the curve starts: its checkpoint if there
    is one (:mod:`._checkpoint`), else the relaxed start as the first point."""
    got = None if checkpoint is None else _ck.load(checkpoint, fp, kept)
    if got is not None:
        rows, state, u, loop, region, stats = got
        mini.region = Region(*region)
        mini.stats.update(stats)
    n = state.positions.shape[0]
    nl = None if n <= dense_max else nb.allocate(state.positions, state.cell, state.diameters,
                                                 skin=skin)
    if got is not None:
        return rows, state, nl, u, loop
    state, nl, ok, ns = mini.relax(state, nl)
    row, u = measure_point(state, nl, mini)
    row.update(strain=0.0, converged=ok, iterations=0, newton_steps=ns)
    kept.add(0, row, state)
    return [row], state, nl, u, dict(g=0.0, last_dg=0.0, event=False, ns=int(ns))


def _saved_rows(curves, save_at, save_strains, save_z) -> list:
    """Sorted row indices whose states a curve returns: the rows ``save_at`` (negative from
    the end; an index past the end is none), the rows at the strains ``save_strains`` (a
    common strain is landed on exactly) and the first row with z_nr >= z for each z of
    ``save_z`` reached."""
    n = len(curves["strain"])
    idx = {k % n for k in save_at if -n <= k < n}
    at = np.abs(curves["strain"])
    for g_s in save_strains:
        idx |= set(np.flatnonzero(np.abs(at - g_s) <= 1e-9 * max(g_s, 1e-300)).tolist())
    z_nr = np.asarray(curves["z_nr"])
    idx |= {int(np.argmax(z_nr >= z)) for z in save_z if np.any(z_nr >= z)}
    return sorted(idx)


def shear_state_file(state_path: str, out: str, group: str = "/", direction: int = 1,
                     strain_min: float = 1e-5, strain_max: float = 0.2,
                     kappa_m: float | None = None, progress: bool = False,
                     force: bool = False) -> str:
    """One curve of the state in ``state_path`` (SPEC §6 state contract) into a new result
    file ``out``: one run group ``shear/k<kappa_m>/R`` (or ``/L``) with the states of the
    first and last point, the spec recording the source and the schedule. ``phi_eq`` and
    ``seed`` are the state file's attributes where it has them; otherwise phi_eq = phi,
    seed = 0 and the run attribute ``preparation_recorded`` is False.

    Raises ValueError (naming the argument) before any work; an existing ``out`` is
    replaced only with ``force`` (written to a temporary and renamed over it).
    """
    import os

    if direction not in (1, -1):
        raise ValueError(f"--direction: must be +1 or -1, got {direction}")
    Schedule(strain_min=strain_min, strain_max=strain_max).check()
    if kappa_m is not None and not kappa_m >= 0:
        raise ValueError(f"--kappa-m: must be >= 0, got {kappa_m}")

    _atomic.check_writable(out, force, "--out")
    state = io.load_state(state_path, group)
    if kappa_m is not None:
        if kappa_m > 0 and state.springs.shape[0] == 0:
            raise ValueError("--kappa-m: the state has no springs; kappa_m > 0 needs them")
        state = state._replace(kappa_m=jnp.asarray(kappa_m, jnp.float64))
    km = float(state.kappa_m)
    sch = Schedule(strain_min=strain_min, strain_max=strain_max)
    curves, saved, _ = shear_curve_host(state, direction=direction, schedule=sch,
                                        progress=progress)
    spec = dict(command="shear", state=os.path.abspath(state_path), group=group,
                direction=direction, kappa_m=km, schedule=sch._asdict())
    n, d = state.positions.shape
    import h5py

    with h5py.File(state_path, "r") as f:  # the preparation, where the state file says it
        src = dict(f[group].attrs)
    phi = float(packing_fraction(state.diameters, state.cell))
    attrs = dict(kappa_m=km, phi=phi, phi_eq=float(src.get("phi_eq", phi)),
                 seed=int(src.get("seed", 0)), dim=d, n=n, direction=direction,
                 source_state=os.path.abspath(state_path), source_group=group,
                 preparation_recorded=bool("phi_eq" in src and "seed" in src),
                 n_unconverged=int(np.sum(~np.asarray(curves["converged"], bool))))
    with _atomic.atomic_path(out, force, "--out") as tmp:
        with io.open_results(tmp, spec, mode="x") as rs:
            rs.write_run(f"shear/k{km:g}/{'R' if direction == 1 else 'L'}", attrs,
                         {k: np.asarray(v, np.float64) for k, v in curves.items()},
                         states=saved)
    return out
