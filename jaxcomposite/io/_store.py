"""Crash-safe container behind the result store (see :mod:`jaxcomposite.io`).

(File provenance and attribute values: :mod:`._provenance`; the schema of one run
group: :mod:`._schema`.)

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
import fcntl
import os
import re
import shutil
import uuid

import h5py

from ._atomic import commit

RUNS = "runs"
_KEY_RE = re.compile(r"[A-Za-z0-9_+=,-][A-Za-z0-9_.+=,-]*")
_TMP_RE = re.compile(r"\.(?:part|merge|new)-(\d+)-")


def parts_dir(path) -> str:
    """The companion directory ``<path>.parts`` of the result file ``path``."""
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
    """Total size in bytes of the finished, not yet merged part files of ``path``."""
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


class LockedError(RuntimeError):
    """Another live process holds the writer lock of a result file (one writer per file)."""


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
                raise LockedError(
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
        commit(tmp, final)  # fsync, os.replace, fsync the directory
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    return final


def _rewrite(path: str, edit) -> None:
    """Apply ``edit(h5file)`` to a copy of ``path`` and rename the copy over it
    (fsync'd, atomic): the file is never modified in place, so a kill leaves the old or
    the new file, never a torn one."""
    tmp = _tmp_name(parts_dir(path), "merge")
    try:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            edit(f)
        commit(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)


def merge(path, check_part=None) -> int:
    """Fold every pending part into ``path`` by copy + atomic rename. Returns #merged.

    ``check_part(h5file)`` may raise to refuse a part (e.g. a foreign spec hash).
    The caller holds the :class:`WriterLock`.
    """
    path = os.fspath(path)
    parts = list_parts(path)
    if not parts:
        return 0

    def fold(f):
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

    _rewrite(path, fold)
    for p in parts.values():
        with contextlib.suppress(FileNotFoundError):
            os.remove(p)
    return len(parts)


def annotate(path, updates: dict) -> int:
    """Set attributes of finished run groups of ``path`` by copy + atomic rename, as
    :func:`merge` does (the file is never modified in place). ``updates``:
    ``{run_key: {name: value}}`` (values as h5py stores them). The caller holds the
    :class:`WriterLock` and has merged the pending parts. Returns the runs changed."""
    path = os.fspath(path)
    if not updates:
        return 0

    def set_attrs(f):
        for key, attrs in updates.items():
            g = f[f"{RUNS}/{key}"]
            for k, v in attrs.items():
                g.attrs[k] = v

    _rewrite(path, set_attrs)
    return len(updates)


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
