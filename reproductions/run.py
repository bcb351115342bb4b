"""Run one reproduction from its folder's ``config.toml`` and write its page.

    python reproductions/run.py reproductions/<experiment> [--summarise-only]
                                [--data DIR] [--out DIR] [--part I/N]

Computes whatever the configuration asks for that the data root does not hold yet
(finished curves, samples and chain chunks are kept: a rerun resumes), then re-analyses
the data and rewrites the generated block of ``<experiment>/README.md``, its
``results.json`` and its figures. ``--summarise-only`` computes nothing and analyses what
is there (unfinished scans are left out, with a message). ``--data`` reads and writes data
under DIR instead of the repository's ``data/`` (an empty DIR: a run from scratch);
``--out`` writes the page, figures and ``work/`` files to DIR instead of the folder.
``--part I/N`` (state_point) computes only every N-th packing from the I-th on, so that
N processes share a set; a last ``--summarise-only`` run writes the page.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _lib import common  # noqa: E402
from _lib import (beta, equilibration, finite_size, granular_branch,  # noqa: E402
                  isotropic, memory, phieq, power, pure_shear, snapshots,
                  state_point, stiffening)

EXPERIMENTS = {
    "beta": beta.run,
    "equilibration": equilibration.run,
    "finite_size": finite_size.run,
    "granular_branch": granular_branch.run,
    "isotropic": isotropic.run,
    "memory": memory.run,
    "phieq": phieq.run,
    "power": power.run,
    "pure_shear": pure_shear.run,
    "snapshots": snapshots.run,
    "state_point": state_point.run,
    "stiffening": stiffening.run,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="an experiment folder holding config.toml and README.md")
    ap.add_argument("--summarise-only", action="store_true",
                    help="compute nothing; analyse the data that is there")
    ap.add_argument("--data", default=None, help="data root (default: the repository's data/)")
    ap.add_argument("--out", default=None, help="output folder (default: the experiment folder)")
    ap.add_argument("--part", default=None, metavar="I/N",
                    help="compute only the I-th of N shares of the samples (0 <= I < N; "
                         "state_point), so that N processes share the work; then rerun "
                         "with --summarise-only for the page")
    a = ap.parse_args(argv)
    part = None
    if a.part is not None:
        i, _, n = a.part.partition("/")
        if not (i.isdigit() and n.isdigit() and 0 <= int(i) < int(n)):
            ap.error(f"--part: must be I/N with 0 <= I < N, got {a.part!r}")
        part = (int(i), int(n))
    folder = Path(a.folder).resolve()
    cfg_path = folder / "config.toml"
    if not cfg_path.is_file():
        ap.error(f"folder: {a.folder} has no config.toml")
    with open(cfg_path, "rb") as f:
        cfg = tomllib.load(f)
    name = cfg.pop("experiment", None)
    if name not in EXPERIMENTS:
        ap.error(f"{cfg_path}: experiment must be one of {sorted(EXPERIMENTS)}, got {name!r}")
    if part is not None and name != "state_point":
        ap.error(f"--part: only the state_point experiment splits its samples, not {name!r}")
    where = common.Where(folder=folder,
                         data=Path(a.data).resolve() if a.data else common.DATA,
                         out=Path(a.out).resolve() if a.out else folder,
                         summarise_only=a.summarise_only, part=part)
    command = "python reproductions/run.py " + os.path.relpath(folder, common.REPO) + (
        " --summarise-only" if a.summarise_only else "") + (
        f" --part {a.part}" if a.part else "") + (
        f" --data {a.data}" if a.data else "") + (f" --out {a.out}" if a.out else "")
    t0 = time.perf_counter()
    page = EXPERIMENTS[name](cfg, where)
    path = common.write_page(where, page, command, time.perf_counter() - t0)
    print(f"wrote {common.rel(path)}", file=sys.stderr)


if __name__ == "__main__":
    main()
