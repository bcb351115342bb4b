"""Crash-safe container behind the result store (see :mod:`jaxcomposite.io`).

A result file ``R.h5`` is never modified in place. Its companion directory ``R.h5.parts/``
holds one small HDF5 *part file* per finished run plus a lock file:

* ``write_part``: the run is written to ``R.h5.parts/.part-<pid>-<uid>.h5``, closed,
  fsync'ed, then renamed (``os.replace``, atomic on POSIX) to ``<key>.h5``. A part file
  under its final name is therefore always complete; a killed write leaves only a
  dot-named temporary that readers ignore and the next writer deletes.
* ``merge``: under the lock, ``R.h5`` is copied to ``.merge-<pid>.h5``, every pending
  part's group is copied in, the copy is closed and fsync'ed and renamed over ``R.h5``;
  only then are the merged part files deleted. A kill at any instant leaves either the
  old or the new ``R.h5`` (both complete) and no finished run only in a deleted part.
  A run present both in ``R.h5`` and as a part (kill between rename and delete) is the
  same data; the next merge drops the part.
* Readers list the parts *before* opening ``R.h5``; a listed part that vanished was
  merged into a newer ``R.h5``, which is then read once more (``R.h5`` only grows), so
  no finished run is missed, nothing is retried forever, and no half file is ever seen.

Keys map to file names by ``/`` -> ``~`` (keys are limited to ``[A-Za-z0-9_.+=,-]`` and
``/``, no component starting with ``.``). One writing process per result file: the
writer holds an exclusive ``flock`` on ``R.h5.parts/.lock`` for its lifetime (released
by the kernel when the process dies, SIGKILL included); readers take no lock.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import functools
import hashlib
import json
import os
import platform
import re
import shutil
import socket
import uuid
import warnings
from importlib.metadata import PackageNotFoundError, version

import h5py
import numpy as np

RUNS = "runs"
FORMAT = "jaxcomposite.results/1"
CURVES = ("strain", "tau", "pressure", "G", "z_nr", "n_rattlers", "energy", "U_na2",
          "mean_force")
RUN_ATTRS = ("kappa_m", "phi", "phi_eq", "seed", "dim", "n", "direction")
PACKAGES = ("jaxcomposite", "jax", "jaxlib", "jax_md", "numpy", "h5py")
_KEY_RE = re.compile(r"[A-Za-z0-9_+=,-][A-Za-z0-9_.+=,-]*")
_TMP_RE = re.compile(r"\.(?:part|merge|new)-(\d+)-")


def parts_dir(path) -> str:
    return os.fspath(path) + ".parts"


def check_key(key: str) -> str:
    """Validate a run key: ``/``-separated components of ``[A-Za-z0-9_.+=,-]``."""
    if not isinstance(key, str) or not key:
        raise ValueError(f"run_key: expected a non-empty string, got {key!r}")
    for c in key.split("/"):
        if not _KEY_RE.fullmatch(c) or c in ("states", "extra"):
            raise ValueError(
                f"run_key: {key!r} is invalid; use '/'-separated components of "
                "[A-Za-z0-9_.+=,-], not starting with '.' (nor 'states'/'extra')"
            )
    return key


def _fsync(p: str) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _tmp_name(d: str, kind: str) -> str:
    return os.path.join(d, f".{kind}-{os.getpid()}-{uuid.uuid4().hex[:8]}.h5")


def list_parts(path) -> dict[str, str]:
    """Finished, not yet merged runs: ``{key: part file path}``."""
    d = parts_dir(path)
    try:
        names = os.listdir(d)
    except FileNotFoundError:
        return {}
    return {
        n[:-3].replace("~", "/"): os.path.join(d, n)
        for n in names
        if n.endswith(".h5") and not n.startswith(".")
    }


def pending_bytes(path) -> int:
    tot = 0
    for p in list_parts(path).values():
        with contextlib.suppress(FileNotFoundError):
            tot += os.path.getsize(p)
    return tot


def clean_stale(path) -> None:
    """Delete temporaries left by dead processes (by pid in the name)."""
    d = parts_dir(path)
    with contextlib.suppress(FileNotFoundError):
        for n in os.listdir(d):
            m = _TMP_RE.match(n)
            if m and not _alive(int(m.group(1))):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(os.path.join(d, n))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class WriterLock:
    """Exclusive, non-blocking ``flock`` on ``R.h5.parts/.lock`` for the writer's lifetime."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self.fd = None

    def acquire(self) -> None:
        d = parts_dir(self.path)
        lock = os.path.join(d, ".lock")
        for _ in range(20):
            os.makedirs(d, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise RuntimeError(
                    f"results file {self.path!r} is being written by another process "
                    f"(lock {lock!r} is held); one writer per file"
                ) from None
            try:  # the lock file may have been removed by a closing writer: retry
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                return
            os.close(fd)
        raise RuntimeError(f"could not lock {lock!r}")

    def release(self, remove_dir: bool = False) -> None:
        if self.fd is None:
            return
        d = parts_dir(self.path)
        if remove_dir and not [n for n in os.listdir(d) if n != ".lock"]:
            with contextlib.suppress(OSError):
                os.remove(os.path.join(d, ".lock"))
                os.rmdir(d)
        os.close(self.fd)
        self.fd = None


def create_main(path, attrs: dict) -> bool:
    """Atomically create ``path`` with root ``attrs`` and an empty ``runs`` group.

    Returns False (and leaves the file alone) if it already exists.
    """
    path = os.fspath(path)
    if os.path.exists(path):
        return False
    d = parts_dir(path)
    os.makedirs(d, exist_ok=True)
    tmp = _tmp_name(d, "new")
    try:
        with h5py.File(tmp, "w") as f:
            for k, v in attrs.items():
                f.attrs[k] = v
            f.create_group(RUNS)
        _fsync(tmp)
        try:
            os.link(tmp, path)  # fails if a concurrent creator won
        except FileExistsError:
            return False
        except OSError:  # file system without hard links
            if os.path.exists(path):
                return False
            os.replace(tmp, path)
        _fsync(os.path.dirname(os.path.abspath(path)))
        return True
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)


def write_part(path, key: str, root_attrs: dict, fill) -> str:
    """Write run ``key`` atomically as a part file; ``fill(group)`` writes its content."""
    d = parts_dir(path)
    os.makedirs(d, exist_ok=True)
    final = os.path.join(d, key.replace("/", "~") + ".h5")
    tmp = _tmp_name(d, "part")
    try:
        with h5py.File(tmp, "w") as f:
            for k, v in root_attrs.items():
                f.attrs[k] = v
            fill(f.create_group(f"{RUNS}/{key}"))
        _fsync(tmp)
        os.replace(tmp, final)
        _fsync(d)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    return final


def merge(path, check_part=None) -> int:
    """Fold every pending part into ``path`` by copy + atomic rename. Returns #merged.

    ``check_part(h5file)`` may raise to refuse a part (e.g. a foreign spec hash).
    The caller holds the :class:`WriterLock`.
    """
    path = os.fspath(path)
    parts = list_parts(path)
    if not parts:
        return 0
    tmp = _tmp_name(parts_dir(path), "merge")
    try:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            runs = f.require_group(RUNS)
            for key, p in sorted(parts.items()):
                if key in runs:  # merged before a kill that preceded the delete
                    continue
                with h5py.File(p, "r") as pf:
                    if check_part is not None:
                        check_part(pf)
                    head, _, name = key.rpartition("/")
                    parent = runs.require_group(head) if head else runs
                    parent.copy(pf[f"{RUNS}/{key}"], name)
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync(os.path.dirname(os.path.abspath(path)))
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    for p in parts.values():
        with contextlib.suppress(FileNotFoundError):
            os.remove(p)
    return len(parts)


def snapshot(path, visit) -> dict:
    """Consistent read of main file + pending parts.

    ``visit(h5file) -> dict`` extracts what is wanted from one file (keys are run keys);
    the main file wins over parts on duplicate keys. Parts are listed *before* the main
    file is opened; a listed part that vanished was merged into a newer main file, which
    is then read once more (the main file only grows), so at most two main reads.
    """
    path = os.fspath(path)
    parts = list_parts(path)
    with h5py.File(path, "r") as f:
        out = visit(f)
    gone = False
    for key, p in sorted(parts.items()):
        if key not in out:
            try:
                with h5py.File(p, "r") as pf:
                    for k, v in visit(pf).items():
                        out.setdefault(k, v)
            except FileNotFoundError:
                gone = True
    if gone:
        with h5py.File(path, "r") as f:
            newer = visit(f)
        out = {**out, **newer}
    return out


# ------------------------------------------------------------- values and provenance


def attr_value(name, v):
    """Python/numpy value -> something h5py stores as an attribute (dict -> JSON)."""
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True, default=_json_default)
    if isinstance(v, (str, bytes, bool, int, float, np.generic)):
        return v
    a = np.asarray(v)
    if a.dtype.kind not in "biuf":
        raise TypeError(f"attribute {name!r}: unsupported value {v!r}")
    return a


def pyval(v):
    """h5py attribute -> plain Python (str, int, float, bool) where 0-d."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic) or (isinstance(v, np.ndarray) and v.ndim == 0):
        return v.item()
    return v


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"spec: value {o!r} of type {type(o).__name__} is not JSON-serialisable")


def spec_json(spec: dict) -> str:
    """Canonical JSON of a scan spec (sorted keys, no whitespace)."""
    return json.dumps(spec, sort_keys=True, separators=(",", ":"), default=_json_default)


def spec_hash(spec: dict) -> str:
    """sha256 hex digest of :func:`spec_json`."""
    return hashlib.sha256(spec_json(spec).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    out = []
    for p in PACKAGES:
        try:
            out.append((p, version(p)))
        except PackageNotFoundError:
            out.append((p, "not installed"))
    return tuple(out)


def package_versions() -> dict[str, str]:
    return dict(_versions())


def now_utc() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def provenance(spec: dict) -> dict:
    """Root attributes of a new result file."""
    v = package_versions()
    return {"format": FORMAT, "dtype": "float64", "spec": spec_json(spec),
            "spec_hash": spec_hash(spec), "created": now_utc(),
            "host": socket.gethostname(), "python": platform.python_version(),
            "versions": json.dumps(v, sort_keys=True),
            **{f"version_{p}": s for p, s in v.items()}}


class SpecMismatchError(ValueError):
    """The result file exists and was made from a different scan spec."""


def check_root(path: str, spec, writing: bool) -> dict:
    """Root attrs of an existing result file, checked against ``spec`` (None: any)."""
    with h5py.File(path, "r") as f:
        root = {k: pyval(v) for k, v in f.attrs.items()}
    if "spec_hash" not in root:
        if writing:
            raise ValueError(f"{path!r} is not a jaxcomposite results file "
                             "(no 'spec_hash' attribute); refusing to write to it")
        root.setdefault("spec", "null")
    elif spec is not None and spec_hash(spec) != root["spec_hash"]:
        old, new = json.loads(root["spec"]), json.loads(spec_json(spec))
        diff = sorted(k for k in {*old, *new} if old.get(k) != new.get(k)) if (
            isinstance(old, dict) and isinstance(new, dict)) else "?"
        raise SpecMismatchError(
            f"results file {path!r} was written for a different spec (stored "
            f"hash {root['spec_hash'][:12]}, given {spec_hash(spec)[:12]}; differing "
            f"keys: {diff}); refusing to mix or overwrite. Use another file name.")
    now, old = package_versions(), json.loads(root.get("versions", "{}"))
    if writing and old and old != now:
        warnings.warn(f"results file {path!r}: resuming with package versions {now} "
                      f"(file created with {old}); each run records its own", stacklevel=3)
    return root


# -------------------------------------------------------------------- run validation


def _is_num(x) -> bool:
    return np.ndim(x) == 0 and np.asarray(x).dtype.kind in "biuf"


def check_run_attrs(attrs: dict) -> dict:
    """Required run attributes present and sane; returns h5py-ready values."""
    if not isinstance(attrs, dict):
        raise TypeError(f"attrs: expected a dict, got {type(attrs).__name__}")
    missing = [k for k in RUN_ATTRS if k not in attrs]
    if missing:
        raise ValueError(f"attrs: missing required run attribute(s) {missing} "
                         f"(required: {', '.join(RUN_ATTRS)})")
    out = {k: attr_value(k, v) for k, v in attrs.items()}
    for k in ("kappa_m", "phi", "phi_eq"):
        x = out[k]
        if not (_is_num(x) and np.isfinite(x) and float(x) >= 0):
            raise ValueError(f"attrs: {k} must be a finite number >= 0, got {x!r}")
        out[k] = float(x)
    for k, lo in (("seed", None), ("dim", 2), ("n", 2)):
        x = out[k]
        if not _is_num(x) or not np.isfinite(x) or float(x) != int(x):
            raise ValueError(f"attrs: {k} must be an integer, got {x!r}")
        out[k] = int(x)
    if out["dim"] not in (2, 3):
        raise ValueError(f"attrs: dim must be 2 or 3, got {out['dim']}")
    if out["n"] < 2:
        raise ValueError(f"attrs: n must be >= 2, got {out['n']}")
    dirn = out["direction"]
    if not _is_num(dirn) or float(dirn) not in (1.0, -1.0):
        raise ValueError(f"attrs: direction must be +1 or -1, got {dirn!r}")
    out["direction"] = int(dirn)
    return out


def check_states(states, attrs: dict, length: int) -> list:
    """``[(step, State)]`` with integer ``0 <= step < length`` and the run's (n, dim)."""
    from ._state import State

    out = []
    for step, st in states:
        if not isinstance(st, State):
            raise TypeError(f"states: expected (step, State) pairs, got {type(st)}")
        if not _is_num(step) or int(step) != step or not 0 <= step < length:
            raise ValueError(f"states: step {step!r} outside [0, {length}) of the curves")
        if st.dim != attrs["dim"] or st.n != attrs["n"]:
            raise ValueError(f"states: state at step {step} has (n, dim) = "
                             f"({st.n}, {st.dim}), attrs say ({attrs['n']}, {attrs['dim']})")
        out.append((int(step), st))
    return out


def check_curves(curves: dict) -> dict[str, np.ndarray]:
    """All required curves present, 1-D, numeric, equal length; floats as float64."""
    if not isinstance(curves, dict):
        raise TypeError(f"curves: expected a dict, got {type(curves).__name__}")
    missing = [k for k in CURVES if k not in curves]
    if missing:
        raise ValueError(f"curves: missing required curve(s) {missing} "
                         f"(required: {', '.join(CURVES)})")
    out, lengths = {}, {}
    for k, v in curves.items():
        a = np.asarray(v)
        if a.ndim != 1 or a.dtype.kind not in "biuf":
            raise ValueError(f"curves: {k!r} must be a 1-D numeric array, got shape "
                             f"{a.shape} dtype {a.dtype}")
        out[k] = a.astype(np.int64 if a.dtype.kind in "iu" else
                          np.float64 if a.dtype.kind == "f" else bool)
        lengths[k] = a.shape[0]
    if len(set(lengths.values())) != 1 or lengths["strain"] == 0:
        raise ValueError(f"curves: need equal, non-zero lengths, got {lengths}")
    return out


# ------------------------------------------------------------------ group helpers


def write_tree(g, tree: dict):
    for k, v in tree.items():
        if isinstance(v, dict):
            write_tree(g.create_group(k), v)
        elif isinstance(v, (str, bytes)):
            g.create_dataset(k, data=v)
        else:
            a = np.asarray(v)
            if a.dtype.kind not in "biuf":
                raise TypeError(f"extra: {k!r} has unsupported value of dtype {a.dtype}")
            g.create_dataset(k, data=a.astype(np.float64) if a.dtype.kind == "f" else a)


def read_tree(g) -> dict:
    out = {}
    for k, v in g.items():
        if isinstance(v, h5py.Group):
            out[k] = read_tree(v)
        elif h5py.check_string_dtype(v.dtype):
            out[k] = v.asstr()[()]
        else:
            out[k] = v[()]
    return out


def is_run(g) -> bool:
    return all(g.get(n, getclass=True) is h5py.Dataset for n in CURVES)


def walk(g, only_runs_group=False):
    """Yield (key, group) of every run group at or below ``g`` (not inside a run's
    ``states``/``extra``). Key: path below ``/runs/``, else the absolute HDF5 path."""
    stack = [g.get("/" + RUNS)] if only_runs_group else [g]
    if not isinstance(stack[0], h5py.Group):
        return
    while stack:
        grp = stack.pop()
        run = is_run(grp)
        if run:
            name = grp.name
            pre = "/" + RUNS + "/"
            yield (name[len(pre):] if name.startswith(pre) else name), grp
        for k in grp:
            if not (run and (k in ("states", "extra") or k in CURVES)) and grp.get(
                    k, getclass=True) is h5py.Group:
                stack.append(grp[k])


def curves(g) -> dict:
    n = g["strain"].shape[0] if g["strain"].ndim == 1 else None
    return {k: v[()] for k, v in g.items()
            if isinstance(v, h5py.Dataset) and v.ndim == 1 and v.shape[0] == n}
