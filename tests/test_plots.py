"""Plotting functions run on synthetic data and write non-empty PNGs."""

import os

import h5py
import numpy as np
import pytest

from jaxcomposite import analysis as an
from jaxcomposite import plots
from jaxcomposite.io import open_results, write_state
from jaxcomposite.mechanics import make_state
from jaxcomposite.plots import _figures, _style, min_image_segments

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(kappa, seed, n=60, dim=2, eps=0.0):
    """A synthetic run: plateau, 3/2, then 2/3; z_nr crossing z_iso; peaked U_na2.
    The first step is unjammed (tau = 0): it must be skipped on log axes."""
    rng = np.random.default_rng(seed)
    G0 = 10 * max(kappa, 1e-8)
    tc, tx = 1e-2 * G0, 10 * G0
    tau = np.concatenate([[0.0], np.logspace(np.log10(tc) - 2, np.log10(tx) + 2, n - 1)])
    G = np.where(tau < tc, G0, G0 * (tau / tc) ** 1.5)
    G = np.where(tau < tx, G, G0 * (tx / tc) ** 1.5 * (tau / tx) ** (2 / 3))
    # strain along the path: dGamma = dtau / G
    strain = np.concatenate([[0.0], np.cumsum(np.diff(tau) * 2 / (G[1:] + G[:-1]))])
    G = G * np.exp(0.02 * rng.standard_normal(n))
    z = 2 * dim - 0.5 + eps * 50 + np.linspace(0, 1, n) + 0.02 * rng.standard_normal(n)
    U = 1.0 / (0.01 + (z - 2 * dim) ** 2)
    out = dict(strain=strain, tau=tau, G=G, z_nr=z, U_na2=U, pressure=tau * 2,
               n_rattlers=np.full(n, 5.0), energy=tau * strain, mean_force=np.full(n, 1e-13))
    return out


@pytest.fixture(scope="module")
def curves():
    return {k: [run(k, s) for s in range(3)] for k in (1e-7, 1e-6, 1e-5)}


def assert_png(path):
    assert os.path.getsize(path) > 1000
    with open(path, "rb") as f:
        assert f.read(8) == PNG_MAGIC


@pytest.mark.slow
def test_curve_plots(tmp_path, curves):
    figs = {
        "stiff": plots.plot_stiffening(curves),
        "stiff1": plots.plot_stiffening({0.0: run(0.0, 1) | {"G": run(1e-7, 1)["G"]},
                                         1e-7: run(1e-7, 2)}),
        "znr": plots.plot_znr(curves, dim=2),
        "na": plots.plot_nonaffinity(curves, dim=2),
        "asym": plots.plot_asymmetry({0.0: curves[1e-7], 0.05: curves[1e-6]},
                                     {0.0: curves[1e-7], 0.05: curves[1e-5]}),
        "multi": plots.plot_multiaxial({e: [run(1e-7, s, eps=e) for s in range(2)]
                                        for e in (0.0, 0.005, 0.015)}),
        "alpha1": plots.plot_alpha_map([0.80, 0.84, 0.86], None, [0.7, 1.1, 1.5],
                                       alpha_err=[0.05, 0.05, 0.1], xlabel="phi_eq"),
        "alpha2": plots.plot_alpha_map([0, 0.005, 0.01], [0.01, 0.1],
                                       np.array([[1.5, 1.2, 0.7], [1.4, 1.0, 0.66]]),
                                       xlabel="eps", ylabel="dgamma_osc"),
        "alpha3": plots.plot_alpha_map([0, 1, 2], [3, 4, 5], [1.5, 1.0, 0.7]),
    }
    for name, fig in figs.items():
        p = plots.save(fig, tmp_path / "sub" / f"{name}.png")
        assert_png(p)
    # log axes never receive tau <= 0 from the stiffening plot
    ax = figs["stiff"].axes[0]
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), float)
        assert np.all(x > 0)
    assert len(ax.get_legend().get_texts()) == 3


def test_plot_into_given_axes(curves):
    from matplotlib.figure import Figure

    fig = Figure()
    axs = fig.subplots(1, 3)
    assert plots.plot_stiffening(curves, ax=axs[0]) is fig
    assert plots.plot_znr(curves, ax=axs[1:]) is fig


def test_min_image_segments_sheared_cell():
    cell = np.array([[10.0, 3.0], [0.0, 10.0]])  # sheared by Gamma = 0.3
    s = np.array([[0.05, 0.5], [0.95, 0.5], [0.5, 0.5], [0.6, 0.5]])
    pos = s @ cell.T + cell[:, 0] * 2  # unwrapped positions are accepted
    segs, idx = min_image_segments(pos, cell, [[0, 1], [2, 3]])
    # pair 0 crosses the x boundary: two halves; pair 2-3 is inside: one segment
    assert sorted(idx.tolist()) == [0, 0, 1]
    seg0 = segs[idx == 0]
    np.testing.assert_allclose(np.linalg.norm(seg0[:, 1] - seg0[:, 0], axis=1), 1.0)
    np.testing.assert_allclose(segs[idx == 1][0], [s[2] @ cell.T, s[3] @ cell.T])
    # across the sheared y boundary: image displaced by the tilted lattice vector
    s2 = np.array([[0.5, 0.02], [0.5, 0.98]])
    segs, idx = min_image_segments(s2 @ cell.T, cell, [[0, 1]])
    assert idx.tolist() == [0, 0]
    np.testing.assert_allclose(segs[0, 1] - segs[0, 0], -0.04 * cell[:, 1], atol=1e-12)


def test_snapshots(tmp_path):
    rng = np.random.default_rng(0)
    n = 80
    cell = np.array([[9.0, 1.5], [0.0, 9.0]])
    pos = rng.random((n, 2)) @ cell.T
    diam = rng.uniform(0.8, 1.2, n)
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    sfrac = d @ np.linalg.inv(cell).T
    d = (sfrac - np.round(sfrac)) @ cell.T
    r = np.linalg.norm(d, axis=1)
    Dij = 0.5 * (diam[pairs[:, 0]] + diam[pairs[:, 1]])
    c = r < Dij
    forces = (1 - r[c] / Dij[c]) ** 1.5
    fig = plots.plot_force_network(pos, diam, cell, pairs[c], forces)
    assert_png(plots.save(fig, tmp_path / "forces.png"))
    fig = plots.plot_nonaffine_field(pos, cell, 1e-3 * rng.standard_normal((n, 2)))
    assert_png(plots.save(fig, tmp_path / "una.png"))
    with pytest.raises(ValueError):
        plots.plot_force_network(np.zeros((3, 3)), np.ones(3), np.eye(3), [[0, 1]], [1.0])


def write_results(path):
    """SPEC §6 result file with run groups at two depths, states subgroups and a
    group without curves (ignored)."""
    with h5py.File(path, "w") as f:
        f.attrs["jaxcomposite_version"] = "test"
        f.attrs["dtype"] = "float64"
        k = 0
        for kappa in (1e-7, 1e-6):
            for seed in range(3):
                parent = f if seed == 0 else f.require_group(f"scan/kappa_{kappa:g}")
                g = parent.create_group(f"run{k:03d}")
                k += 1
                for name, v in run(kappa, seed).items():
                    g.create_dataset(name, data=v)
                g.attrs.update(dict(kappa_m=kappa, phi=0.885, phi_eq=0.86, seed=seed, dim=2,
                                    n=64, direction=1, eps=0.0))
                st = g.create_group("states/step_000")
                st.attrs["step"] = 0
                st.create_dataset("positions", data=np.zeros((4, 2)))
                st.create_dataset("diameters", data=np.ones(4))
                st.create_dataset("cell", data=np.eye(2))
        f.create_group("meta").create_dataset("tau", data=[1.0])  # not a run


@pytest.mark.slow
def test_plot_results_file(tmp_path):
    h5 = tmp_path / "results.h5"
    write_results(h5)
    runs = plots.read_runs(h5)
    assert len(runs) == 6
    curves, _, _, _ = plots.group_runs(runs)
    assert list(curves) == [1e-7, 1e-6] and all(len(v) == 3 for v in curves.values())
    depths = {name.count("/") for name, _, _ in runs}
    assert depths == {0, 2}
    paths = plots.plot_results_file(h5, tmp_path / "figs")
    assert [os.path.basename(p) for p in paths] == ["stiffening.png", "z_nr.png",
                                                     "nonaffinity.png"]
    for p in paths:
        assert_png(p)


@pytest.mark.slow
def test_plot_results_file_pools_several_files(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    write_results(a)
    write_results(b)
    runs = plots.read_runs(a) + plots.read_runs(b)
    curves, _, _, _ = plots.group_runs(runs)
    assert list(curves) == [1e-7, 1e-6] and all(len(v) == 6 for v in curves.values())
    paths = plots.plot_results_file([a, b], tmp_path / "pooled")
    assert len(paths) == 3
    for p in paths:
        assert_png(p)
    empty = tmp_path / "empty.h5"
    h5py.File(empty, "w").close()
    with pytest.raises(ValueError, match="empty.h5"):
        plots.plot_results_file([a, empty], tmp_path / "e")
    with pytest.raises(ValueError, match="no result files"):
        plots.plot_results_file([], tmp_path / "e")


@pytest.mark.slow
def test_plot_results_file_mixed_directions(tmp_path):
    h5 = tmp_path / "rl.h5"
    with h5py.File(h5, "w") as f:
        for i, (d, seed) in enumerate([(1, 0), (1, 1), (-1, 0), (-1, 1)]):
            g = f.create_group(f"runs/{i}")
            for name, v in run(1e-7, seed + 10 * (d < 0)).items():
                # L runs stored with lab-frame signs: negative strain and stress
                g.create_dataset(name, data=d * v if name in ("strain", "tau") else v)
            g.attrs.update(dict(kappa_m=1e-7, phi=0.885, phi_eq=0.86, seed=seed, dim=2,
                                n=64, direction=d, gamma_prep=0.05,
                                written_utc=f"2025-01-0{i + 1}", host=f"node{i}",
                                n_unconverged=i, chain_seed=100 + seed,
                                packing=f"s{100 + seed}m2", milestone=2.0,
                                sweeps=4e5 + seed, tau_alpha_age=2.0 + seed,
                                phi_J=float("nan")))
    runs = plots.read_runs(h5)
    for _, attrs, cur in runs:
        assert np.all(cur["tau"] >= 0) and np.all(cur["strain"] >= 0)
    assert len(plots.read_runs(h5, orient=False)) == 4
    paths = plots.plot_results_file(h5, tmp_path / "rl")
    assert len(paths) == 3
    # provenance and diagnostic attributes do not split ensembles: two families (R, L),
    # both averaged
    curves, cv, ls, dim = plots.group_runs(runs)
    assert list(curves) == ["direction -", "direction +"] and dim == 2
    assert all(len(v) == 2 for v in curves.values())
    assert ls == {"direction -": "--", "direction +": "-"}
    for p in paths:
        assert_png(p)
    with pytest.raises(ValueError):
        empty = tmp_path / "empty.h5"
        h5py.File(empty, "w").close()
        plots.plot_results_file(empty, tmp_path / "e")


def test_kappa_zero_is_black_and_apart_from_the_smallest_kappa():
    st = _style.styles([0.0, 1e-7, 1e-6])
    assert st[0.0]["color"] == "k"
    c7, c6 = (np.asarray(st[k]["color"][:3]) for k in (1e-7, 1e-6))
    assert np.linalg.norm(c7) > 0.5 and np.linalg.norm(c6 - c7) > 0.3  # not black-like
    lin = _style.styles([0.0, 0.05, 0.1])  # a linear parameter: no black zero
    assert lin[0.0]["color"] != "k"


def test_synthetic_run_is_sane():
    r = run(1e-7, 0)
    am = an.alpha_max(r["tau"], r["G"])
    assert 1.3 < am.alpha < 1.7


def test_floppy_points_left_out_of_stiffening_plot():
    # a kappa_m = 0 run: floppy (round-off G ~ 1e-21 at tau ~ 1e-15) until it shear-jams
    tau = np.concatenate([np.logspace(-16, -14, 5), np.logspace(-8, -4, 9)])
    G = np.concatenate([np.full(5, 1e-21), 1e-3 * (tau[5:] / 1e-4) ** (2 / 3)])
    run0 = dict(strain=np.linspace(0, 0.1, tau.size), tau=tau, G=G)
    run1 = dict(run0, tau=1.1 * tau, G=1.2 * G)
    for fam in ([run0], [run0, run1]):  # one run, and the ensemble-mean path
        fig = plots.plot_stiffening({0.0: fam}, normalise=False, guides=False)
        y = np.concatenate([np.asarray(ln.get_ydata(), float)
                            for ln in fig.axes[0].get_lines()])
        y = y[np.isfinite(y) & (y > 0)]  # what a log axis shows
        assert y.size and y.min() > plots.FLOPPY_RTOL * G.max()
        assert y.max() > 1e-4  # the jammed branch is drawn
    # spring curves (G within ~1e-6 of their maximum) lose nothing
    x, y, dropped = _figures._points(dict(tau=np.ones(3), G=np.array([1e-9, 1e-6, 1e-3])),
                                     "tau", "G", floppy=True)
    assert np.all(np.isfinite(y)) and dropped == 0
    x, y, dropped = _figures._points(dict(tau=np.ones(3), G=np.array([1e-21, -1.0, 1e-3])),
                                     "tau", "G", floppy=True)
    assert np.isnan(y[:2]).all() and y[2] == 1e-3 and dropped == 2


# ----------------------------------------------------------- small files the package writes
def _curves(n, seed, jammed=True, bad_G=False):
    """Curves of one run as a scan writes them. Jammed: G > 0 along the path (with
    ``bad_G``: one G < 0 and one round-off G ~ 1e-21); unjammed: tau = G = U_na2 = 0."""
    rng = np.random.default_rng(seed)
    strain = np.linspace(0.0, 0.1, n)
    z = np.linspace(3.5, 4.5, n) if jammed else np.zeros(n)
    G = 1e-3 * (1 + 20 * strain) * (1 + 0.05 * rng.standard_normal(n)) if jammed else (
        np.zeros(n))
    if bad_G:
        G[3], G[5] = -2e-4, 1e-21
    tau = 1e-4 * (1 + 50 * strain) * strain if jammed else np.zeros(n)
    U = 1.0 / (0.01 + (z - 4) ** 2) if jammed else np.zeros(n)
    return dict(strain=strain, tau=tau, pressure=2 * tau, G=G, z_nr=z,
                n_rattlers=np.full(n, 3), energy=tau * strain, U_na2=U,
                mean_force=np.full(n, 1e-13))


def _small_results(path):
    """N = 48: kappa_m = 1e-6 in both directions (2 samples each, sample 0 with G <= 0
    points), an unjammed kappa_m = 0 curve (G = U_na2 = 0) and a single kappa_m = 1e-5
    curve."""
    base = dict(phi=0.885, phi_eq=0.84, dim=2, n=48)
    with open_results(path, {"test": "small"}) as rs:
        for seed in range(2):
            for d in (1, -1):
                rs.write_run(f"k6/s{seed}/d{d:+d}", dict(base, kappa_m=1e-6, seed=seed,
                                                         direction=d),
                             _curves(12, seed, bad_G=seed == 0))
            rs.write_run(f"k0/s{seed}", dict(base, kappa_m=0.0, seed=seed, direction=1),
                         _curves(12, seed, jammed=False))
        rs.write_run("k5/s0", dict(base, kappa_m=1e-5, seed=0, direction=1), _curves(12, 7))


def _texts(fig):
    return [t.get_text() for a in fig.axes for t in a.texts] + (
        [fig._suptitle.get_text()] if fig._suptitle is not None else [])


def test_small_result_file_with_nonpositive_G_and_an_unjammed_curve(tmp_path, caplog):
    import logging
    import warnings

    h5 = tmp_path / "small.h5"
    _small_results(h5)
    with warnings.catch_warnings(), caplog.at_level(logging.INFO, "jaxcomposite.plots"):
        warnings.simplefilter("error")  # no "cannot be log-scaled" or other warnings
        paths = plots.plot_results_file(h5, tmp_path / "figs")
    # what the figures leave out is also said in words (the CLI prints it on stderr)
    said = [r.getMessage() for r in caplog.records]
    assert any("points with tau <= 0, G <= 0 or floppy G not shown" in m for m in said)
    assert any(r"not shown (no G > 0): $\kappa_m$ = 0" in m for m in said)
    assert [os.path.basename(p) for p in paths] == ["stiffening.png", "z_nr.png",
                                                     "nonaffinity.png"]
    for p in paths:
        assert_png(p)

    runs = plots.read_runs(h5)
    curves, cv, ls, dim = plots.group_runs(runs)
    # legends in words, kappa_m first, the direction as a sign
    assert list(curves) == [r"$\kappa_m$ = 0, direction +", r"$\kappa_m$ = 1e-6, direction -",
                            r"$\kappa_m$ = 1e-6, direction +", r"$\kappa_m$ = 1e-5, direction +"]
    assert [len(v) for v in curves.values()] == [2, 2, 2, 1]
    title = _style.describe(runs, curves)
    assert title == r"2D, N = 48, $\phi_{eq}$ = 0.84, $\phi$ = 0.885, 1-2 samples per curve"
    kw = dict(colour_values=cv, linestyles=ls, title=title)

    fig = plots.plot_stiffening(curves, **kw)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert ax.get_xlabel() == r"$\tilde\tau = \tau / G_p$"
    assert ax.get_ylabel() == r"$\tilde G = G / G_p$"
    assert ax.get_title() == title
    for line in ax.get_lines():
        assert np.all(np.asarray(line.get_ydata(), float) > 0)
        assert np.all(np.asarray(line.get_xdata(), float) > 0)
    # the unjammed curve is named in the note, the hidden points counted: sample 0 of each
    # direction has one G < 0 and one floppy G; the unjammed runs have tau = G = 0 (2 x 12);
    # the first point of every jammed run has tau = 0 (5 runs)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == list(curves)[1:]
    note = "\n".join(ax.texts[i].get_text() for i in range(len(ax.texts)))
    assert f"{2 * 2 + 24 + 5} points with tau <= 0, G <= 0 or floppy G not shown" in note
    assert r"not shown (no G > 0): $\kappa_m$ = 0, direction +" in note
    # dashed lines are the direction - family only
    dashed = {ln.get_color() if isinstance(ln.get_color(), str) else tuple(ln.get_color())
              for ln in ax.get_lines() if ln.get_linestyle() == "--"}
    assert len(dashed) == 1

    fig = plots.plot_nonaffinity(curves, dim, **kw)
    assert fig._suptitle.get_text() == title
    for a in fig.axes:
        assert a.get_yscale() == "log"
        for line in a.get_lines():
            if line.get_linestyle() == ":":
                continue  # the z_iso reference line, in axes coordinates along y
            y = np.asarray(line.get_ydata(), float)
            assert np.all(y[np.isfinite(y)] > 0)
    # dash-dot: the kappa_m U^2/2 prediction, one per family with kappa_m > 0, nothing else
    lines = fig.axes[1].get_lines()
    assert sum(ln.get_linestyle() == "-." for ln in lines) == 3
    assert {ln.get_linestyle() for ln in lines} <= {"-", "--", "-.", ":", "None"}
    assert any("not shown" in t for t in _texts(fig))

    # z_nr: the unjammed curve carries information on linear axes and is drawn there
    fig = plots.plot_znr(curves, dim, **kw)
    ys = [np.asarray(ln.get_ydata(), float) for ln in fig.axes[0].get_lines()]
    assert any(y.size == 12 and np.all(y == 0) for y in ys)


def test_only_unjammed_curves_render_without_log_axes(tmp_path):
    import warnings

    h5 = tmp_path / "flat.h5"
    with open_results(h5, {"test": "flat"}) as rs:
        rs.write_run("a", dict(kappa_m=0.0, phi=0.8, phi_eq=0.8, seed=0, dim=2, n=32,
                               direction=1), _curves(6, 0, jammed=False))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paths = plots.plot_results_file(h5, tmp_path / "figs")
    assert len(paths) == 3
    runs = plots.read_runs(h5)
    curves, cv, ls, dim = plots.group_runs(runs)
    fig = plots.plot_stiffening(curves)
    assert fig.axes[0].get_xscale() == "linear"
    assert "no G and tau > 0 to show on a log axis" in _texts(fig)


def test_plot_refuses_non_result_files_before_writing(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(ValueError, match="notes.h5: not a readable HDF5"):
        plots.plot_results_file(text, tmp_path / "out1")
    with pytest.raises(ValueError, match="missing.h5: no such file"):
        plots.plot_results_file(tmp_path / "missing.h5", tmp_path / "out2")
    state = tmp_path / "state.h5"
    write_state(state, make_state(np.array([[0.0, 0.0], [0.9, 0.0]]), np.ones(2),
                                  4 * np.eye(2)))
    with pytest.raises(ValueError, match="state.h5: no run groups"):
        plots.plot_results_file(state, tmp_path / "out3")
    assert not any((tmp_path / f"out{i}").exists() for i in (1, 2, 3))
