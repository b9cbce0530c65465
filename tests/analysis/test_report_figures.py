"""The report's figures: all five written, laid out as ``tight_layout`` lays them out, the free-flight
fits those of ``np.polyfit``, and nothing of the process' matplotlib or collector state changed."""

from __future__ import annotations

import contextlib
import gc
import os
import warnings

import numpy as np
import pytest
from PIL import Image

from gear_rattle_analysis import report
from gear_rattle_analysis.discrepancy import analyse_runs
from gear_rattle_analysis.inputs import load_measurements
from gear_rattle_analysis.params import ModelChoices, RigConfig
from gear_rattle_analysis.synth import synthesize_runset

# file name -> (width, height) in pixels: figure size (inches) x 100 dpi, for 6 runs
FIGURE_PIXELS = {"maps.png": (1200, 900), "period_distributions.png": (1600, 400), "trajectories.png": (1200, 960),
                 "ste_spectrum.png": (1200, 400), "free_flight.png": (600, 400)}


@pytest.fixture(scope="module")
def small_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("rs") / "runset"
    synthesize_runset(RigConfig(), [0.42, 0.45], [0.5, 2.6, 4.7], 1.0, 3.0, 1.0, 9.0, out, seed=3)
    data = load_measurements(out, None)
    return analyse_runs(data.runs, data.rig, ModelChoices(), n_steady_periods=12)


def test_write_report_writes_all_five_figures(small_result, tmp_path):
    import matplotlib
    import matplotlib.pyplot as plt

    backend, open_figures = matplotlib.get_backend(), plt.get_fignums()
    report.write_report(small_result, tmp_path / "rep", "small set")
    for name, size in FIGURE_PIXELS.items():
        with Image.open(tmp_path / "rep" / name) as im:
            assert im.format == "PNG" and im.size == size, name
            pixels = np.asarray(im.convert("L"))
        assert (pixels < 128).mean() > 0.002, f"{name}: hardly anything drawn"
    # no figure left open in pyplot, the backend as it was, the collector's frozen set as it was
    assert plt.get_fignums() == open_figures and matplotlib.get_backend() == backend
    assert gc.get_freeze_count() == 0


def test_write_report_leaves_a_frozen_set_of_the_caller_alone(small_result, tmp_path):
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        report.write_report(small_result, tmp_path / "rep", "small set")
        assert gc.get_freeze_count() > frozen // 2 > 0  # still frozen (less what was freed meanwhile)
    finally:
        gc.unfreeze()


def _figure_with_colorbars():
    fig, axes = report._new_figure((9, 6), 2, 2)
    rng = np.random.default_rng(1)
    for k, ax in enumerate(axes.ravel()):
        if k % 2:
            cs = ax.contourf(rng.normal(size=(6, 8)) * 10 ** k, levels=11)
            fig.colorbar(cs, ax=ax, label="a long colour bar label (mrad)")
        else:
            ax.plot(np.linspace(0, 1, 500), rng.normal(size=500) * 1e4, label="values")
            ax.legend(fontsize=7)
        ax.set_xlabel("a quantity (unit)")
        ax.set_ylabel("another quantity\non two lines (unit)")
        ax.set_title(f"panel {k}", fontsize=9)
    fig.suptitle("a suptitle")
    return fig


def test_layout_is_that_of_tight_layout_and_the_pixels_the_same(tmp_path):
    ours, theirs = _figure_with_colorbars(), _figure_with_colorbars()
    report._save(ours, tmp_path / "ours.png")
    theirs.tight_layout()
    theirs.savefig(tmp_path / "theirs.png", dpi=100)
    for key in ("left", "right", "bottom", "top", "wspace", "hspace"):
        assert getattr(ours.subplotpars, key) == getattr(theirs.subplotpars, key), key
    # the default subplot parameters would have cut labels off: the layout did move the axes
    assert ours.subplotpars.left != 0.125
    assert all("get_tightbbox" not in vars(ax) for ax in ours.axes)  # the measuring stand-in is gone
    assert ours.get_layout_engine() is None
    with Image.open(tmp_path / "ours.png") as a, Image.open(tmp_path / "theirs.png") as b:
        assert np.array_equal(np.asarray(a), np.asarray(b))


def _flights(rng, lengths):
    out = []
    t0 = 0.0
    for n in lengths:
        t = t0 + np.arange(n) * 1e-3 + rng.normal(0, 1e-6, n) * (n > 2)
        v0, dec = rng.uniform(-8, 8), rng.uniform(-20, 20)
        th = 3.0 + v0 * (t - t0) - 0.5 * dec * (t - t0) ** 2 + rng.normal(0, 1e-5, n)
        out.append((t, th, np.zeros(n)))
        t0 = t[-1] + 0.5
    return out


def _polyfit_reference(flights):
    speed, decel = [], []
    for t, th, *_ in flights:
        s = t - t[0]
        c = np.polyfit(s, th, 2)
        speed.append(c[1] + c[0] * s[-1])
        decel.append(-2 * c[0])
    return np.array(speed), np.array(decel)


def test_flight_fits_are_those_of_polyfit():
    rng = np.random.default_rng(7)
    flights = _flights(rng, [25, 40, 300, 3, 1200, 26])
    speed, decel = report._flight_quadratic_fits(flights)
    want_speed, want_decel = _polyfit_reference(flights)
    np.testing.assert_allclose(speed, want_speed, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(decel, want_decel, rtol=1e-6, atol=1e-6)


def test_flight_fits_too_short_or_empty():
    rng = np.random.default_rng(8)
    flights = _flights(rng, [2, 30])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # polyfit's own rank warning for 2 samples and a quadratic
        speed, decel = report._flight_quadratic_fits(flights)
        want_speed, want_decel = _polyfit_reference(flights)
    np.testing.assert_allclose(speed, want_speed, rtol=1e-8)
    np.testing.assert_allclose(decel, want_decel, rtol=1e-6, atol=1e-6)
    speed, decel = report._flight_quadratic_fits([])
    assert speed.shape == decel.shape == (0,)


def _files(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _children() -> set[int]:
    """PIDs of this process' live children (Linux ``/proc/self/task/*/children``)."""
    from pathlib import Path

    pids: set[int] = set()
    for task in Path("/proc/self/task").iterdir():
        with contextlib.suppress(OSError):
            pids |= {int(p) for p in (task / "children").read_text().split()}
    return pids


def test_two_processes_write_the_same_files_as_one(small_result, tmp_path):
    before = _children()
    report.write_report(small_result, tmp_path / "one", "small set", figure_processes=1)
    report.write_report(small_result, tmp_path / "two", "small set", figure_processes=2)
    one, two = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert set(one) == set(two) and set(report.FIGURES_IN_CHILD) < set(two)
    assert [name for name in one if one[name] != two[name]] == []
    assert _children() == before  # the child was reaped


def test_a_figure_failing_in_the_child_raises_its_error_here_and_leaves_no_report(small_result, tmp_path,
                                                                                   monkeypatch):
    assert "maps.png" in report.FIGURES_IN_CHILD
    drawn_in = []

    def broken(*args, **kwargs):
        drawn_in.append(os.getpid())
        raise ValueError("no map today")

    monkeypatch.setattr(report, "_fig_maps", broken)
    before = _children()
    with pytest.raises(ValueError, match="no map today"):
        report.write_report(small_result, tmp_path / "rep", "small set", figure_processes=2)
    assert drawn_in == [os.getpid()]  # the child's attempt is in the child's memory; this one is ours
    assert not list(tmp_path.iterdir())  # neither the report nor its partial directory
    assert _children() == before


def test_a_child_that_hangs_is_killed_and_its_figures_drawn_here(small_result, tmp_path, monkeypatch):
    import time

    parent = os.getpid()
    real_maps = report._fig_maps

    def maps_hanging_in_the_child(*args, **kwargs):
        if os.getpid() != parent:
            (tmp_path / f"child {os.getpid()}").write_text("drawing maps")
            time.sleep(600)
        real_maps(*args, **kwargs)

    monkeypatch.setattr(report, "_fig_maps", maps_hanging_in_the_child)
    monkeypatch.setattr(report, "CHILD_TIMEOUT_MIN_S", 2.0)
    monkeypatch.setattr(report, "CHILD_TIMEOUT_FACTOR", 1.0)
    before = _children()
    t0 = time.monotonic()
    report.write_report(small_result, tmp_path / "hung", "small set", figure_processes=2)
    assert time.monotonic() - t0 < 60 and _children() == before
    assert len(list(tmp_path.glob("child *"))) == 1  # the maps were begun in a child
    report.write_report(small_result, tmp_path / "one", "small set", figure_processes=1)
    one, hung = _files(tmp_path / "one"), _files(tmp_path / "hung")
    assert set(one) == set(hung) and [name for name in one if one[name] != hung[name]] == []


def test_a_figure_failing_in_this_process_stops_the_child_and_raises_its_own_error(small_result, tmp_path,
                                                                                   monkeypatch):
    import time

    assert "period_distributions.png" not in report.FIGURES_IN_CHILD
    real_maps = report._fig_maps

    def slow_maps(*args, **kwargs):
        time.sleep(30)  # still drawing when the parent fails: it is killed, not waited for
        real_maps(*args, **kwargs)

    def broken(*args, **kwargs):
        raise ValueError("no boxes today")

    monkeypatch.setattr(report, "_fig_maps", slow_maps)
    monkeypatch.setattr(report, "_fig_periods", broken)
    before = _children()
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="no boxes today"):
        report.write_report(small_result, tmp_path / "rep", "small set", figure_processes=2)
    assert time.monotonic() - t0 < 20 and _children() == before
    assert not list(tmp_path.iterdir())
