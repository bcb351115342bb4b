"""The stiffening exponent by the fixed analysis convention of
``reproductions/power/CONVENTION.md`` (``experiment = "power"``).

Reads the result files named in the config (``files``, relative to the data root, glob
patterns allowed; a file whose scan is unfinished is left out, with a message). Every run
group of a file is one curve, named by its file and run key; its chain is the ``seed`` of
the file's sidecar ``<file>.json`` when there is one, else the ``s<chain>`` of the file
name's ``s<chain>m<milestone>`` tag. Curves are grouped into ensembles by N, kappa_m and
direction (and pooled over R and L where both exist), and each ensemble gets the
convention's numbers (:mod:`jaxcomposite.analysis`: ``curve_exponent``,
``schedule_table``, ``chain_bootstrap``, ``verdict``, ``other_readings``). Computes
nothing new; the convention's parameters are fixed in the package, not in the config.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from jaxcomposite import analysis, io, scan

from .common import Page, fmt, log, md_table, options, pm, rel

TOP = dict(files=None)
KEYS = ("strain", "tau", "G", "z_nr", "converged", "mean_force")
DIRS = {1: "R", -1: "L"}


def chain_of(path: Path):
    """Chain id of a result file: its sidecar's ``seed``, else the name's s<chain> tag."""
    side = path.with_suffix(".json")
    if side.is_file():
        info = json.loads(side.read_text())
        if "seed" in info:
            return int(info["seed"])
    m = re.match(r"s(\d+)(m[0-9.]+)?$", path.stem)
    if m is None:
        raise SystemExit(f"{rel(path)}: no sidecar .json with a seed and no s<chain>m<milestone>"
                         " tag in the file name: its chain is unknown")
    return int(m.group(1))


def load_curves(where, files):
    """[curve dict] of the finished files: arrays of KEYS (tau~, G~ normalised by G_p),
    with file, run, chain, n, kappa_m, eps (the post-cure pure shear), direction; and the
    files left out."""
    curves, left_out = [], []
    paths = []
    for name in files:  # a name with * or ? is a glob pattern under the data root
        if any(ch in name for ch in "*?["):
            got = sorted(where.data.glob(name))
            if not got:
                log(f"config.toml files: {name} matches no file under {rel(where.data)} (yet)")
            paths += got
            continue
        path = where.file(name)
        if not path.is_file():
            raise SystemExit(f"config.toml files: {name} is not a file under {rel(where.data)}")
        paths.append(path)
    for path in paths:
        done, want = scan.curves_done(path)
        if done < want:
            log(f"{rel(path)}: {done} of {want} curves (unfinished): left out")
            left_out.append(f"`{rel(path)}` ({done} of {want} curves)")
            continue
        chain = chain_of(path)
        with io.open_results(path, mode="r") as rs:
            spec = scan.check_spec(dict(rs.spec))
        # the strains every curve was made to record (a host-path scan), else None: the
        # ensemble schedule is then the union of the recorded strains
        sched = (tuple(np.concatenate([[0.0], scan.common_strains(spec)]))
                 if spec.get("curve") == "host" else None)
        for key, attrs, c in io.iter_runs(path):
            c = {k: np.asarray(c[k], float) for k in KEYS}
            c["tau"], c["G"] = analysis.normalise(c["tau"]), analysis.normalise(c["G"])
            curves.append(dict(c, file=rel(path), run=key, chain=chain, schedule=sched,
                               n=int(attrs["n"]),
                               dim=int(attrs.get("dim", 2)),
                               kappa_m=float(attrs["kappa_m"]),
                               eps=float(attrs.get("post_pure_shear", 0.0)),
                               direction=DIRS[int(attrs.get("direction", 1))]))
    return curves, left_out


def matched(curves, field, values, what):
    """{value: [curves in tag order]}, the tags and their chains: the packings (``tag``)
    holding a curve at every value of ``field`` (e.g. kappa_m, eps); ``what`` names the
    experiment in the message when fewer than 2 do."""
    by = {}
    for c in curves:
        by.setdefault(c["tag"], {})[c[field]] = c
    tags = sorted(t for t, m in by.items() if all(v in m for v in values))
    if len(tags) < 2:
        raise SystemExit(f"{what}: {len(tags)} packing(s) have a finished curve at every "
                         f"{field} of the config: need >= 2")
    return ({v: [by[t][v] for t in tags] for v in values}, tags,
            [by[t][values[0]]["chain"] for t in tags])


def ensembles(curves):
    """{(N, kappa_m, direction): [curves]}, with (N, kappa_m, "R+L") where both exist."""
    out = defaultdict(list)
    for c in curves:
        out[(c["n"], c["kappa_m"], c["direction"])].append(c)
    for n, k in {(n, k) for n, k, _ in out}:
        if (n, k, "R") in out and (n, k, "L") in out:
            out[(n, k, "R+L")] = out[(n, k, "R")] + out[(n, k, "L")]
    return dict(sorted(out.items(), key=lambda kv: (-kv[0][0], kv[0][1], kv[0][2])))


def _curve_row(c, z_iso):
    r = analysis.curve_exponent(c, z_iso)
    cp, reg, a, p = r.counted, r.regime, r.alpha, r.plateau
    return dict(file=c["file"], run=c["run"], chain=c["chain"], n=c["n"],
                kappa_m=c["kappa_m"], direction=c["direction"], points=cp.n_points,
                counted=cp.n_counted, unconverged=cp.n_unconverged, force=cp.n_force,
                nonpositive=cp.n_nonpositive, tau_net=reg.tau_net, tau_iso=reg.tau_iso,
                tau_hi=reg.tau_hi, reaches_iso=reg.reaches_iso, n_regime=r.n_regime,
                per_half_decade=r.per_half_decade, min_window_points=a.min_points,
                alpha=a.alpha, alpha_se=a.alpha_se, tau_lo_win=a.tau_lo, tau_hi_win=a.tau_hi,
                windows=a.n_windows, skipped=a.n_skipped, plateau=p.found,
                plateau_length=p.length, plateau_alpha=p.alpha_p)


def _boot(stat, n_items, chains):
    try:
        return analysis.chain_bootstrap(stat, range(n_items), chains)
    except ValueError as e:  # a single chain: no bootstrap over chains
        log(f"  no bootstrap: {e}")
        return None


def _ensemble_alpha(table, z_iso):
    def stat(rows):
        e = analysis.table_mean(table, list(rows))
        reg = analysis.stiffening_regime(e.tau, e.z_nr, None, z_iso)
        return analysis.largest_window_slope(e.tau, e.G, reg.tau_net, reg.tau_hi).alpha
    return stat


def _finite_mean(v):
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else np.nan


def analyse(curves, z_iso):
    """The convention's numbers of one ensemble, and its per-curve rows."""
    rows = [_curve_row(c, z_iso) for c in curves]
    chains = [c["chain"] for c in curves]
    scheds = {tuple(c["schedule"]) if c["schedule"] is not None else None for c in curves}
    table = analysis.schedule_table(curves, schedule=scheds.pop() if len(scheds) == 1
                                    else None)
    e = analysis.table_mean(table)
    ex = analysis.exponent_of_points(e.tau, e.G, e.z_nr, np.ones(e.tau.size, bool), z_iso)
    per = np.array([r["alpha"] for r in rows])
    b_ens = _boot(_ensemble_alpha(table, z_iso), len(curves), chains)
    b_per = _boot(lambda idx: _finite_mean(per[list(idx)]), len(curves), chains)
    ci95 = b_ens.ci95 if b_ens else (np.nan, np.nan)
    dens = np.array([r["per_half_decade"] for r in rows])
    mins = [r["min_window_points"] for r in rows if r["min_window_points"] >= 0]
    return dict(
        curves=len(curves), chains=len(set(chains)), schedule=e.n_schedule, kept=e.strain.size,
        fraction_lost=e.fraction_lost, ens_per_half_decade=ex.per_half_decade,
        ens_min_window_points=ex.alpha.min_points,
        curve_per_half_decade=float(np.nanmean(dens)) if np.isfinite(dens).any() else np.nan,
        curve_min_window_points=min(mins) if mins else None,
        tau_net=ex.regime.tau_net, tau_iso=ex.regime.tau_iso, tau_hi=ex.regime.tau_hi,
        reaches_iso=ex.regime.reaches_iso,
        alpha=ex.alpha.alpha, alpha_fit_se=ex.alpha.alpha_se, window=(ex.alpha.tau_lo,
                                                                      ex.alpha.tau_hi),
        windows=ex.alpha.n_windows, skipped=ex.alpha.n_skipped,
        boot=_bootdict(b_ens), per_curve=_finite_mean(per),
        per_curve_n=int(np.isfinite(per).sum()), per_curve_boot=_bootdict(b_per),
        plateau=ex.plateau._asdict(), verdict=analysis.verdict(ci95, ex.plateau,
                                                               e.fraction_lost),
        readings=analysis.other_readings(curves, z_iso)._asdict()), rows


def _bootdict(b):
    if b is None:
        return None
    return dict(value=b.value, sd=b.sd, ci68=list(b.ci68), ci95=list(b.ci95),
                n_chains=b.n_chains, n_finite=b.n_finite, n_boot=int(b.replicas.size))


def _iv(ci):
    return "-" if ci is None or not np.all(np.isfinite(ci)) else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def _finite(b):
    """A note when some resamples had no finite statistic (left out of SD and intervals)."""
    if not b or b["n_finite"] == b["n_boot"]:
        return ""
    return f" (finite in {b['n_finite']} of {b['n_boot']} resamples)"


def _summary_row(key, s):
    n, k, d = key
    b, bp, p = s["boot"] or {}, s["per_curve_boot"] or {}, s["plateau"]
    return dict(
        N=n, kappa=f"{k:g}", dir=d, curves=f"{s['curves']} ({s['chains']})",
        dens=f"{fmt(s['ens_per_half_decade'], '.1f')} / {fmt(s['curve_per_half_decade'], '.1f')}",
        minpts=f"{fmt(s['ens_min_window_points'])} / {fmt(s['curve_min_window_points'])}",
        lost=f"{s['kept']} of {s['schedule']} kept ({100 * s['fraction_lost']:.0f} % lost)",
        alpha=pm(s["alpha"], b.get("sd")) + _finite(b),
        ci=f"{_iv(b.get('ci68'))} {_iv(b.get('ci95'))}",
        window=(f"{s['window'][0]:.2e} - {s['window'][1]:.2e}" if np.isfinite(s["alpha"])
                else "-") + f" ({s['skipped']} of {s['windows']} skipped)",
        per=f"{pm(s['per_curve'], bp.get('sd'))} {_iv(bp.get('ci95'))} ({s['per_curve_n']})"
        + _finite(bp),
        plateau=(f"{'yes' if p['found'] else 'no'}: {p['length']:.2f} dec at "
                 f"{fmt(p['alpha_p'], '.2f')}"), verdict=s["verdict"])


SUMMARY_COLS = [
    ("N", "N"), ("kappa", "kappa_m"), ("dir", "dir"), ("curves", "curves (chains)"),
    ("dens", "counted points per half decade in the regime: ensemble / mean per curve"),
    ("minpts", "fewest points in a window: ensemble / any curve"),
    ("lost", "common schedule"), ("alpha", "alpha_max, ensemble +- chain-bootstrap SD"),
    ("ci", "68 % / 95 % interval"), ("window", "its window tau~ (skipped windows)"),
    ("per", "alpha_max per curve, mean +- SD [95 %] (curves)"),
    ("plateau", "longest flat local slope (plateau?)"), ("verdict", "verdict (§7)")]

READINGS = [("convention", "the convention (§4, ensemble curve)"),
            ("anchored_4", "1. windows anchored at data points, >= 4 points"),
            ("anchored_3", "2. the same, >= 3 points"),
            ("no_regime", "3. no regime restriction"),
            ("union_interpolated", "4. ensemble on the union of strains, interpolated"),
            ("stress_binned", "5. ensemble binned at common stress (0.1 decade, >= 4 bins)"),
            ("per_curve_mean", "6. per-curve alpha_max, mean over curves")]


def _readings_md(summ):
    keys = list(summ)
    head = "| reading | " + " | ".join(f"N = {n}, {k:g}, {d}" for n, k, d in keys) + " |"
    lines = [head, "|" + "---|" * (len(keys) + 1)]
    for name, label in READINGS:
        vals = [summ[key]["alpha"] if name == "convention" else summ[key]["readings"][name]
                for key in keys]
        lines.append(f"| {label} | " + " | ".join(fmt(v, ".2f") for v in vals) + " |")
    return "\n".join(lines)


CURVE_COLS = [("file", "file"), ("n", "N"), ("kappa_m", "kappa_m"), ("direction", "dir"),
              ("chain", "chain"), ("points", "points"), ("counted", "counted"),
              ("unconverged", "unconv."), ("force", "mean F > 5e-13"),
              ("nonpositive", "G or tau <= 0"), ("tau_net", "tau~_net"), ("tau_iso", "tau~_iso"),
              ("n_regime", "points in regime"), ("per_half_decade", "per half decade"),
              ("alpha", "alpha_max"), ("skipped", "skipped windows"), ("windows", "windows"),
              ("plateau_length", "flat local slope (dec)"), ("plateau_alpha", "at")]


def _headline(summ):
    n_max = max(n for n, _, _ in summ)
    out = []
    for (n, k, d), s in summ.items():
        pooled = (n, k, "R+L") in summ
        if n == n_max and (d == "R+L" or not pooled):
            out.append(f"- N = {n}, kappa_m = {k:g} ({d}): {s['verdict']}.")
    return "\n".join(out)


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    curves, left_out = load_curves(where, cfg["files"])
    if not curves:
        raise SystemExit("config.toml files: no finished result file")
    summ, rows = {}, []
    for key, members in ensembles(curves).items():
        log(f"ensemble N = {key[0]}, kappa_m = {key[1]:g}, {key[2]}: {len(members)} curves")
        summ[key], r = analyse(members, 2.0 * members[0]["dim"])  # z_iso = 2d
        if key[2] != "R+L":
            rows += r
    md = ["### Verdict by the convention (§7), largest N", "", _headline(summ), "",
          "### Per ensemble", "",
          md_table([_summary_row(k, s) for k, s in summ.items()], SUMMARY_COLS), "",
          "### Other readings (§8; sensitivity only, not used for the verdict)", "",
          _readings_md(summ), "", "### Per curve", "", md_table(rows, CURVE_COLS), ""]
    if left_out:
        md += ["Left out (unfinished): " + ", ".join(left_out) + ".", ""]
    payload = dict(files=sorted({c["file"] for c in curves}), left_out=left_out,
                   ensembles=[dict(n=k[0], kappa_m=k[1], direction=k[2], **s)
                              for k, s in summ.items()], curves=rows)
    return Page("\n".join(md), payload, [])
