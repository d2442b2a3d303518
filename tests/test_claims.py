"""The study's claim verdicts from hand-built records: a claim is never "supported" by loops that
diverged (the quick study's tiny budget makes that common), and every verdict names its outcome."""
from __future__ import annotations

import pytest

from ncs_tuner.study import PENALTY, Budget, check_claims


def _t5(J: float, diverged: float, kd: float = 0.001) -> list[dict]:
    return [{"table": "Table 5", "plant": p, "controller": c, "x": [1.0, 0.5, kd] + ([0.9, 0.1] if c == "fopid" else []),
             "J_reeval": J, "diverged_fraction": diverged, "algorithm": "GA"}
            for p in ("lag_dominated", "delay_dominated") for c in ("pid", "fopid")]


def _verdict(records, start):
    (c,) = [c for c in check_claims(records, Budget.quick()) if c["claim"].startswith(start)]
    return c["verdict"]


@pytest.mark.parametrize("J, diverged, kd, expected", [
    (41.0, 0.0, 0.001, "supported"),
    (41.0, 0.0, 5.0, "not supported for every row"),
    (PENALTY, 1.0, 0.001, "inconclusive: 4 of 4 tuned loops diverged (budget too small)"),
    (60.0, 0.25, 0.001, "inconclusive: 4 of 4 tuned loops diverged (budget too small)"),
], ids=["small-kd", "large-kd", "all-diverged", "some-seeds-diverged"])
def test_table5_claim_is_guarded_against_divergence(J, diverged, kd, expected):
    assert _verdict(_t5(J, diverged, kd), "For FOPTD plants") == expected


def test_lumped_claim_points_to_the_figure_not_an_issue():
    rec = {"key": "t1_static_delay", "table": "Table 1", "algorithm": "GA", "J_reeval": 58.8, "J_over_network": 55.8}
    v = _verdict([rec], "Stochastic delay degrades")
    assert "Fig. 5" in v and "issue" not in v
