"""Colours, line styles, labels in words, titles and notes shared by the figures of
:mod:`jaxcomposite.plots`.

One meaning per line style throughout: solid and dashed are the shear directions
(+ and -) of a family, dash-dot is a model prediction drawn beside the data, and grey
dotted lines are references (z_iso, guide slopes, exponents 3/2 and 2/3).
"""

from __future__ import annotations

import logging
import re

import numpy as np
from matplotlib import colormaps
from matplotlib.ticker import NullFormatter

_log = logging.getLogger("jaxcomposite.plots")


def _is_num(k) -> bool:
    return isinstance(k, (int, float, np.integer, np.floating)) and not isinstance(k, bool)

#: line style of each shear direction; predictions and references use the two below
DIRECTION_LS = {1: "-", -1: "--"}
PREDICTION_LS = "-."
REFERENCE = dict(color="0.4", ls=":", lw=1.0)

#: axis labels that state the normalisation by the particle modulus G_p
TAU_LABEL = r"$\tilde\tau = \tau / G_p$"
G_LABEL = r"$\tilde G = G / G_p$"

_NAMES = {"kappa_m": r"$\kappa_m$", "phi_eq": r"$\phi_{eq}$", "phi": r"$\phi$",
          "eps": r"$\varepsilon$", "gamma_prep": r"$\Gamma_{prep}$",
          "Gamma_prep": r"$\Gamma_{prep}$", "eps_post": r"$\varepsilon_{post}$",
          "amplitude": r"$A$", "n": r"$N$", "dim": "d"}


def fmt_num(v) -> str:
    """A number as a short string: 3 significant digits, exponents without padding
    (``1e-06`` -> ``1e-6``, ``2.5e+03`` -> ``2.5e3``)."""
    if not _is_num(v):
        return str(v)
    if not np.isfinite(float(v)):
        return str(float(v))
    if float(v) == int(v) and abs(v) < 1e4:
        return str(int(v))
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m[1] == "-" else "") + m[2],
                  f"{float(v):.3g}")


def param_label(name: str, value) -> str:
    """``name = value`` in words for a legend (``direction`` as ``direction +`` / ``-``).

    Examples:
      >>> param_label("kappa_m", 1e-06), param_label("direction", -1)
      ('$\\\\kappa_m$ = 1e-6', 'direction -')
    """
    if name == "direction" and _is_num(value):
        return "direction " + ("+" if value > 0 else "-")
    return f"{_NAMES.get(name, name)} = {fmt_num(value)}"


def styles(keys, colour_values=None, linestyles=None, name="kappa_m"):
    """key -> dict(color, ls, label): numeric keys on a log (or linear) viridis scale,
    labelled ``name = key`` in words; string keys are labels already."""
    keys = list(keys)
    vals = {k: (colour_values or {}).get(k, k) for k in keys}
    num = [float(v) for v in vals.values() if _is_num(v)]
    pos = [v for v in num if v > 0]
    # log scale (zero drawn black) for keys spanning a decade or more, like kappa_m; else
    # linear. Beside a black zero the positive keys start at viridis(0.3): its dark end
    # is not told apart from black.
    use_log = bool(pos) and min(num) >= 0 and max(pos) >= 10 * min(pos)
    c0 = 0.3 if use_log and 0.0 in num else 0.0
    out = {}
    for i, k in enumerate(keys):
        v = vals[k]
        if _is_num(v) and num and len(set(num)) > 1:
            if use_log and v > 0:
                lo, hi = np.log10(min(pos)), np.log10(max(pos))
                t = 0.0 if hi == lo else (np.log10(v) - lo) / (hi - lo)
            elif use_log:
                t = None
            else:
                t = (v - min(num)) / (max(num) - min(num))
            color = "k" if t is None else colormaps["viridis"](c0 + (0.9 - c0) * t)
        else:
            color = colormaps["tab10"](i % 10)
        label = param_label(name, k) if _is_num(k) else str(k)
        out[k] = dict(color=color, ls=(linestyles or {}).get(k, "-"), label=label)
    return out


def _span(values) -> str | None:
    vals = sorted({v for v in values if v is not None}, key=lambda v: (not _is_num(v), v))
    if not vals:
        return None
    if len(vals) == 1 or not all(_is_num(v) for v in vals):
        return fmt_num(vals[0]) if len(vals) == 1 else None
    return f"{fmt_num(vals[0])}-{fmt_num(vals[-1])}"


def describe(runs, curves) -> str:
    """Figure title from the runs' attributes: dimension, N, phi_eq, phi, samples per curve.

    ``runs``: ``read_runs`` output ``[(name, attrs, curves)]``; ``curves``: the families
    ``{key: [run, ...]}`` (for the sample counts)."""
    attrs = [a for _, a, _ in runs]
    parts = []
    dim = _span(a.get("dim") for a in attrs)
    if dim is not None:
        parts.append(f"{dim}D")
    for key, sym in (("n", "N"), ("phi_eq", r"$\phi_{eq}$"), ("phi", r"$\phi$")):
        s = _span(a.get(key) for a in attrs)
        if s is not None:
            parts.append(f"{sym} = {s}")
    counts = sorted({len(v) for v in curves.values()})
    if counts:
        c = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        parts.append(f"{c} sample{'s' if counts[-1] > 1 else ''} per curve")
    return ", ".join(parts)


def legend(ax, order=(), **kw):
    """Legend of ``ax`` with the labels listed in ``order`` first, in that order (families
    as given, whether drawn as lines or error bars), then the others."""
    handles, labels = ax.get_legend_handles_labels()
    rank = {lbl: i for i, lbl in enumerate(order)}
    pairs = sorted(zip(handles, labels, strict=True),
                   key=lambda hl: rank.get(hl[1], len(rank)))
    if pairs:
        ax.legend([h for h, _ in pairs], [lbl for _, lbl in pairs], **kw)


def note(ax, lines) -> None:
    """Small grey text in the lower left corner of ``ax`` (what is not shown, and why),
    also logged (logger ``jaxcomposite.plots``, level INFO; the CLI prints it)."""
    lines = [s for s in lines if s]
    for s in lines:
        _log.info("%s", s)
    if lines:
        # on a white box above the lines: a guide slope may pass through the corner
        ax.text(0.02, 0.02, "\n".join(lines), transform=ax.transAxes, fontsize=6,
                color="0.3", ha="left", va="bottom", zorder=10,
                bbox=dict(facecolor="white", edgecolor="none", alpha=0.85, pad=1.5))


def dropped_note(n: int, what: str) -> str:
    """``"k points with <what> not shown (log axis)"``, or "" for none."""
    return f"{n} point{'s' if n != 1 else ''} with {what} not shown (log axis)" if n else ""


def log_or_empty(ax, axis: str, drawn: bool, what: str) -> None:
    """Put ``axis`` ("x" or "y") of ``ax`` on a log scale if anything positive was drawn;
    else keep it linear and say in the axes that there is nothing positive to show."""
    if drawn:
        (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
        lo, hi = ax.get_xlim() if axis == "x" else ax.get_ylim()
        if lo > 0 and hi / lo >= 10:  # a decade mark is on the axis: no crowded minor labels
            (ax.xaxis if axis == "x" else ax.yaxis).set_minor_formatter(NullFormatter())
    else:
        ax.text(0.5, 0.5, f"no {what} > 0 to show on a log axis", transform=ax.transAxes,
                ha="center", va="center", fontsize=8, color="0.3")
