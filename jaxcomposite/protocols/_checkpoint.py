"""Mid-curve checkpoints of the host curve, and the states a curve keeps (private; used by
:func:`jaxcomposite.protocols.shear_curve_host`).

A host curve of a hard packing can take longer than one sitting. With ``checkpoint=PATH``
the curve writes, at most every ``checkpoint_s`` seconds after a point, everything its loop
needs to go on: the rows so far, the current state and tangent predictor u_na, the loop's
scalars (strain, last step, event flag, Newton steps), the minimiser's trust region and
counters, and the states it may still return. The file is written to a temporary and
renamed over PATH (a kill leaves the old checkpoint or the new one). A call with an
existing PATH whose fingerprint (the start state, direction, schedule, strains, relaxation
parameters) matches continues from it; another curve's checkpoint is refused. The
continued curve takes the same steps; its numbers may differ from an uninterrupted run's
in the last bits (the minimiser's sparsity pattern is rebuilt from the current contacts).
"""

from __future__ import annotations

import hashlib
import json
import os
import time

import h5py
import numpy as np

from ..io import _atomic
from ..io._statefile import load_state, write_state


def fingerprint(state, *parts) -> str:
    """sha256 of the start state's arrays and ``repr`` of the other parts."""
    h = hashlib.sha256()
    for a in (state.positions, state.diameters, state.cell, state.springs):
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    h.update(repr(parts).encode())
    return h.hexdigest()


class Kept:
    """The states a curve may still return (row index -> State): the rows of ``save_at``
    (the last ``m`` rows for negative indices, m >= 1 so the final state is there), the rows
    landing on ``save_strains`` and, per z of ``save_z``, the first row with z_nr >= z."""

    def __init__(self, save_at, save_strains, save_z):
        self.first = {k for k in save_at if k >= 0}
        self.m = max([1] + [-k for k in save_at if k < 0])
        self.strains, self.zs = tuple(save_strains), tuple(save_z)
        self.states, self.pinned, self.z_done = {}, set(), set()

    def add(self, k, row, state):
        g = abs(float(row["strain"]))
        z = float(row["z_nr"])
        hit = k in self.first or any(abs(g - s) <= 1e-9 * max(s, 1e-300) for s in self.strains)
        for zz in self.zs:
            if zz not in self.z_done and z >= zz:
                self.z_done.add(zz)
                hit = True
        if hit:
            self.pinned.add(k)
        self.states[k] = state
        old = k - self.m
        if old >= 0 and old not in self.pinned:
            self.states.pop(old, None)


def save(path, fp, rows, kept: Kept, state, u, loop: dict, region, stats) -> None:
    """Write the checkpoint (module docstring) atomically."""
    with _atomic.atomic_path(path, force=True, what="checkpoint") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["fingerprint"] = fp
            f.attrs["loop"] = json.dumps(loop)
            f.attrs["region"] = json.dumps(list(region))
            f.attrs["stats"] = json.dumps(stats)
            f.attrs["kept"] = json.dumps(dict(first=sorted(kept.first), m=kept.m,
                                              pinned=sorted(kept.pinned),
                                              z_done=sorted(kept.z_done)))
            rg = f.create_group("rows")
            for key in rows[0]:
                rg.create_dataset(key, data=np.asarray([r[key] for r in rows]))
            write_state(f.create_group("state"), state)
            if u is not None:
                f.create_dataset("u", data=np.asarray(u))
            sg = f.create_group("kept")
            for k, st in kept.states.items():
                write_state(sg.create_group(str(k)), st)


def load(path, fp, kept: Kept):
    """The checkpoint at ``path`` as (rows, state, u, loop, region, stats), filling
    ``kept``; None if there is none. Raises ValueError for another curve's checkpoint."""
    if not os.path.exists(path):
        return None
    with h5py.File(path, "r") as f:
        if f.attrs.get("fingerprint") != fp:
            raise ValueError(f"checkpoint: {path!r} belongs to another curve (its start "
                             "state, direction, schedule or parameters differ)")
        loop, region = json.loads(f.attrs["loop"]), tuple(json.loads(f.attrs["region"]))
        stats, kk = json.loads(f.attrs["stats"]), json.loads(f.attrs["kept"])
        rg = f["rows"]
        keys = list(rg.keys())
        cols = {k: rg[k][()] for k in keys}
        rows = [{k: cols[k][i].item() for k in keys} for i in range(len(cols[keys[0]]))]
        state = load_state(f["state"])
        u = f["u"][()] if "u" in f else None
        kept.states = {int(k): load_state(g) for k, g in f["kept"].items()}
    kept.pinned, kept.z_done = set(kk["pinned"]), set(kk["z_done"])
    return rows, state, u, loop, region, stats


class Saver:
    """Writes a checkpoint when ``every_s`` seconds have passed since the last one."""

    def __init__(self, path, fp, every_s):
        self.path, self.fp, self.every = path, fp, float(every_s)
        self.last = time.monotonic()

    def maybe(self, rows, kept, state, u, loop, mini) -> bool:
        if self.path is None or time.monotonic() - self.last < self.every:
            return False
        save(self.path, self.fp, rows, kept, state, u, loop, mini.region, mini.stats)
        self.last = time.monotonic()
        return True

    def done(self):
        if self.path is not None and os.path.exists(self.path):
            os.remove(self.path)
