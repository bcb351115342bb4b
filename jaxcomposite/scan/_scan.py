"""Parameter scans: spec validation, work units, resumable execution (SPEC §4-§6).

A scan spec (TOML or dict) spans samples x phi_eq x phi x pure_shear x pre_shear x
training x kappa_m x direction. One *unit of work* is one (preparation, seed, kappa_m,
direction) curve, written atomically to the result file by
:class:`jaxcomposite.io.ResultStore` as soon as it finishes; a rerun of the same spec
skips finished units (resume), and a different spec never overwrites the file.
Prepared (uncured) packings are cached next to the results (``<results>.cache/``) so an
interrupted scan does not redo its Monte Carlo either.

Spec keys (types and ranges are checked before any work; unknown keys are errors)::

    dim = 2                 n = 256                 samples = 4        seed = 0
    phi_eq = [0.80]         phi = [0.84]            kappa_m = [0.0, 1e-6]
    pure_shear = [0.0]      pre_shear = [0.0]       train_amplitude = [0.0]
    train_cycles = 0        post_pure_shear = [0.0] directions = [1]
    strain_min = 1e-4       strain_max = 0.3        strain_points = 30
    dgamma_max = 2e-3       hs_sweeps = 2000        save_states = [0, -1]
    refine_depth = 2        (halvings of a schedule interval across which G or z_nr jump,
                             see :mod:`jaxcomposite.protocols`; 0 = the log schedule as is)

Solver keys (optional; stored in the spec, and so in its hash, only when given, so that
files written before they existed keep their identity)::

    newton = "line"         the Newton stage after FIRE: "line" (line search, default) or
                            "lm" (damped, trust region; RelaxParams.newton_method)
    predict = true          start each strain step from the tangent prediction
                            (Context.predict; with "lm" prefer false, see protocols.py)

They override the ``ctx`` given to :func:`run_scan`.

    curve = "refine"        the curve path: "refine" (the log schedule with refinement,
                            any backend, batched on accelerators) or "host" (the host
                            trust-region Newton of shear_curve_host, one curve at a time,
                            CPU: stress-placed points between the common strains below;
                            refine_depth, refine_g_rtol and predict do not apply)

Schedule keys (optional, stored only when given, like the solver keys)::

    refine_g_rtol = 0.5     relative jump of G between two points that halves the interval
                            (Refine.g_rtol). alpha_max fits need >= 4 points per half
                            decade of stress; at G ~ tau^(3/2) that takes
                            refine_g_rtol <= 0.4 (0.5 leaves ~2.5 points per half decade).
    stress_step = 0.1       curve = "host": relative stress rise per step in the
                            stiffening regime (Schedule.stress_step; 0.1 ~ 11 points per
                            half decade of stress), in (0, 1]
    common_dgamma = 0.0     curve = "host": every curve also records at each multiple of
                            this strain (besides the log schedule's strains), so that an
                            ensemble can be averaged at fixed strain (common_strains), in
                            [0, 0.05]
    save_z = [4.0]          curve = "host": also save the state of the first point with
                            z_nr >= each value (4.0 = z_iso in 2D: the crossing), in (0, 12]
    zero_energy_flat = true curve = "host": the schedule reads a zero-energy state as
                            unjammed (Schedule.zero_energy_flat, the default of
                            shear_curve_host), so the residual contacts that come and go
                            before shear jamming at kappa_m = 0 are not events; false
                            when absent, the schedule of files written without the key
    stress_floor = 0.1      curve = "host": changes of tau are judged against
                            max(|tau|, stress_floor p) (Schedule.stress_scale), so a
                            jammed state whose shear stress unloads far below its
                            pressure does not count every rearrangement as an event;
                            0 when absent (|tau| alone), in [0, 1]
"""

from __future__ import annotations

import itertools
import os
import sys
import time
from typing import NamedTuple

import jax
import numpy as np

from ..protocols import _batch as bt
from ..io import _results as io
from ..protocols import _paths as pr
from ..mechanics._state import State
from ..prepare._cure import cure
from ..prepare._pipeline import PrepareSpec, hard_sphere_stage, prepare, write_prepared
from ..protocols._schedule import log_schedule
from ..protocols._curve import shear_curve_host
from ._spec import (DEFAULTS, DEMO_SPEC, SCHEDULE_KEYS, SOLVER_KEYS,  # noqa: F401
                    _prep_spec, check_spec, host_schedule, load_spec, schedule_refine)


class Unit(NamedTuple):
    """One curve of a scan: its packing (``prep_key`` and the :class:`PrepareSpec`, whose
    ``seed`` is the sample's), the spring stiffness, the shear direction (+1 / -1) and the
    key of its group in the result file, ``"<prep_key>/s<seed>/k<kappa_m>/<R|L>"``."""

    prep_key: str
    prep: PrepareSpec
    kappa_m: float
    direction: int
    run_key: str


def units(s: dict):
    """Yield a :class:`Unit` (a named tuple ``(prep_key, prep, kappa_m, direction,
    run_key)``) for every curve of a checked spec, in spec order."""
    for pe, ph, ps, gp, ta, pp in itertools.product(
            s["phi_eq"], s["phi"], s["pure_shear"], s["pre_shear"], s["train_amplitude"],
            s["post_pure_shear"]):
        for k in range(s["samples"]):
            seed = s["seed"] + k
            ps_ = _prep_spec(s, pe, ph, ps, gp, ta, pp, seed)
            pkey = (f"phieq{pe:g}_phi{ph:g}_eps{ps:g}_gprep{gp:g}_train{ta:g}x"
                    f"{ps_.train_cycles}_post{pp:g}")
            for km in s["kappa_m"]:
                for d in s["directions"]:
                    yield Unit(pkey, ps_, km, d,
                               f"{pkey}/s{seed}/k{km:g}/{'R' if d > 0 else 'L'}")


def curves_done(path) -> tuple[int, int]:
    """(finished, expected) curves of a result file: its finished runs against the units of
    the spec it holds (readable while a scan is writing it)."""
    with io.open_results(path, mode="r") as rs:
        spec, done = rs.spec, rs.finished_runs()
    want = {u.run_key for u in units(check_spec(dict(spec)))}
    return len(want & done), len(want)


def cache_path(cache_dir, prep_key: str, prep: PrepareSpec) -> str:
    """Cache file of one uncured packing: ``<cache_dir>/<prep_key>_s<seed>.h5``."""
    return os.path.join(cache_dir, f"{prep_key}_s{prep.seed}.h5")


def cached_packing(cache_dir, prep_key: str, prep: PrepareSpec, progress: bool = False,
                   hard_sphere=None) -> State:
    """The uncured packing of ``prep``: read from its cache file (:func:`cache_path`) if
    there, else prepared (:func:`jaxcomposite.prepare.prepare`) and written there
    atomically. ``hard_sphere = (positions (N, d), diameters (N,), cell (d, d))`` is a
    liquid to start from instead of the spec's swap Monte Carlo (e.g. a configuration of
    a long equilibration chain); it is used only when the cache file is absent."""
    path = cache_path(cache_dir, prep_key, prep)
    if os.path.exists(path):
        return io.load_state(path, "uncured")
    prepped = prepare(prep, progress=progress, hard_sphere=hard_sphere)
    os.makedirs(cache_dir, exist_ok=True)  # the cache folder is the scan's own
    write_prepared(path, prepped, prep)  # temporary + atomic rename
    return prepped.uncured


def _prepare_missing(cache_dir, preps, progress):
    """Prepare every packing of ``preps`` [(pkey, PrepareSpec)] missing from the cache,
    the Monte Carlo of samples sharing a preparation batched (one vmapped run); each is
    written to its own cache file as soon as it is cured, so a resume skips it."""
    todo = [(k, ps) for k, ps in preps if not os.path.exists(cache_path(cache_dir, k, ps))]
    if len(todo) < 2:
        return
    liquids = hard_sphere_stage([ps for _, ps in todo], progress=progress)
    for (k, ps), hs in zip(todo, liquids):
        cached_packing(cache_dir, k, ps, progress, hard_sphere=hs)


def _post(state, ps, ctx, kappas=None):
    """Post-cure pure shear of one state, or (``kappas``) the batch over kappa_m values
    sharing the springs of ``state`` (post-cure shear then runs unbatched)."""
    if kappas is not None:
        return bt.with_kappas(state, kappas)
    if ps.post_pure_shear:
        state, _, _ = pr.pure_shear(state, ps.post_pure_shear, ctx)
    return state


def _part(part):
    """(index, count) of this process's share of the work (default: jax.distributed's)."""
    if part is None:
        part = (jax.process_index(), jax.process_count())
    i, n = (int(x) for x in part)
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"part: need 0 <= index < count, got {part}")
    return i, n


def part_path(out: str, part) -> str:
    """Result file of one part: ``R.h5`` itself for a single part, else ``R.part{i}of{n}.h5``."""
    i, n = _part(part)
    if n == 1:
        return out
    root, ext = os.path.splitext(out)
    return f"{root}.part{i}of{n}{ext or '.h5'}"


def merge_parts(out: str, count: int) -> str:
    """Merge the result files of ``count`` parts (:func:`part_path`) into ``out``.

    The parts must hold the same spec (checked through the store's spec hash); runs
    already in ``out`` are kept, so merging is idempotent and may be repeated while
    parts are still running.
    """
    paths = [part_path(out, (i, count)) for i in range(count)]
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise FileNotFoundError(f"merge: part files not found: {missing}")
    with io.open_results(paths[0], mode="r") as first:
        spec = dict(first.spec)
    with io.open_results(out, spec) as store:
        done = store.finished_runs()
        for p in paths:
            with io.open_results(p, spec, mode="r") as src:
                for key in sorted(src.finished_runs() - done):
                    r = src.read_run(key)
                    store.write_run(key, r.attrs, r.curves, states=r.states, extra=r.extra or None)
    return out


def solver_context(s: dict, ctx: pr.Context = pr.Context()) -> pr.Context:
    """``ctx`` with the spec's solver keys (``newton``, ``predict``) applied."""
    if "newton" in s:
        ctx = ctx._replace(params=ctx.params._replace(newton_method=s["newton"]))
    if "predict" in s:
        ctx = ctx._replace(predict=s["predict"])
    return ctx


def _pad_to_devices(kms, ndev):
    """kappa_m list padded (repeating the last value) to a multiple of the device count."""
    return list(kms) + [kms[-1]] * ((-len(kms)) % ndev)


def _my_units(s: dict, p_idx: int, p_cnt: int) -> list:
    """The units of this part: packings (preparation x seed, in spec order) with
    ``index % count == p_idx``."""
    todo = list(units(s))
    packings = list(dict.fromkeys((u.prep_key, u.prep.seed) for u in todo))  # fixed order
    mine = {pk for i, pk in enumerate(packings) if i % p_cnt == p_idx}
    return [u for u in todo if (u.prep_key, u.prep.seed) in mine]


def _group(remaining: list) -> dict:
    """Units by (packing, direction, kappa_m == 0): one batch holds all kappa_m > 0 curves
    of one packing and direction."""
    groups: dict = {}
    for u in remaining:
        groups.setdefault((u.prep_key, u.prep.seed, u.direction, u.kappa_m == 0), []).append(u)
    return groups


def _cost(w0, c0, stats) -> dict:
    """What one host-path curve cost, as run attributes: wall and CPU seconds of this
    process (cure included; for a curve continued from its checkpoint, the part after it),
    Newton steps, factorisations and FIRE iterations (the whole curve's)."""
    return dict(wall_s=time.perf_counter() - w0, cpu_s=time.process_time() - c0,
                newton_steps=int(stats["newton_steps"]),
                factorisations=int(stats["factorisations"]),
                fire_iterations=int(stats["fire_iterations"] + stats["fallback_iterations"]))


def _writer(store, bar, extra_attrs=None):
    """``write(unit, curves, saved)``: one finished curve into the result file."""
    def write(u, curves, saved, cost=None):
        ps_ = u.prep
        attrs = dict(extra_attrs or {}, **(cost or {}), kappa_m=u.kappa_m, phi=ps_.phi, phi_eq=ps_.phi_eq,
                     seed=ps_.seed,
                     dim=ps_.dim, n=ps_.n, direction=u.direction, pure_shear=ps_.pure_shear,
                     pre_shear=ps_.pre_shear, train_amplitude=ps_.train_amplitude,
                     train_cycles=ps_.train_cycles,
                     post_pure_shear=ps_.post_pure_shear,
                     n_unconverged=int(np.sum(~np.asarray(curves["converged"], bool))))
        curves = {k: np.asarray(v, np.float64) for k, v in curves.items()}
        store.write_run(u.run_key, attrs, curves, states=saved)
        if bar is not None:
            bar.update(1)
    return write


def _run_group(us, is_zero, packing, plan, ctx, batch_curves, ndev, write, progress,
               cache=None):
    """Shear every curve of one group (:func:`_group`) from its uncured ``packing``: one by
    one (kappa_m = 0, a single curve, unbatched runs, post-cure pure shear), else as one
    vmapped batch over kappa_m, sharded over ``ndev`` local devices. A host-path curve
    keeps a checkpoint in ``<cache>/curves/`` while it runs, so an interrupted scan goes on
    from inside the curve."""
    strains, save, refine, dgamma_max, host, save_z = plan
    ps, d = us[0].prep, us[0].direction
    if host is not None:  # host trust-region Newton, stress-placed points, one by one
        for u in us:
            w0, c0 = time.perf_counter(), time.process_time()
            state = _post(cure(packing, u.kappa_m), ps, ctx)
            ck = None
            if cache is not None:
                os.makedirs(os.path.join(cache, "curves"), exist_ok=True)
                ck = os.path.join(cache, "curves", u.run_key.replace("/", "~") + ".h5")
            c, sv, _, st = shear_curve_host(state, direction=d, schedule=host,
                                            params=ctx.params, save_at=(),
                                            save_strains=[strains[k] for k in save],
                                            save_z=save_z, return_stats=True,
                                            progress=progress, checkpoint=ck)
            write(u, c, sv, _cost(w0, c0, st))
        return
    if is_zero or len(us) == 1 or not batch_curves or ps.post_pure_shear:
        for u in us:  # each curve is written as soon as it is finished
            state = _post(cure(packing, u.kappa_m), ps, ctx)
            c, sv, _ = pr.shear_curve(state, strains, d, ctx, dgamma_max=dgamma_max,
                                      save_at=save, progress=progress, refine=refine)
            write(u, c, sv)
        return
    kms = [u.kappa_m for u in us]
    base = _post(cure(packing, 1.0), ps, ctx, kappas=_pad_to_devices(kms, ndev))
    if ndev > 1:
        base = bt.shard(base, jax.local_devices())
    cb, svb, _ = bt.shear_curves(base, strains, d, ctx, dgamma_max=dgamma_max,
                                 progress=progress, save_at=save or [0], refine=refine)
    for i, u in enumerate(us):
        c = {k: v[i] for k, v in cb.items()}
        sv = [(k, jax.tree_util.tree_map(lambda x, i=i: x[i], st))
              for k, st in svb] if save else []
        write(u, c, sv)


def run_scan(spec: dict, out: str, progress: bool = False, ctx: pr.Context = pr.Context(),
             batched: bool | str = "auto", part=None, shard: bool = True,
             attrs: dict | None = None):
    """Run (or resume) a scan, writing one result group per finished curve to ``out``.

    With ``batched`` the kappa_m > 0 curves of one packing and direction run as one
    vmapped batch (:mod:`jaxcomposite.protocols`); kappa_m = 0 (no springs) runs alone.
    ``batched="auto"`` batches on accelerators only: on CPU the vmapped lock-step batch
    gains nothing per member (vmapped while-loops run every member until the slowest is
    done, and batched scatter-adds are slower; ``docs/benchmarks.md``), while both give
    the same curves.
    With ``shard`` and several local devices the batch axis is split across them
    (padded to a multiple of the device count; the padding is computed and dropped).

    Several hosts (``part = (index, count)``, by default ``jax.process_index()`` /
    ``jax.process_count()`` after ``jax.distributed.initialize()``): each process runs
    the packings (preparations x seeds, in spec order) with ``index % count == index``
    and writes its own file
    :func:`part_path` (``R.part{i}of{n}.h5``); :func:`merge_parts` (or ``jaxcomposite
    scan SPEC --merge N``) joins them. Every part resumes on its own.

    ``attrs``: extra run attributes written on every run of this call (e.g. where its
    sample came from: ``chain_seed``, ``milestone``, ``phi_J``); the spec's own attributes
    (kappa_m, phi, seed, ...) take precedence. Not part of the spec.
    """
    s = check_spec(spec)
    ctx = solver_context(s, ctx)
    batch_curves = (jax.default_backend() != "cpu") if batched == "auto" else bool(batched)
    p_idx, p_cnt = _part(part)
    out = part_path(out, (p_idx, p_cnt))
    strains = log_schedule(s["strain_min"], s["strain_max"], s["strain_points"])
    save = sorted({i % len(strains) for i in s["save_states"]})
    plan = (strains, save, schedule_refine(s), s["dgamma_max"], host_schedule(s),
            s.get("save_z", ()))
    cache = out + ".cache"
    os.makedirs(cache, exist_ok=True)
    todo = _my_units(s, p_idx, p_cnt)
    with io.open_results(out, s) as store:
        done = store.finished_runs()
        remaining = [u for u in todo if u.run_key not in done]
        bar = None
        if progress:
            from tqdm.auto import tqdm

            print(f"scan: {len(todo)} curves, {len(todo) - len(remaining)} already done",
                  file=sys.stderr)
            bar = tqdm(total=len(remaining), desc="scan curves")
        if batched:
            preps = {(u.prep_key, u.prep.seed): (u.prep_key, u.prep) for u in remaining}
            _prepare_missing(cache, list(preps.values()), progress)
        ndev = jax.local_device_count() if shard else 1
        write = _writer(store, bar, attrs)
        for (pkey, _, _, is_zero), us in _group(remaining).items():
            packing = cached_packing(cache, pkey, us[0].prep, progress)
            _run_group(us, is_zero, packing, plan, ctx, batch_curves, ndev, write, progress,
                       cache)
        if bar is not None:
            bar.close()
    return out
