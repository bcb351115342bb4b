"""Shared pieces of the reproductions: where things are, configuration tables, Markdown
tables and the page each experiment writes.

Every experiment module has ``run(cfg, where) -> Page``: ``cfg`` is its ``config.toml``
(less the ``experiment`` key), ``where`` says where the data root and the output are.
Data files are named relative to the data root (``data/`` of the repository unless
``--data`` is given); a name starting with ``work/`` lies in the output folder's ``work/``
instead (outputs a command regenerates in minutes, not committed).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "data"
BEGIN, END = "<!-- generated: begin -->", "<!-- generated: end -->"


@dataclass(frozen=True)
class Where:
    """Paths of one run: the experiment ``folder`` (config and page), the ``data`` root,
    the ``out`` folder (the page with its generated block, ``results.json``, figures,
    ``work/``), whether to compute nothing (``summarise_only``) and this process's share
    of the work (``part = (index, count)``, experiments that split their samples)."""

    folder: Path
    data: Path
    out: Path
    summarise_only: bool = False
    part: tuple | None = None

    def file(self, name: str) -> Path:
        """A data file named in a config: under ``out/work/`` for ``work/...``, else under
        the data root."""
        return self.out / name if name.startswith("work/") else self.data / name

    def figure_dir(self, *parts: str) -> Path:
        return self.out.joinpath("figures", *parts)


@dataclass
class Page:
    """What an experiment produced: the Markdown of the page's generated block, the
    JSON payload, and the figures (paths under ``where.out``)."""

    markdown: str
    payload: dict
    figures: list = field(default_factory=list)


@contextlib.contextmanager
def claim(where: "Where", name: str):
    """An exclusive, non-blocking claim on one unit of work shared by processes (a
    ``flock`` on ``<out>/work/claims/<name>.lock``, released when the block ends or the
    process dies). Yields True if this process holds it, False if another one does."""
    d = where.out / "work" / "claims"
    d.mkdir(parents=True, exist_ok=True)
    fd = os.open(d / f"{name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        yield False
        return
    try:
        yield True
    finally:
        os.close(fd)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def options(cfg: dict, defaults: dict, where: str) -> dict:
    """``cfg`` filled with ``defaults``; a key not in ``defaults`` is an error naming it.
    A default of ``None`` marks a required key."""
    unknown = sorted(set(cfg) - set(defaults))
    if unknown:
        raise SystemExit(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(defaults)}")
    out = dict(defaults, **cfg)
    missing = sorted(k for k, v in out.items() if v is None)
    if missing:
        raise SystemExit(f"{where}: missing key(s) {missing}")
    return out


def rel(path) -> str:
    """A path as shown on a page: relative to the repository when inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def fmt(x, spec=".3g"):
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, str):
        return x
    try:
        if not np.isfinite(x):
            return str(x)
    except TypeError:
        return str(x)
    return format(float(x), spec)


def md_table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    """Markdown table; ``cols = [(key, header)]``."""
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for k, _ in cols) + " |")
    return "\n".join(lines)


def pm(v, se, spec="{:.2f}"):
    """``"v +- se"``; ``-`` for a missing value."""
    if v is None or not np.isfinite(v):
        return "-"
    return spec.format(v) + (" +- " + spec.format(se) if se is not None and np.isfinite(se)
                             else "")


def jsonable(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return rel(o)
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def environment() -> dict:
    import jax
    from importlib.metadata import version

    return {"python": platform.python_version(), "jax": jax.__version__,
            "jaxcomposite": version("jaxcomposite"), "backend": jax.default_backend(),
            "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}


def write_page(where: Where, page: Page, command: str, wall: float) -> Path:
    """Write ``results.json`` and the page (``README.md`` of the folder with its generated
    block replaced) into ``where.out``; returns the page's path."""
    where.out.mkdir(parents=True, exist_ok=True)
    payload = dict(page.payload, command=command, wall_s=wall, environment=environment(),
                   figures=[rel(f) for f in page.figures])
    (where.out / "results.json").write_text(json.dumps(payload, indent=1, default=jsonable)
                                           + "\n")
    src = (where.folder / "README.md").read_text()
    if BEGIN not in src or END not in src:
        raise SystemExit(f"{where.folder / 'README.md'}: no '{BEGIN}' ... '{END}' block")
    block = (f"{BEGIN}\n\nGenerated by `{command}` ({wall:.0f} s).\n\n"
             f"{page.markdown.strip()}\n\n{END}")
    text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, src,
                  flags=re.S)
    path = where.out / "README.md"
    path.write_text(text)
    return path
