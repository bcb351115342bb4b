"""The ensemble curve on one common strain schedule (§2 of the analysis convention,
``reproductions/power/CONVENTION.md``).

The curves of an ensemble share one schedule of strains {Gamma_k}. The ensemble curve is
the sample mean of |tau|, G and z_nr at fixed strain, taken only at the strains where the
points of all S samples count (§1): no interpolation, no imputation. The schedule is the
one the runs declare (``schedule=``: the strains every curve was made to record, when the
curves also hold points of their own between them), else the union of the samples'
recorded strains |Gamma| (strains equal within a relative ``rtol`` are one schedule
point); the fraction of it lost is reported. Public names are
re-exported by :mod:`jaxcomposite.analysis`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._convention import PAPER_ATOL, counted_points

KEYS = ("strain", "tau", "G", "z_nr", "converged", "mean_force")


class ScheduleTable(NamedTuple):
    """S curves laid out on their union schedule of K strains (:func:`schedule_table`).

    Fields:
      strain: ``(K,)`` schedule strains |Gamma| (dimensionless), increasing.
      tau: ``(S, K)`` |tau| of each sample at each strain (units of the input; NaN where
        the sample has no point there).
      G: ``(S, K)`` G likewise.
      z_nr: ``(S, K)`` z_nr likewise.
      recorded: ``(S, K)`` bool, the sample recorded a point at the strain.
      counted: ``(S, K)`` bool, that point counts (§1).
    """

    strain: np.ndarray
    tau: np.ndarray
    G: np.ndarray
    z_nr: np.ndarray
    recorded: np.ndarray
    counted: np.ndarray


class EnsembleCurve(NamedTuple):
    """The ensemble curve at fixed strain (§2; :func:`schedule_mean`), M kept strains.

    Fields:
      strain: ``(M,)`` the strains |Gamma_k| where every sample's point counts.
      tau: ``(M,)`` sample mean of |tau| there (units of the input).
      G: ``(M,)`` sample mean of G.
      z_nr: ``(M,)`` sample mean of z_nr.
      n_samples: int, samples S averaged.
      n_schedule: int, strains K of the schedule (union of the recorded strains).
      n_lost: int, K - M, schedule strains where some sample has no counted point.
      fraction_lost: float, n_lost / n_schedule (NaN for an empty schedule).
    """

    strain: np.ndarray
    tau: np.ndarray
    G: np.ndarray
    z_nr: np.ndarray
    n_samples: int
    n_schedule: int
    n_lost: int
    fraction_lost: float


def _on_schedule(grid, strains, rtol):
    """Per curve: (index of each strain in ``grid``, whether it is a grid point within
    rtol)."""
    out = []
    for s in strains:
        k = np.clip(np.searchsorted(grid, s), 0, grid.size - 1)
        k = np.where((k > 0) & (np.abs(grid[k - 1] - s) < np.abs(grid[k] - s)), k - 1, k)
        out.append((k, np.abs(grid[k] - s) <= rtol * np.maximum(s, 1e-300)))
    return out


def _schedule(strains, rtol):
    """Sorted distinct strains (clusters of values equal within rtol) and, per curve,
    the index of each of its strains in them."""
    allv = np.sort(np.concatenate(strains)) if strains else np.empty(0)
    if allv.size == 0:
        return allv, [np.empty(0, int) for _ in strains]
    new = np.concatenate([[True], np.diff(allv) > rtol * np.maximum(allv[1:], 1e-300)])
    grid = allv[new]  # the first (smallest) value of each cluster
    out = []
    for s in strains:
        k = np.searchsorted(grid, s * (1 + rtol) + 1e-300, side="right") - 1
        out.append(np.clip(k, 0, grid.size - 1))
    return grid, out


def schedule_table(curves, atol: float = PAPER_ATOL, rtol: float = 1e-9,
                   schedule=None) -> ScheduleTable:
    """Lay S curves out on their common schedule: ``schedule`` where the runs declare one
    (the strains every curve was made to record, e.g. a host-path scan's
    ``jaxcomposite.scan.common_strains`` and 0; a curve's other points are not schedule
    points and are left out), else the union of their recorded strains.

    Args:
        curves: S dicts of 1-D arrays ``strain``, ``tau``, ``G``, ``z_nr``,
            ``converged``, ``mean_force`` (one curve each, any schedule; the strain enters
            as |Gamma|).
        atol: the absolute force criterion of §1.
        rtol: strains within this relative difference are one schedule point. A sample
            with two points on one schedule point keeps its last.
        schedule: None or the ``(K,)`` increasing strains |Gamma| of the schedule.
    Returns:
        :class:`ScheduleTable`.
    """
    curves = list(curves)
    if not curves:
        raise ValueError("curves: need at least one curve")
    arr = []
    for i, c in enumerate(curves):
        missing = [k for k in KEYS if k not in c]
        if missing:
            raise ValueError(f"curves[{i}]: missing key(s) {missing}")
        a = {k: np.asarray(c[k], float).ravel() for k in KEYS}
        if any(a[k].size != a["strain"].size for k in KEYS):
            raise ValueError(f"curves[{i}]: arrays of unequal length")
        arr.append(a)
    strains = [np.abs(a["strain"]) for a in arr]
    if schedule is None:
        grid, where = _schedule(strains, rtol)
        where = [(k, np.ones(k.size, bool)) for k in where]
    else:
        grid = np.asarray(schedule, float).ravel()
        if grid.size == 0 or np.any(np.diff(grid) <= 0) or grid[0] < 0:
            raise ValueError("schedule: must be increasing strains >= 0")
        where = _on_schedule(grid, strains, rtol)
    S, K = len(arr), grid.size
    out = {k: np.full((S, K), np.nan) for k in ("tau", "G", "z_nr")}
    rec, cnt = np.zeros((S, K), bool), np.zeros((S, K), bool)
    for s, (a, (k, on)) in enumerate(zip(arr, where)):
        m = counted_points(a["converged"], a["mean_force"], a["G"], a["tau"], atol).mask
        for name, v in (("tau", np.abs(a["tau"])), ("G", a["G"]), ("z_nr", a["z_nr"])):
            out[name][s, k[on]] = v[on]  # fancy assignment: the last of duplicates wins
        rec[s, k[on]] = True
        cnt[s, k[on]] = m[on]
    return ScheduleTable(grid, out["tau"], out["G"], out["z_nr"], rec, cnt)


def table_mean(table: ScheduleTable, rows=None) -> EnsembleCurve:
    """The ensemble curve of the samples ``rows`` of a :class:`ScheduleTable` (default:
    all; repeats allowed, as in a bootstrap resample). The schedule is the table's
    strains that some chosen sample recorded."""
    rows = np.arange(table.tau.shape[0]) if rows is None else np.asarray(rows, int)
    rec = table.recorded[rows].any(axis=0)
    keep = table.counted[rows].all(axis=0) & rec
    n_sched = int(rec.sum())
    lost = n_sched - int(keep.sum())
    means = [table.tau[rows][:, keep].mean(axis=0), table.G[rows][:, keep].mean(axis=0),
             table.z_nr[rows][:, keep].mean(axis=0)]
    return EnsembleCurve(table.strain[keep], *means, int(rows.size), n_sched, lost,
                         lost / n_sched if n_sched else np.nan)


def schedule_mean(curves, atol: float = PAPER_ATOL, rtol: float = 1e-9,
                  schedule=None) -> EnsembleCurve:
    """The ensemble curve of §2: sample means of |tau|, G and z_nr at each strain of the
    common schedule where every sample's point counts.

    Args:
        curves: S dicts of 1-D arrays (``strain``, ``tau``, ``G``, ``z_nr``,
            ``converged``, ``mean_force``), as for :func:`schedule_table`; atol, rtol,
            schedule: as there.
    Returns:
        :class:`EnsembleCurve`.

    Examples:
        >>> g = np.geomspace(1e-4, 1e-2, 5)
        >>> one = np.ones(5)
        >>> a = dict(strain=g, tau=g, G=2 * g, z_nr=4 * one, converged=one, mean_force=0 * g)
        >>> b = dict(a, G=4 * g, converged=np.array([1, 1, 0, 1, 1]))
        >>> e = schedule_mean([a, b])
        >>> (e.G / e.strain).round(12).tolist(), e.n_lost, e.fraction_lost
        ([3.0, 3.0, 3.0, 3.0], 1, 0.2)
    """
    return table_mean(schedule_table(curves, atol, rtol, schedule))
