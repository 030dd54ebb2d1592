"""What the PNG plots show: built through the ``*_figure`` functions (the matplotlib Figure
that ``plot_*`` saves) and inspected, on a 1 s K1 closed loop and a 0.2 s K1 optimum.

Checked: the tracking-error panel's scale and its off-scale marks, the measured samples,
group names and colours, the device axis (mA or us), fallbacks drawn outside the u data,
plain-number log ticks that do not overlap, off-scale solve times, the gravity and net
torque lines, and that no legend sits on a data panel.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.lines import Line2D

from emsmpc.controllers.rti import RtiController
from emsmpc.io import closed_loop_plots as clp
from emsmpc.io import solution_plots as spl
from emsmpc.io.solution_files import read_solution_npz, write_solution
from emsmpc.models.muscle import DeviceProfile
from emsmpc.ocp import problems
from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.sim.closed_loop import closed_loop, metrics

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PLAIN_NUMBER = re.compile(r"^\d+(\.\d+)?$")


@pytest.fixture(scope="module")
def trace():
    p = problems.k1()
    return closed_loop(p, RtiController(p), duration=1.0)


@pytest.fixture(scope="module")
def solution():
    return OfflineOptimizer(problems.k1(), 0.2).solve()


def _with_fallbacks(trace):
    """The trace with fallbacks written in: samples 10-13 shifted plans (deadline
    missed), 20-29 ramp-downs (solver failed), 40 stopped (RoM exceeded)."""
    status, fallback = list(trace.status), list(trace.fallback)
    for ks, st, reason in ((range(10, 14), "fallback_shifted", "deadline_missed"),
                           (range(20, 30), "fallback_ramp", "solver_failed"),
                           (range(40, 41), "stopped", "rom_exceeded")):
        for k in ks:
            status[k], fallback[k] = st, reason
    out = replace(trace, status=status, fallback=fallback)
    out.metrics = metrics(out)
    return out


def _data_axes(fig):
    """The figure's panels (the legend cells are axis-off axes)."""
    return [ax for ax in fig.axes if ax.axison and type(ax).__name__ != "SecondaryAxis"]


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() is not None
            for t in ax.get_legend().texts]


def _line(ax, xdata=None) -> list[Line2D]:
    return [ln for ln in ax.get_lines()
            if xdata is None or np.array_equal(np.asarray(ln.get_xdata(), float), xdata)]


# ---------------------------------------------------------------- every figure


@pytest.mark.parametrize("name", ["angles", "stimulation", "activations", "solve_times"])
def test_trace_figures_have_titles_units_and_legends_off_the_data(trace, name):
    fig = getattr(clp, f"{name}_figure")(trace)
    title = fig._suptitle.get_text()
    assert len(title.splitlines()) >= 2 and "K1 closed loop" in title
    panels = _data_axes(fig)
    for ax in panels:
        assert ax.get_legend() is None, "a legend on a data panel may cover data"
        if ax.get_ylabel() not in ("fallback", "samples"):  # a strip, a count
            assert re.search(r"\(.+\)", ax.get_ylabel()), ax.get_ylabel()
        assert ax.get_title(loc="left")
    assert re.search(r"\((s|ms)\)", panels[-1].get_xlabel())
    assert _legend_texts(fig)


@pytest.mark.parametrize("name", ["angles", "stimulation", "activations", "torques"])
def test_solution_figures_have_titles_units_and_legends_off_the_data(solution, name):
    fig = getattr(spl, f"{name}_figure")(solution, "K1: test")
    title = fig._suptitle.get_text()
    assert len(title.splitlines()) >= 2 and "K1: test" in title
    for ax in _data_axes(fig):
        assert ax.get_legend() is None
        assert re.search(r"\(.+\)", ax.get_ylabel()), ax.get_ylabel()
    assert _data_axes(fig)[-1].get_xlabel() == "time (s)"


def test_a_long_description_is_wrapped_not_cut():
    title = spl.wrap_title("what\n" + "word " * 60)
    assert all(len(line) <= 125 for line in title.splitlines())
    assert title.splitlines()[0] == "what"


# ---------------------------------------------------------------- angles


def test_error_half_range_makes_2_deg_visible():
    assert spl.error_half_range(np.array([0.0, 0.3, -0.5])) == 1.0
    assert spl.error_half_range(np.array([1.5])) == 2.0
    assert spl.error_half_range(np.array([4.06])) == 5.0
    assert spl.error_half_range(np.array([60.0])) == 5.0  # capped: still a zoom
    for h in spl.ERROR_SCALES_DEG:
        assert 2.0 / (2.0 * h) >= 0.2


def test_angles_error_panel_shows_q_minus_q_ref_on_a_fine_scale(trace):
    fig = clp.angles_figure(trace)
    angle, error = _data_axes(fig)[:2]
    lo, hi = error.get_ylim()
    assert 2.0 / (hi - lo) >= 0.2, "a 2 deg error must span a fifth of the panel"
    assert hi == -lo
    (err_line,) = [ln for ln in _line(error, trace.t) if ln.get_linestyle() == "-"]
    expected = np.degrees(trace.q[:, 0] - trace.q_ref[:, 0])
    np.testing.assert_allclose(err_line.get_ydata(), expected)
    # the angle panel, by contrast, spans the range of motion
    assert angle.get_ylim()[1] - angle.get_ylim()[0] > 100.0
    assert error.get_ylabel() == "error (deg)"


def test_angles_measured_samples_are_readable_dots(trace):
    fig = clp.angles_figure(trace)
    angle, error = _data_axes(fig)[:2]
    (meas,) = _line(angle, trace.t_s)
    np.testing.assert_allclose(meas.get_ydata(), np.degrees(trace.q_meas[:, 0]))
    assert meas.get_linestyle() == "None" and meas.get_marker() == "o"
    assert meas.get_markersize() >= 3.0 and meas.get_alpha() >= 0.5
    assert meas.get_color() not in ("tab:gray", "gray", "grey")
    (true_q,) = [ln for ln in _line(angle, trace.t) if ln.get_linestyle() == "-"]
    assert true_q.get_zorder() > meas.get_zorder()  # the dots do not hide the plant's q
    # and again on the error scale, as measured q - q_ref
    (meas_err,) = _line(error, trace.t_s)
    ref_s = np.interp(trace.t_s, trace.t, trace.q_ref[:, 0])
    np.testing.assert_allclose(meas_err.get_ydata(), np.degrees(trace.q_meas[:, 0] - ref_s))
    assert any("measured" in t for t in _legend_texts(fig))


def test_angles_keep_the_range_of_motion_shaded(trace):
    angle = _data_axes(clp.angles_figure(trace))[0]
    lo, hi = np.degrees(trace.q_min[0]), np.degrees(trace.q_max[0])
    y0, y1 = angle.get_ylim()
    assert y0 < lo and y1 > hi
    assert len(angle.patches) >= 2
    assert "outside the range of motion" in _legend_texts(angle.figure)


def test_angles_error_beyond_the_scale_is_marked_at_the_edge(trace):
    off = replace(trace, q=trace.q + math.radians(12.0))  # a 12 deg error
    fig = clp.angles_figure(off)
    error = _data_axes(fig)[1]
    half = error.get_ylim()[1]
    assert half == 5.0
    edge = [ln for ln in error.get_lines() if ln.get_marker() == "^"]
    assert edge and all(np.allclose(ln.get_ydata(), half) for ln in edge)
    assert not edge[0].get_clip_on()
    note = [t for t in _legend_texts(fig) if "beyond ±5 deg" in t]
    assert note and "peak" in note[0]


def test_solution_angles_have_an_error_panel(solution):
    fig = spl.angles_figure(solution)
    error = _data_axes(fig)[1]
    lo, hi = error.get_ylim()
    assert 2.0 / (hi - lo) >= 0.2
    (line,) = _line(error, solution.t)
    np.testing.assert_allclose(line.get_ydata(),
                               np.degrees(solution.q[:, 0] - solution.q_ref[:, 0]))


# ---------------------------------------------------------------- stimulation


def test_stimulation_lines_are_named_by_muscle_group(trace):
    texts = _legend_texts(clp.stimulation_figure(trace))
    assert any(t.startswith("knee extensors (quadriceps)") for t in texts)
    assert any(t.startswith("knee flexors (hamstrings)") for t in texts)
    assert not any("knee_extensors" in t for t in texts)


def test_group_colours_agree_between_stimulation_and_activation(trace, solution):
    def colours(fig):
        return {t.get_text().split("\n")[0]: h.get_color()
                for ax in fig.axes if ax.get_legend() is not None
                for t, h in zip(ax.get_legend().texts, ax.get_legend().legend_handles,
                                strict=True)
                if isinstance(h, Line2D) and "(" in t.get_text().split("\n")[0]}

    stim, act = colours(clp.stimulation_figure(trace)), colours(clp.activations_figure(trace))
    assert stim and stim == act
    assert stim == colours(spl.stimulation_figure(solution))
    assert len(set(spl.GROUP_COLOURS.values())) == len(spl.GROUP_COLOURS)  # all distinct


def _device_axis(ax):
    (sec,) = ax.child_axes
    return sec


def test_stimulation_secondary_axis_is_current_in_ma(trace):
    dev = trace.device
    assert dev is not None and dev.mode == "current"
    fig = clp.stimulation_figure(trace)
    fig.canvas.draw()
    u_ax = _data_axes(fig)[0]
    sec = _device_axis(u_ax)
    lo, hi = u_ax.get_ylim()
    np.testing.assert_allclose(sec.get_ylim(), (lo * dev.current_ma, hi * dev.current_ma))
    label = sec.get_ylabel()
    assert "current (mA)" in label and f"{dev.pulse_width_us:g} us" in label
    assert spl.device_scale(dev)[0] == dev.current_ma  # u = 1 is current_ma
    # the legend states each group's peak in mA too
    peak = trace.u_applied[:, 0].max()
    assert any(f"= {peak * dev.current_ma:.0f} mA" in t for t in _legend_texts(fig))


def test_stimulation_secondary_axis_in_pulse_width_mode(trace):
    dev = DeviceProfile(mode="pulse_width", current_ma=60.0, pulse_width_us=250.0)
    fig = clp.stimulation_figure(replace(trace, device=dev))
    fig.canvas.draw()
    u_ax = _data_axes(fig)[0]
    sec = _device_axis(u_ax)
    np.testing.assert_allclose(sec.get_ylim()[1], u_ax.get_ylim()[1] * 250.0)
    assert "pulse width (us)" in sec.get_ylabel() and "60 mA" in sec.get_ylabel()


def test_stimulation_without_a_device_says_so(trace):
    fig = clp.stimulation_figure(replace(trace, device=None))
    u_ax = _data_axes(fig)[0]
    assert not u_ax.child_axes
    assert any("device unknown" in t.get_text() for t in u_ax.texts)


def test_solution_stimulation_has_the_device_axis(solution):
    fig = spl.stimulation_figure(solution)
    fig.canvas.draw()
    u_ax = _data_axes(fig)[0]
    sec = _device_axis(u_ax)
    assert sec.get_ylim()[1] == pytest.approx(u_ax.get_ylim()[1] * solution.device.current_ma)


def test_fallback_runs_merge_consecutive_samples(trace):
    dt = float(trace.t_s[1] - trace.t_s[0])
    runs = clp.fallback_runs(_with_fallbacks(trace))
    assert [r[2] for r in runs] == ["fallback_shifted", "fallback_ramp", "stopped"]
    assert runs[0][:2] == pytest.approx((10 * dt, 14 * dt))
    assert runs[1][:2] == pytest.approx((20 * dt, 30 * dt))
    assert clp.fallback_runs(trace) == []


def test_fallbacks_are_a_strip_below_the_stimulation_not_marks_in_it(trace):
    tr = _with_fallbacks(trace)
    fig = clp.stimulation_figure(tr)
    fig.canvas.draw()
    *u_panels, strip = _data_axes(fig)
    # the strip is its own row below every u panel
    assert strip.get_position().y1 < min(ax.get_position().y0 for ax in u_panels)
    assert strip.get_ylabel() == "fallback" and "not stimulation" in strip.get_title(loc="left")
    assert len(strip.patches) == 3
    # in the u panels: only the groups' stairs (and their dotted thresholds) as lines;
    # fallbacks are background shades
    u_max = float(tr.u_applied.max())
    for ax in u_panels:
        lines = [ln for ln in ax.get_lines() if ln.get_linestyle() != ":"]
        assert len(lines) == len(tr.group_names)
        assert all(np.max(ln.get_ydata()) <= u_max + 1e-12 for ln in lines)
        assert all(p.get_zorder() < min(ln.get_zorder() for ln in lines) for p in ax.patches)
        assert all(p.get_alpha() <= 0.2 for p in ax.patches)
    strip_legend = strip.figure.axes[-1].get_legend()  # the strip's legend cell
    assert strip_legend.get_title().get_text() == "fallback (shifted plan / ramp-down)"
    texts = [t.get_text() for t in strip_legend.texts]
    assert "ramp-down to zero: 10 samples\n(solver failed 10)" in texts
    assert "shifted plan: 4 samples\n(deadline missed 4)" in texts
    assert any(t.startswith("groups stopped at the range of motion: 1 sample") for t in texts)


def test_stimulation_shows_thresholds_switches_and_co_contraction(trace):
    fig = clp.stimulation_figure(trace)
    (u_ax, *_), m = _data_axes(fig), trace.metrics
    dotted = [ln for ln in u_ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(dotted) == len(trace.group_names)
    np.testing.assert_allclose(sorted(float(ln.get_ydata()[0]) for ln in dotted),
                               sorted(trace.thresholds))
    assert {ln.get_color() for ln in dotted} == {spl.group_colour(g) for g in trace.group_names}
    texts = _legend_texts(fig)
    for g in trace.group_names:
        label = spl.group_label(g)
        entry = next(t for t in texts if t.startswith(label))
        assert f"{m['switches_per_s'][g]:.2f} threshold switches/s" in entry
    assert any(t.startswith("dotted: recruitment threshold u_thr") for t in texts)
    cci = m["co_contraction"]["knee_flexion"]
    assert f"co-contraction index {cci:.3f}" in u_ax.get_title(loc="left")


def test_a_threshold_above_the_stimulation_raises_the_u_axis(trace):
    tr = replace(trace, thresholds=np.array([0.75, 0.75]))
    tr.metrics = metrics(tr)
    u_ax = _data_axes(clp.stimulation_figure(tr))[0]
    assert u_ax.get_ylim()[1] >= 0.75 * 1.05


def test_no_fallback_is_stated(trace):
    assert not any(trace.fallback)
    strip = _data_axes(clp.stimulation_figure(trace))[-1]
    assert not strip.patches
    assert any(t.get_text().startswith("none: every one of the 50 samples") for t in strip.texts)


# ---------------------------------------------------------------- solve times


def test_log_ticks_are_the_1_2_5_series():
    assert clp.log_ticks(0.15, 60.0, 14) == [0.2, 0.5, 1, 2, 5, 10, 20, 50]
    assert clp.log_ticks(0.15, 60.0, 5) == [0.3, 1, 3, 10, 30]
    assert clp.log_ticks(1.2, 3.5, 6)[:3] == [2, 3]  # 1..9 when 1-2-5 gives too few
    assert clp.log_ticks(0.01, 1000.0, 3) == [0.01, 0.1, 1, 10, 100, 1000]


def _spread(trace, values_ms):
    out = replace(trace, solve_time_s=1e-3 * np.asarray(values_ms, float))
    out.metrics = metrics(out)
    return out


def _visible_labels(fig, axis):
    lo, hi = sorted(axis.get_view_interval())
    return [(t, lab) for t, lab in zip(axis.get_majorticklocs(), axis.get_majorticklabels(),
                                       strict=True) if lo <= t <= hi]


def test_solve_time_log_axes_have_plain_non_overlapping_labels(trace):
    tr = _spread(trace, np.geomspace(0.3, 15.0, trace.t_s.size))
    fig = clp.solve_times_figure(tr)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    log_axes = [(ax, ax.xaxis if ax.get_xscale() == "log" else ax.yaxis)
                for ax in _data_axes(fig) if "log" in (ax.get_xscale(), ax.get_yscale())]
    assert len(log_axes) == 3  # both histograms (x) and the time series (y)
    for _ax, axis in log_axes:
        labels = _visible_labels(fig, axis)
        texts = [lab.get_text() for _, lab in labels]
        assert len(texts) >= 4
        assert all(PLAIN_NUMBER.match(t) for t in texts), texts
        assert "20" in texts  # the deadline
        assert "1" in texts and "0.5" in texts
        boxes = [lab.get_window_extent(renderer) for _, lab in labels]
        for a, b in itertools.pairwise(boxes):
            assert not a.overlaps(b), texts


def test_solve_times_beyond_the_scale_are_drawn_at_the_edge(trace):
    values = np.full(trace.t_s.size, 1.0)
    values[[5, 30]] = [250.0, 80.0]
    tr = _spread(trace, values)
    fig = clp.solve_times_figure(tr)
    series = _data_axes(fig)[-1]
    clip = clp.CLIP_DEADLINES * 1e3 * tr.deadline_s
    assert series.get_ylim()[1] == pytest.approx(clip)
    edge = [ln for ln in series.get_lines() if ln.get_marker() == "^"]
    assert len(edge) == 1
    np.testing.assert_allclose(edge[0].get_xdata(), tr.t_s[[5, 30]])
    np.testing.assert_allclose(edge[0].get_ydata(), clip)
    note = f"2 samples above {clip:g} ms (off scale), max 250 ms"
    texts = _legend_texts(fig)
    assert sum(note in t for t in texts) == 2  # the histogram's and the time series'
    hist = _data_axes(fig)[0]
    assert hist.get_xlim()[1] == pytest.approx(clip)


def test_solve_times_in_range_are_not_clipped(trace):
    tr = _spread(trace, np.linspace(22.0, 58.0, trace.t_s.size))  # NMPC-like, > deadline
    tr = replace(tr, prep_time_s=np.zeros_like(tr.t_s), feedback_time_s=np.zeros_like(tr.t_s))
    fig = clp.solve_times_figure(tr)
    series = _data_axes(fig)[-1]
    assert series.get_yscale() == "linear" and series.get_ylim()[1] >= 58.0
    assert not any("off scale" in t for t in _legend_texts(fig))
    assert "deadline 20 ms (50 misses)" in _legend_texts(fig)


# ---------------------------------------------------------------- torques


def _labelled_lines(fig):
    """label -> Line2D from the torque legend (labels are the legend texts)."""
    (leg,) = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    return {t.get_text(): h for t, h in zip(leg.texts, leg.legend_handles, strict=True)}


def test_torques_show_gravity_and_the_net_torque(solution):
    s = solution
    assert s.tau_gravity.shape == s.tau_muscle.shape
    fig = spl.torques_figure(s)
    ax = _data_axes(fig)[0]
    lines = {ln.get_color(): ln for ln in _line(ax, s.t)}
    by_label = _labelled_lines(fig)
    net_label = next(k for k in by_label if k.startswith("net = muscle + passive + seat + "
                                                           "gravity"))
    assert "D qdd + C qd" in net_label
    net = lines[by_label[net_label].get_color()]
    np.testing.assert_allclose(
        net.get_ydata(), (s.tau_muscle + s.tau_passive + s.tau_seat + s.tau_gravity)[:, 0])
    np.testing.assert_allclose(spl.net_torque(s), s.tau_muscle + s.tau_passive + s.tau_seat
                               + s.tau_gravity)
    grav = lines[by_label["gravity"].get_color()]
    np.testing.assert_allclose(grav.get_ydata(), s.tau_gravity[:, 0])
    # every drawn curve has a legend entry, and the title says which are included
    assert len(lines) == len(by_label) == 5
    title = fig._suptitle.get_text().splitlines()[0]
    for word in ("muscle", "passive", "seat", "gravity", "net"):
        assert word in title


def test_torques_without_gravity_say_it_is_missing(solution):
    old = replace(solution, tau_gravity=np.zeros((0, 0)))
    assert spl.net_torque(old) is None
    fig = spl.torques_figure(old)
    labels = list(_labelled_lines(fig))
    assert not any(k.startswith("net") or k == "gravity" for k in labels)
    assert any("gravity unknown" in k for k in labels)
    assert "not included" in fig._suptitle.get_text()


def test_tau_gravity_is_written_and_read_back(tmp_path, solution):
    arrays = read_solution_npz(write_solution(solution, tmp_path / "a")["npz"])
    np.testing.assert_array_equal(arrays["tau_gravity"], solution.tau_gravity)
    assert json.loads(str(arrays["units"]))["tau_gravity"] == "N m"
    old = replace(solution, tau_gravity=np.zeros((0, 0)))
    assert "tau_gravity" not in read_solution_npz(write_solution(old, tmp_path / "b")["npz"])


# ---------------------------------------------------------------- files


@pytest.mark.slow
def test_plot_trace_and_plot_solution_write_pngs(tmp_path, trace, solution):
    paths = clp.plot_trace(_with_fallbacks(trace), tmp_path / "t")
    paths += spl.plot_solution(solution, tmp_path / "s", description="K1: test")
    assert [p.name for p in paths] == [*clp.PLOT_NAMES, *spl.PLOT_NAMES]
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.slow
def test_late_solves_are_counted_per_reason_in_the_strip():
    """Every solve late (a deadline no solve meets): the strip's counts per reason, summed
    over the kinds of fallback (shifted plan, ramp-down), are what metrics counts."""
    import re

    from emsmpc.controllers.rti import RtiController

    p = problems.k1()
    tr = closed_loop(p, RtiController(p, deadline_s=1e-9), duration=0.5)
    fb = tr.metrics["fallbacks"]
    assert fb.get("deadline_missed", 0) == len(tr.status)  # every sample fell back
    text = "\n".join(_legend_texts(clp.stimulation_figure(tr)))
    counted: dict[str, int] = {}
    for reason, n in re.findall(r"\(([a-z ]+?) (\d+)\)", text):
        key = reason.replace(" ", "_")
        counted[key] = counted.get(key, 0) + int(n)
    assert counted == fb
