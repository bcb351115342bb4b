"""Trust-region Newton with the damped loop on the host (CPU): one device call per step.

For one system, each step evaluates U, F = -dU/dR and the bond stiffnesses K_b at R in one
jitted call (:func:`evaluate`), assembles H + lam into a fixed sparsity pattern and
factorises it on the host (:mod:`jaxcomposite.mechanics` ``Pattern`` / ``factorisation``),
so the round trip is paid once per Newton step and the pattern's ordering once per
contact network. The step is the Levenberg-Marquardt / trust-region step of Nocedal &
Wright (Numerical Optimization, ch. 4):

    (H + lam s I) u = Q F,   u scaled so that max_i |u_i| <= r,   rho = (U(R) - U(R + u)) / m

with s the mean diagonal of H, Q the projector off the translations of the particles that
carry stiffness, m = F.u - u.H.u/2 the model decrease (resolved when above the energy's round-off,
1e-12 |U| + 4 eps |R|_max sum_b |g_b|). lam >= 0 is raised (x10) until the
factorisation succeeds, i.e. H + lam s I is positive definite: at a saddle (a negative
eigenvalue) the step of the smallest such lam leans along the negative-curvature
directions and the radius, not the damping, bounds it. Accepted when rho > 1e-4 (or, where
m is below the energy's round-off, when the mean force falls while U does not rise beyond
it); then lam is cut x10 (to 0 below 1e-9) and the radius grows x2 after a capped step with
rho > 0.75; a rejection halves it (to at most half the rejected step), an accepted step
with rho < 0.25 quarters it, and a rejected step keeps
its factorisation (the same direction, a shorter step).
An accepted step with 1.05 < rho < 2 (more decrease than the model: contacts closing
towards zero overlap, where U ~ delta^(5/2) makes Newton converge only linearly, each step
2/3 of the way) is extended to 1.5 u when that lowers U further (one evaluation, no
factorisation). An accepted capped step whose model held (rho > 0.75) continues along
its direction to 2, 4, ... times its length, at most the full step, judged by energies
alone while U falls and the model still holds (rho > 0.75): the step the model allows
without a factorisation per doubling of the radius (31 % fewer Newton steps on a
kappa_m = 1e-7 curve near z_iso, benchmarks/results/newton_step.md). Radius and lam are
carried from one relaxation to the next
(:class:`Region`), so the steps of a quasi-static curve start with what the previous one
learned.

Converged by the package's criterion (:mod:`jaxcomposite.minimize`): mean |F| <=
``tolerance`` (min(atol, rtol f_s), round-off floor), or the zero-energy rule. A
relaxation still unconverged after ``fire_after`` steps (or stalled: 30 rejections in a
row, or a radius down to the resolution of the positions, 8 eps |R|_max) is on a long
descent - a plastic event, where the quadratic model holds only over steps far shorter than the way to the next minimum: FIRE (device, no Newton stages) takes
it down until the mean force has fallen by ``fire_drop``, and Newton resumes with a fresh
region, at most ``fire_rounds`` times. After that, ``max_steps`` more steps, then
:func:`jaxcomposite.minimize.relax` (FIRE + damped Newton) from where it stopped; its
verdict is the result (``converged`` says so, never hidden).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..mechanics import _hessian as hs
from ..mechanics import _neighbors as nb
from ..mechanics import _sparse
from ..mechanics._energy import energy
from ..mechanics._state import State
from ._relax import RelaxParams, relax
from ._relax import tolerance


class Region(NamedTuple):
    """Trust-region state carried between relaxations: radius (<D>), lam (units of the
    mean diagonal of H), nu (Nielsen's growth factor of lam after a rejection)."""

    radius: float = 0.02
    lam: float = 0.0
    nu: float = 2.0


class HostStats(NamedTuple):
    newton_steps: int  # trial steps (accepted or not)
    factorisations: int  # all tries, failed positive-definiteness tries included
    evaluations: int  # device calls of evaluate()
    patterns: int  # sparsity patterns built (ordering + symbolic analysis)
    fallback_iterations: int  # FIRE iterations of the fallback relax(), 0 if not needed
    extended: int  # accepted steps extended to 1.5 u
    fire_iterations: int  # FIRE iterations of the descents handed over at events


class _Tol(NamedTuple):
    atol: jnp.ndarray
    rtol: jnp.ndarray


def _evaluate(state: State, pairs, R, atol, rtol, u_floor):
    """(U, F, K, i, j, tolerance, mean |F|, round-off of U) at positions R, one jitted call.

    The force scale (f_s, k_s) of :func:`jaxcomposite.minimize.force_scale` is read off the
    same bond derivatives: mean |g_b| and mean ||K_b|| over the bonds with g_b != 0."""

    n = R.shape[0]
    b = hs.bonds(state, pairs, positions=R)
    F = hs.bond_forces(b, n)
    U = energy(state, pairs, positions=R)
    m = jnp.linalg.norm(b.g, axis=-1)
    on = m > 0
    cnt = jnp.maximum(jnp.sum(on), 1).astype(m.dtype)
    fs = jnp.sum(m) / cnt
    ks = jnp.sum(jnp.where(on, jnp.linalg.norm(b.K, axis=(-2, -1)), 0.0)) / cnt
    tol = tolerance(_Tol(atol, rtol), fs, ks, R)
    tol = jnp.where(U <= u_floor * n, jnp.inf, tol)
    mf = jnp.mean(jnp.linalg.norm(F, axis=-1))
    # round-off of U: every bond's energy is computed from a branch vector known to
    # eps |R|_max, so U carries an error up to ~ eps |R|_max sum_b |g_b| (besides eps |U|)
    u_err = jnp.finfo(R.dtype).eps * jnp.max(jnp.abs(R)) * jnp.sum(m)
    return U, F, b.K, b.i, b.j, tol, mf, u_err


evaluate = jax.jit(_evaluate)
_energy_at = jax.jit(lambda state, pairs, R: energy(state, pairs, positions=R))
_stale = jax.jit(nb.is_stale)
_rebuild = jax.jit(nb.rebuild_like)


class Minimiser:
    """Host trust-region Newton for one system (see the module docstring).

    Keeps the sparsity pattern, its factorisation and the trust region between calls, so
    a quasi-static curve reuses them. ``params``: :class:`RelaxParams` (atol, rtol,
    u_floor; and the fallback's settings); ``backend``: see
    :func:`jaxcomposite.mechanics.factorisation`.
    """

    def __init__(self, params: RelaxParams | None = None, backend: str = "auto",
                 max_steps: int = 300, radius_max: float = 0.2):
        if backend not in _sparse.BACKENDS:
            raise ValueError(f"backend: must be one of {_sparse.BACKENDS}, got {backend!r}")
        if int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps: must be an integer >= 1, got {max_steps}")
        if not radius_max > 0:
            raise ValueError(f"radius_max: must be > 0, got {radius_max}")
        self.p = RelaxParams() if params is None else params
        self.backend, self.max_steps, self.radius_max = backend, int(max_steps), radius_max
        self.region = Region()
        self.trace = None  # a list: per trial step (step, lam, rho, capped, |u|max, radius,
        #                    mean|F| before, after, tolerance, accepted, full step, U before, after)
        self.pattern = self.fac = self._bonds = None
        self.stats = dict(newton_steps=0, factorisations=0, evaluations=0, patterns=0,
                          fallback_iterations=0, extended=0, fire_iterations=0,
                          ray_evaluations=0)

    # -- pieces -------------------------------------------------------------------------
    def _eval(self, state, nl, R):
        n = R.shape[0]
        pairs = nl.pairs if nl is not None else nb.all_pairs(n)
        u_floor = self.p.floor_for(state)
        self.stats["evaluations"] += 1
        out = evaluate(state, pairs, R, self.p.atol, self.p.rtol, u_floor)
        U, F, K, i, j, tol, mf, u_err = jax.device_get(out)
        on = np.any(K != 0.0, axis=(1, 2))
        return dict(U=float(U), F=np.asarray(F), K=K[on], i=i[on], j=j[on], tol=float(tol),
                    mf=float(mf), u_err=float(u_err))

    def prepare(self, n, d, i, j, extra_pairs=()):
        """Pattern and factorisation covering bonds (i, j); grown (never shrunk) as
        contacts form, so a curve builds a handful of patterns."""
        if self.pattern is not None and self.pattern.n == n and self.pattern.covers(i, j):
            return
        pairs = [np.stack([i, j], 1)]
        if self.pattern is not None and self.pattern.n == n:
            pk = self.pattern.keys
            pairs.append(np.stack([pk // n, pk % n], 1))
        if len(extra_pairs):
            pairs.append(np.asarray(extra_pairs))
        self.pattern = _sparse.Pattern(n, d, np.concatenate(pairs))
        self.fac = _sparse.factorisation(self.pattern, self.backend)
        self.stats["patterns"] += 1

    def pattern_of(self, n, d, i, j, springs, K):
        """H's data on the current pattern for bonds (i, j) with stiffnesses K: the
        pattern (re)built and the scatter positions computed only when the bond list
        differs from the last call's."""
        last = self._bonds
        if last is None or last[0] is not self.pattern or not (
                np.array_equal(last[1], i) and np.array_equal(last[2], j)):
            self.prepare(n, d, i, j, springs)
            self._bonds = (self.pattern, i, j, self.pattern.scatter(i, j))
        return self.pattern.assemble(self._bonds[3], K)

    def factor(self, data) -> bool:
        self.stats["factorisations"] += 1
        return self.fac.factor(data)

    def direction(self, ev, n, d, lam, springs):
        """(H data, Q F, u = (H + lam s I)^-1 Q F, lam, ok) at the point ``ev``: lam raised
        x10 from its carried value until the factorisation succeeds (positive definite)
        and u is a descent direction."""
        H = self.pattern_of(n, d, ev["i"], ev["j"], springs, ev["K"])
        hd = H[self.pattern.diag]
        act = hd.reshape(n, d).sum(1) > 0
        actd = np.repeat(act, d)
        s = max(float(np.mean(np.abs(hd[actd]))) if actd.any() else 1.0, 1e-300)
        F = _project(ev["F"].reshape(-1), act, d)
        for _ in range(40):
            shift = np.where(actd, max(lam, 1e-14) * s, s)
            if self.factor(H + _diag(self.pattern, shift)):
                u = _project(self.fac.solve(F), act, d)
                if np.all(np.isfinite(u)) and float(F @ u) > 0:
                    return H, F, u, lam, True
            lam = max(10.0 * lam, 1e-8)
        return H, F, None, lam, False

    # -- one relaxation -----------------------------------------------------------------
    def relax(self, state: State, nl=None, fire_rounds: int = 0):
        """Minimise the energy of ``state`` (cell fixed). Returns (state, nl, converged,
        Newton steps of this call; FIRE iterations are counted in ``stats``)."""
        n, d = state.positions.shape
        springs = np.asarray(state.springs)
        R = np.asarray(state.positions)  # host copy: the steps are numpy, one device call each
        stale = nb.HostStale(nl, state.cell, float(jnp.max(state.diameters)))
        if stale(R):
            nl, stale = self._regrow(nl, R, state)
        ev = self._eval(state, nl, R)
        reg, steps, stall, fresh = self.region, 0, 0, True
        # smallest radius: the resolution of the positions (a few ulp of |R|_max), not a
        # fixed length - near a minimum with soft springs (kappa_m = 1e-7) the steps that
        # stop short of closing a gap are ~1e-10 <D>
        r_floor = 8.0 * float(np.finfo(np.float64).eps) * float(np.max(np.abs(R)))
        cap = self.fire_after if fire_rounds < self.fire_rounds else self.max_steps
        while not ev["mf"] <= ev["tol"] and steps < cap and stall < 30:
            if fresh:  # a rejected step keeps the factorisation: only the radius changes
                H, F, u_full, lam, ok = self.direction(ev, n, d, reg.lam, springs)
                if not ok:
                    break
                dfull = float(np.max(np.linalg.norm(u_full.reshape(n, d), axis=1)))
            capped = dfull > reg.radius
            u = u_full * min(1.0, reg.radius / max(dfull, 1e-300))
            dmax = min(dfull, reg.radius)
            pred = float(F @ u) - 0.5 * float(u @ self.pattern.matvec(H, u))
            Rn = R + u.reshape(n, d)
            if stale(Rn):
                nl, stale = self._regrow(nl, Rn, state)
                ev = self._eval(state, nl, R)  # U(R) on the new list, for a fair ratio
            evn = self._eval(state, nl, Rn)
            steps += 1
            roundoff = 1e-12 * abs(ev["U"]) + 4.0 * max(ev["u_err"], evn["u_err"]) + 1e-300
            rho = (ev["U"] - evn["U"]) / max(pred, 1e-300)
            resolved = pred > roundoff
            # accepted: a resolved model decrease realised (rho > 1e-4), or - below the
            # energy's round-off - the mean force falls while the energy does not rise
            good = (resolved and rho > 1e-4) or (evn["U"] <= ev["U"] + roundoff
                                                 and evn["mf"] < ev["mf"])
            alt = self._alternative(state, nl, R, H, F, ev, evn, good, lam, reg.radius, stale)
            if alt is not None:  # a step found otherwise (none here; see _alternative)
                (Rn, evn, dmax), good, resolved, capped, rho = alt, True, False, True, 1.0
            if good and resolved and 1.05 < rho < 2.0 and not capped:
                Rn, evn = self._extend(state, nl, R, u, Rn, evn, stale)
            elif good and resolved and capped and rho > 0.75 and self.ray:
                Rn, evn, t = self._ray(state, nl, R, u, dfull / dmax, F, H, ev, evn, stale)
                dmax *= t
            rad = self._radius(reg.radius, dmax, good, resolved, capped, rho,
                               float(F @ u), evn["U"] - ev["U"],
                               evn["mf"] <= evn["tol"])
            # lam only makes H + lam s I positive definite: cut x10 (to 0 below 1e-9)
            # after an accepted step
            if good:
                lam = 0.0 if lam < 1e-9 else 0.1 * lam
            reg = Region(float(np.clip(rad, r_floor, self.radius_max)), lam, 2.0)
            if self.trace is not None:
                self.trace.append((steps, lam, rho, capped, dmax, reg.radius, ev["mf"],
                                   evn["mf"], ev["tol"], good, dfull, ev["U"], evn["U"]))
            fresh = good
            if good:
                R, ev, stall = Rn, evn, 0
            else:  # at the smallest radius nothing is left to try
                stall = 30 if reg.radius <= r_floor else stall + 1
        self.stats["newton_steps"] += steps
        # the next relaxation starts from at least 1e-9 <D>: a radius cut to the position
        # resolution here says nothing about the next strain step
        self.region = reg._replace(radius=max(reg.radius, 1e-9))
        return self._finish(state._replace(positions=jnp.asarray(R)), nl, ev, steps,
                            fire_rounds)

    def _finish(self, state, nl, ev, steps, fire_rounds):
        """The end of :meth:`relax` at the state of ``ev``: converged, or handed over."""
        if ev["mf"] <= ev["tol"]:
            return state, nl, True, steps
        if fire_rounds < self.fire_rounds:
            # a long descent (a plastic event: the Newton model holds only over steps far
            # shorter than the way to the next minimum): FIRE down to fire_drop of the force,
            # then Newton again with a fresh region
            state, nl, fi = self._fire(state, nl, ev)
            self.region = Region()
            state, nl, ok, more = self.relax(state, nl, fire_rounds + 1)
            return state, nl, ok, steps + more
        # hand over to FIRE + damped Newton from here; its verdict is the answer
        state, nl, info = relax(state, nl, self.p)
        self.stats["fallback_iterations"] += int(info.iterations)
        self.region = Region()
        return state, nl, bool(info.converged), steps + int(info.newton_steps)

    #: shrink factor bounds of a rejected step; growth after a capped step, and when the
    #: model is exact to 2 % (rho in [0.98, 1.02]) - set by benchmarks/bench_curve.py
    shrink = (0.05, 0.5)
    grow, grow_exact = 2.0, 4.0

    def _radius(self, rad, dmax, good, resolved, capped, rho, slope, dU, done):
        """The next trust radius. A rejected step of length t = 1 along u with
        U(t) ~ U0 - a t + c t^2 (a = F.u, c = dU + a, from the two energies) shrinks to the
        model minimiser t* = a / 2c, bounded to ``shrink`` (Nocedal & Wright, sec. 3.5:
        interpolation, not a fixed halving); an accepted one with rho < 0.25 quarters; a
        capped one with rho > 0.75 grows by ``grow`` (``grow_exact`` when rho is within 2 %
        of 1)."""
        if not good:
            c = dU + slope
            t = slope / (2.0 * c) if c > 0 and slope > 0 else self.shrink[1]
            return min(rad, dmax) * float(np.clip(t, *self.shrink))
        if resolved and rho < 0.25 and not done:
            return 0.25 * min(rad, dmax)
        if capped and rho > 0.75:
            return rad * (self.grow_exact if abs(rho - 1.0) <= 0.02 else self.grow)
        return rad

    def _alternative(self, state, nl, R, H, F, ev, evn, good, lam, radius, stale):
        """Another step than the trial, or None (here always): (R', ev', its largest
        displacement), taken as an accepted capped step. The hook of
        benchmarks/bench_curvature.py (eigenvector line searches: they do not pay)."""
        return None

    #: Newton steps before a FIRE descent takes over, and how often per relaxation
    fire_after, fire_rounds, fire_drop, fire_iter = 1000, 2, 1e-2, 10_000

    def _fire(self, state, nl, ev):
        """FIRE (:func:`jaxcomposite.minimize.relax` without Newton stages) until the mean
        force is ``fire_drop`` times the current one (or the tolerance): the descent of
        an event, which the trust region crosses only in many short steps."""
        target = max(ev["tol"], self.fire_drop * ev["mf"])
        p = self.p.replace(newton=False, atol=target, rtol=1.0, max_iter=self.fire_iter)
        state, nl, info = relax(state, nl, p)
        it = int(info.iterations)
        self.stats["fire_iterations"] += it
        return state, nl, it

    def _extend(self, state, nl, R, u, Rn, evn, stale):
        """More decrease than the model (contacts closing towards zero overlap, where
        Hertz's U ~ delta^(5/2) makes Newton undershoot by 1/(p - 1) = 2/3): the 1.5x step,
        kept only if it lowers U further."""
        n, d = R.shape
        Rx = R + 1.5 * u.reshape(n, d)
        if stale(Rx):
            return Rn, evn
        evx = self._eval(state, nl, Rx)
        if evx["U"] < evn["U"]:
            self.stats["extended"] += 1
            return Rx, evx
        return Rn, evn

    #: capped steps with rho > 0.75 continue along their direction (energies only), each
    #: try ``ray_factor`` times the last
    ray, ray_factor = True, 2.0

    def _ray(self, state, nl, R, u, t_max, F, H, ev, evn, stale):
        """A capped step whose model held (rho > 0.75) continued along u: lengths 2, 4, 8,
        ... x u (at most the full step, t_max) judged by U alone (one device call each, no
        factorisation), kept while U falls and the model still holds (rho(t) > 0.75,
        m(t) = t F.u - t^2 u.H.u / 2); then one full evaluation at the longest such t.
        Returns (R', ev', t)."""
        n, d = R.shape
        fu, uhu = float(F @ u), float(u @ self.pattern.matvec(H, u))
        pairs = nl.pairs if nl is not None else nb.all_pairs(n)
        t, best = 1.0, evn["U"]
        while t < t_max * (1 - 1e-12):
            t2 = min(self.ray_factor * t, t_max)
            Rt = R + t2 * u.reshape(n, d)
            if stale(Rt):
                break
            Ut = float(_energy_at(state, pairs, Rt))
            self.stats["ray_evaluations"] += 1
            m = t2 * fu - 0.5 * t2 * t2 * uhu
            if not (Ut < best and m > 0 and (ev["U"] - Ut) / m > 0.75):
                break
            t, best = t2, Ut
        if t == 1.0:
            return R + u.reshape(n, d), evn, 1.0
        Rt = R + t * u.reshape(n, d)
        return Rt, self._eval(state, nl, Rt), t

    def _regrow(self, nl, R, state):
        """(the list rebuilt at R, grown if it overflowed; its staleness test)."""
        nl = _rebuild(nl, R, state.cell, state.diameters)
        if bool(nl.overflow):
            nl = nb.grow(nl, R, state.cell, state.diameters)
        return nl, nb.HostStale(nl, state.cell, float(jnp.max(state.diameters)))


def _diag(pat, shift):
    out = np.zeros(pat.nnz)
    out[pat.diag] = shift
    return out


def _project(x, act, d):
    """Q x for flat x: zero the inactive particles, remove the active mean."""
    u = x.reshape(-1, d) * act[:, None]
    na = max(int(act.sum()), 1)
    u = (u - u.sum(0, keepdims=True) / na) * act[:, None]
    return u.reshape(-1)
