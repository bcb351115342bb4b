"""HDF5 file contracts (SPEC §6): state files and crash-safe scan result files.

**State** (an HDF5 group or a file root), written by :func:`write_state`, read by
:func:`load_state` (any tool may write one with plain h5py)::

    positions      (N, d) f8   real-space centres, wrapped or not
    diameters      (N,)   f8
    cell           (d, d) f8   columns are the lattice vectors
    springs        (M, 2) i8   optional (absent when M = 0)
    rest_lengths   (M,)   f8   required iff springs
    spring_weights (M,)   f8   optional, written only if not all ones
    attrs: kappa_m (float; 0 when there are no springs), dim (int); extra attrs allowed

On load, a missing ``dim`` is inferred; ``dim != positions.shape[1]`` is an error;
springs without ``kappa_m`` is an error; ``kappa_m > 0`` without springs only *warns*
(it has no effect) and is kept. Non-float64 data is upcast with a warning.

**Result file** (:class:`ResultStore`, :func:`open_results`): root attrs carry provenance
(``spec`` as canonical JSON, ``spec_hash`` = sha256 of it, ``dtype`` = "float64",
``created``, ``host``, ``python``, ``versions`` JSON and ``version_<pkg>`` for
jaxcomposite, jax, jaxlib, jax_md, numpy, h5py). Each finished run is the group
``runs/<key>``::

    attrs: kappa_m, phi, phi_eq, seed, dim, n, direction (+1/-1), any pre-deformation,
           written_utc, host, versions (of the writing process)
    strain, tau, pressure, G, z_nr, n_rattlers, energy, U_na2, mean_force   (L,) 1-D
    <extra curves, e.g. max_force, solve_residual, converged>               (L,) 1-D
    states/step_<k>   state groups (contract above) with attr ``step`` in [0, L)
    extra/...         free-form datasets / subgroups

**Crash safety** (details in :mod:`jaxcomposite.io`): the result file is never
modified in place. Each run is first written to ``<file>.parts/<key>.h5`` via a
temporary + fsync + ``os.replace``; pending parts are folded into the main file by
copying it, appending, fsync and ``os.replace`` over it (geometric schedule: when the
pending bytes reach ``merge_ratio`` x the main size, so total copying is linear), and at
:meth:`ResultStore.close`. SIGKILL at any instant leaves a readable file; every run
under its final name (in the file or in a part) is complete; :func:`finished_runs`,
:func:`iter_runs`, :func:`read_run` see both, so resume loses nothing, and readers in
other processes never see a partial file. Plain-h5py readers of the main file alone
see the runs merged so far (all of them after ``close``/:func:`consolidate`).

Example::

    with open_results("res.h5", spec) as rs:
        for key, job in jobs:
            if key not in rs.finished_runs():
                rs.write_run(key, attrs, curves, states=[(0, s0), (10, s10)])
    for key, attrs, curves in iter_runs("res.h5"): ...
"""

from __future__ import annotations

import json
import os
import socket
from typing import NamedTuple

import h5py
import numpy as np

from . import _provenance as _prov
from . import _schema as _runs
from . import _store
from ._provenance import SpecMismatchError, spec_hash, spec_json
from ._schema import CURVES, RUN_ATTRS
from ._statefile import STATE_REQUIRED, StateFileError, load_state, write_state

# ---------------------------------------------------------------------- result files


class RunRecord(NamedTuple):
    """One run read back from a result file.

    Fields:
      key: the run key (path below ``/runs/``, or the absolute HDF5 path of the group).
      attrs: the run attributes (``RUN_ATTRS`` and any others) as plain Python values.
      curves: name -> ``(L,)`` array, every curve of the run (``CURVES`` and extra ones).
      states: ``[(step, State), ...]`` sorted by step, the saved states.
      extra: the free-form ``extra/`` tree as a nested dict.
    """

    key: str
    attrs: dict
    curves: dict
    states: list
    extra: dict


class ResultStore:
    """Writer (or reader, ``mode="r"``) of one crash-safe result file.

    Args:
      path: the result file ``R.h5`` (parts live in ``R.h5.parts/`` meanwhile).
      spec: the scan spec (JSON-able dict). Required to create the file; if the file
        exists its ``spec_hash`` must match (else :class:`SpecMismatchError`, nothing is
        touched); ``None`` adopts the file's spec.
      mode: ``"a"``/``"w"`` create or resume, ``"x"`` create only, ``"r"`` read only.
        An existing file is never truncated.
      merge_ratio: merge pending parts into the file when their bytes reach this
        fraction of the file size (and always at :meth:`close`).
    """

    def __init__(self, path, spec: dict | None = None, mode: str = "a",
                 merge_ratio: float = 0.25):
        if mode not in ("r", "a", "w", "x", "w-"):
            raise ValueError(f"mode: expected one of 'r', 'a', 'w', 'x', got {mode!r}")
        self.path, self.mode, self.merge_ratio = os.fspath(path), mode, float(merge_ratio)
        self._lock = None
        exists = os.path.exists(self.path)
        if mode == "r" and not exists:
            raise FileNotFoundError(f"results file {self.path!r} does not exist")
        if mode in ("x", "w-") and exists:
            raise FileExistsError(f"results file {self.path!r} exists (mode 'x')")
        if mode != "r":
            self._lock = _store.WriterLock(self.path)
            self._lock.acquire()
        try:
            if mode != "r":
                _store.clean_stale(self.path)
                if not os.path.exists(self.path):
                    if spec is None:
                        raise ValueError(f"spec: required to create results file {self.path!r}")
                    _store.create_main(self.path, _prov.provenance(spec))
            root = _prov.check_root(self.path, spec, writing=mode != "r")
            self.attrs = root
            self.spec = json.loads(root["spec"])
            if mode != "r":
                for part in _store.list_parts(self.path).values():  # stale foreign parts?
                    with h5py.File(part, "r") as pf:
                        self._check_part(pf)
                self._done = finished_runs(self.path)
                self._pending = _store.pending_bytes(self.path)
                self._maybe_merge()
        except BaseException:
            self._release(remove_dir=True)
            raise

    def _release(self, remove_dir=False):
        if self._lock is not None:
            self._lock.release(remove_dir)
            self._lock = None

    def _maybe_merge(self):
        if self._pending and self._pending >= self.merge_ratio * os.path.getsize(self.path):
            self.consolidate()

    def _check_part(self, pf):
        if _prov.pyval(pf.attrs.get("spec_hash", "")) != self.attrs["spec_hash"]:
            raise SpecMismatchError(f"part file {pf.filename!r} belongs to another spec")

    def consolidate(self) -> int:
        """Merge pending parts into the file now (atomic). Returns how many."""
        if self._lock is None:
            raise ValueError(f"results file {self.path!r}: store is read-only or closed")
        n = _store.merge(self.path, self._check_part)
        self._pending = 0
        return n

    def write_run(self, run_key: str, attrs: dict, curves: dict, states=(), extra=None):
        """Write one finished run atomically as ``runs/<run_key>`` (see module docstring).

        Args:
          run_key: ``/``-separated components of ``[A-Za-z0-9_.+=,-]``; must be new.
          attrs: at least ``kappa_m, phi, phi_eq, seed, dim, n, direction`` (+1/-1).
          curves: 1-D arrays of equal length L, at least the names in ``CURVES``.
          states: ``[(step, State), ...]`` with ``0 <= step < L``, stored in ``states/``.
          extra: ``{name: array | scalar | str | dict}`` stored under ``extra/``.
        """
        if self._lock is None:
            raise ValueError(f"results file {self.path!r}: store is read-only or closed")
        key = _store.check_key(run_key)
        a = _runs.check_run_attrs(attrs)
        c = _runs.check_curves(curves)
        sts = _runs.check_states(states, a, len(c["strain"]))
        if key in self._done:
            raise ValueError(f"run {key!r} is already finished in {self.path!r}; "
                             "not overwriting (skip it on resume: finished_runs)")
        a = {"written_utc": _prov.now_utc(), "host": socket.gethostname(),
             "versions": json.dumps(_prov.package_versions(), sort_keys=True), **a}

        def fill(g):
            for k, v in a.items():
                g.attrs[k] = v
            for k, v in c.items():
                g.create_dataset(k, data=v)
            sg = g.create_group("states")
            for step, st in sts:
                name, j = f"step_{step}", 1
                while name in sg:
                    name, j = f"step_{step}_{j}", j + 1
                write_state(sg.create_group(name), st, step=step)
            if extra:
                _runs.write_tree(g.create_group("extra"), extra)

        root = {"format": _prov.FORMAT, "spec_hash": self.attrs["spec_hash"], "key": key}
        part = _store.write_part(self.path, key, root, fill)
        self._done.add(key)
        self._pending += os.path.getsize(part)
        self._maybe_merge()

    def annotate(self, run_key: str, attrs: dict, overwrite: bool = False) -> dict:
        """Add attributes to a finished run: a measurement made after it (e.g. the
        packing's ``phi_J``). An attribute the run holds already is kept unless its value
        is NaN or ``overwrite``; the file is rewritten atomically (pending parts merged
        first). Returns the attributes set (empty: nothing to change).

        Raises:
          KeyError: ``run_key`` is not a finished run of the file.
          ValueError: the store is read-only or closed.
        """
        if self._lock is None:
            raise ValueError(f"results file {self.path!r}: store is read-only or closed")
        key = _store.check_key(run_key)
        self.consolidate()
        with h5py.File(self.path, "r") as f:
            g = f.get(f"{_store.RUNS}/{key}")
            if not isinstance(g, h5py.Group):
                raise KeyError(f"run {key!r}: not a finished run of {self.path!r}")
            old = {k: _prov.pyval(v) for k, v in g.attrs.items()}

        def keep(k):
            v = old.get(k)
            return (k in old and not overwrite
                    and not (isinstance(v, float) and np.isnan(v)))

        new = {k: _prov.attr_value(k, v) for k, v in attrs.items() if not keep(k)}
        _store.annotate(self.path, {key: new} if new else {})
        return new

    def finished_runs(self) -> set[str]:
        return set(self._done) if self._lock is not None else finished_runs(self.path)

    def iter_runs(self):
        return iter_runs(self.path)

    def read_run(self, key: str) -> RunRecord:
        return read_run(self.path, key)

    def close(self, merge: bool = True) -> None:
        """Merge pending parts (if ``merge``) and release the writer lock."""
        if self._lock is not None:
            if merge:
                self.consolidate()
            self._release(remove_dir=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _record(key, g) -> RunRecord:
    states = []
    if isinstance(g.get("states"), h5py.Group):
        for sg in g["states"].values():
            states.append((int(_prov.pyval(sg.attrs["step"])), load_state(sg)))
    states.sort(key=lambda t: t[0])
    extra = _runs.read_tree(g["extra"]) if isinstance(g.get("extra"), h5py.Group) else {}
    attrs = {k: _prov.pyval(v) for k, v in g.attrs.items()}
    return RunRecord(key, attrs, _runs.curves(g), states, extra)


def open_results(path, spec: dict | None = None, mode: str = "a", **kw) -> ResultStore:
    """Open (create or resume) a result file; see :class:`ResultStore`."""
    return ResultStore(path, spec, mode, **kw)


def write_run(path, run_key: str, attrs: dict, curves: dict, states=(), extra=None) -> None:
    """One-shot :meth:`ResultStore.write_run` on an existing result file (or a store).

    Parts are merged on the geometric schedule only; call :func:`consolidate` at the end.
    """
    if isinstance(path, ResultStore):
        return path.write_run(run_key, attrs, curves, states, extra)
    if not os.path.exists(path):
        raise FileNotFoundError(f"results file {os.fspath(path)!r} does not exist; "
                                "create it with open_results(path, spec)")
    rs = ResultStore(path, None, "a")
    try:
        rs.write_run(run_key, attrs, curves, states, extra)
    finally:
        rs.close(merge=False)


def consolidate(path) -> None:
    """Merge all pending parts of ``path`` into it (e.g. after a crash)."""
    ResultStore(path, None, "a").close()


def finished_runs(path) -> set[str]:
    """Keys of the complete runs under ``runs/`` (file + pending parts); empty if no file."""
    if not os.path.exists(path):
        return set()
    return set(_store.snapshot(path, lambda f: dict.fromkeys(
        k for k, _ in _runs.walk(f, only_runs_group=True))))


def iter_runs(path):
    """Yield ``(key, attrs, curves)`` for every run group anywhere in the file.

    A run group is any group holding all ``CURVES`` datasets (other tools may use their
    own hierarchy); key is the path below ``/runs/``, else the absolute group path.
    ``curves`` holds every 1-D dataset of the group with the length of ``strain``.
    """
    def visit(f):
        return {k: ({a: _prov.pyval(v) for a, v in g.attrs.items()}, _runs.curves(g))
                for k, g in _runs.walk(f)}

    got = _store.snapshot(path, visit)
    for k in sorted(got):
        yield (k, *got[k])


def read_run(path, key: str) -> RunRecord:
    """Everything of one run: attrs, curves, ``[(step, State)]`` and extra."""
    where = key if key.startswith("/") else f"/{_store.RUNS}/{key}"

    def visit(f):
        g = f.get(where)
        return {key: _record(key, g)} if isinstance(g, h5py.Group) and _runs.is_run(g) else {}

    got = _store.snapshot(path, visit)
    if key not in got:
        raise KeyError(f"results file {os.fspath(path)!r}: no complete run {key!r}")
    return got[key]


__all__ = [
    "CURVES", "RUN_ATTRS", "STATE_REQUIRED", "ResultStore", "RunRecord", "SpecMismatchError",
    "StateFileError", "consolidate", "finished_runs", "iter_runs", "load_state",
    "open_results", "read_run", "spec_hash", "spec_json", "write_run", "write_state",
]
