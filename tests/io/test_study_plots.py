"""The study summary plot: one series per action, exercise and varying setting."""

from __future__ import annotations

import math

from emsmpc.io.study_plots import plot_summary


def _rows():
    rows = []
    for i, (ex, status) in enumerate([("K1", "ok"), ("K1", "ok"), ("L5", "failed"),
                                      ("L5", "error")]):
        rows.append({"action": "check", "exercise": ex, "status": status,
                     "body_mass_kg": 50.0 + 10 * i, "setting.R": [0.1, 1.0][i % 2],
                     "margin_min": None if status == "error" else 0.5 - 0.3 * i})
    return rows


def test_summary_plot_draws_the_points_of_each_series(tmp_path):
    import matplotlib.image

    path = plot_summary(_rows(), tmp_path / "s.png", x="body_mass_kg", title="t")
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 500
    assert float(image[..., :3].std()) > 0.01  # not blank


def test_series_labels_name_the_varying_setting(tmp_path, monkeypatch):
    from matplotlib.axes import Axes

    labels = []
    real = Axes.scatter

    def spy(self, xs, ys, *a, **kw):
        labels.append((kw.get("label"), list(xs), list(ys)))
        return real(self, xs, ys, *a, **kw)

    monkeypatch.setattr(Axes, "scatter", spy)
    plot_summary(_rows(), tmp_path / "s.png")
    by_label = {lab: (xs, ys) for lab, xs, ys in labels}
    assert by_label["check K1 R=0.1"] == ([50.0], [0.5])
    assert by_label["check K1 R=1"] == ([60.0], [0.2])
    # the failed L5 cell is drawn open, the erroring one only counted in the legend
    assert by_label["check L5 R=0.1: failed (1)"][1] == [0.5 - 0.6]
    assert "check L5 R=1 (1 error)" in by_label and by_label["check L5 R=1 (1 error)"][0] == []
    assert all(math.isfinite(v) for _, _, ys in labels for v in ys)
