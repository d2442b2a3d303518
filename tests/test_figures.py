"""``ncs study figures`` in quick mode: every figure produced, and the plotted data checked."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ncs_tuner.figures import FigBudget, run_figures, spike_amplitude, step_metrics


@pytest.fixture(scope="module")
def figs(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    return out, run_figures(out, budget=FigBudget(seeds=6, sweep=4, grid=4))


def test_every_figure_is_written(figs):
    out, res = figs
    assert len(res["pngs"]) == 7
    for p in res["pngs"]:
        assert (out / p.split("/")[-1]).stat().st_size > 20000  # a real plot, not an empty canvas
    assert (out / "claims.md").exists()


def test_fig5_sweep_data(figs):
    out, _ = figs
    d = json.loads((out / "fig5.json").read_text())
    assert d["bounds"][0] == 0.0 and len(d["bounds"]) == 4
    for loop in d["loops"].values():
        assert len(loop["median_J"]) == 4 and all(0.0 <= f <= 1.0 for f in loop["diverged_fraction"])
        assert loop["median_J"][0] < 1e5  # both Table 1 loops are stable without random delay


def test_fig6_buffer_data(figs):
    out, _ = figs
    d = json.loads((out / "fig6.json").read_text())
    a, b = d.values()
    assert np.isfinite(a["J_mean"]) and np.isfinite(b["J_mean"]) and a["J_mean"] != b["J_mean"]
    assert len(a["y_median"]) > 100


def test_fig7_13_metrics(figs):
    out, _ = figs
    d = json.loads((out / "fig7_13.json").read_text())
    rows = [v for k, v in d.items() if k != "spike_ratio_pid_over_fopid"]
    for r in rows:
        assert 0.0 < r["overshoot"] < 3.0 and 0.5 < r["settling_time_2pct"] < 20.0
    assert d["spike_ratio_pid_over_fopid"] > 0


def test_fig9_11_surface(figs):
    out, _ = figs
    d = json.loads((out / "fig9_11.json").read_text())
    J = np.array(d["J"])
    assert J.shape == (4, 4) and np.all(J > 0)
    assert d["depends_more_on"] in ("lambda", "mu")


def test_fig16_17_laws(figs):
    out, _ = figs
    d = json.loads((out / "fig14_17.json").read_text())
    assert len(d["laws"]) == 6 and d["laws"]["uniform [0, 0.1]"]["change_vs_uniform"] == 0.0


def test_claims_cover_the_paper_list(figs, tables):
    _, res = figs
    assert [c["claim"] for c in res["claims"]] == tables["claims"]
    assert all(c["verdict"] for c in res["claims"])


def test_step_metrics_on_a_known_response():
    t = np.linspace(0, 10, 1001)
    y = 1 - np.exp(-t) * np.cos(3 * t)
    over, ts = step_metrics(t, y)
    assert over == pytest.approx(np.max(y) - 1, rel=1e-9)
    assert 3.0 < ts < 4.5  # e^-t < 0.02 from t = 3.9 on


def test_spike_amplitude_sees_a_jump():
    t = np.arange(4001) * 0.01
    u = np.zeros((3, 4000))
    u[:, 1500] = 2.0
    assert spike_amplitude(u, t) == pytest.approx(2.0)
