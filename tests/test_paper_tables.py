"""The paper's Tables 1-5 on the model (shared/seed/paper_tables.yaml, copied to docs/).

Provenance: every reference J below is the paper's value for the paper's gains; our figure is the
mean J of those gains over seeds 0..N-1 on the in-process engine with the documented defaults
(docs/modelling.md). Tolerances are the ones issue #2 sets. The paper's J for networked rows is
the lowest noisy value its search saw (biased low), so a mean above it is expected; rows that do
not reproduce are pinned to what the project computes, with the reason in docs/reproduction.md.
"""
from __future__ import annotations

import numpy as np
import pytest

from ncs_engine import LoopSpec, simulate

SEEDS = range(100)


def mean_J(plant: str, gains, network: bool = True, seeds=SEEDS) -> float:
    return float(simulate(LoopSpec.paper(plant, network=network), gains, seeds, full_metrics=False).J.mean())


def test_table1_without_network_within_1pct(tables):
    row = tables["table1_P1_PID_GA"]["without_network"]
    J = mean_J("P1", row["gains"], network=False, seeds=[0])
    assert J == pytest.approx(row["J"], rel=0.01)  # measured 49.000 vs 49.206 (-0.42%)


def test_table3_ga_within_3pct(tables):
    row = tables["table3_P1_FOPID"]["GA"]
    assert mean_J("P1", row["gains"]) == pytest.approx(row["J"], rel=0.03)  # measured 51.98 (+2.6%)


def test_table4_de_best1_jitter_within_5pct(tables):
    row = tables["table4_P2_FOPID"]["DE/best/1 with jitter"]
    assert mean_J("P2", row["gains"]) == pytest.approx(row["J"], rel=0.05)  # measured 244.0 (+3.0%)


def test_table4_ga_does_not_reproduce_pinned(tables):
    """Paper 247.27; the project computes 263.58 (+6.6%, outside 5%; Tustin: +2.0%). Pinned, see docs/reproduction.md."""
    row = tables["table4_P2_FOPID"]["GA"]
    J = mean_J("P2", row["gains"])
    assert J == pytest.approx(263.58, rel=0.01)  # bench/paper_rows.py, ZOH, seeds 0-99
    assert J > row["J"] * 1.05


@pytest.mark.parametrize("plant", ["lag_dominated", "delay_dominated"])
@pytest.mark.parametrize("ctrl", ["PID", "FOPID"])
def test_table5_within_3pct(tables, plant, ctrl):
    row = tables["table5_FOPTD_GA"][plant][ctrl]
    assert mean_J(plant, row["gains"]) == pytest.approx(row["J"], rel=0.03)


def test_table3_mean_over_50_seeds_and_ci(tables):
    """>= 50 seeds as the issue asks; the paper's in-search J_min lies below our 95% CI."""
    row = tables["table3_P1_FOPID"]["GA"]
    b = simulate(LoopSpec.paper("P1"), row["gains"], range(50))
    lo = b.summary()["J_ci"][0]
    assert row["J"] < lo
    assert np.mean(b.J) == pytest.approx(row["J"], rel=0.03)
