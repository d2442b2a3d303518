"""The spread of J across network realisations, which sets the default number of repeats R.

    .venv/bin/python bench/noise_spread.py

For a few tuned controllers (the paper's rows) it prints the per-episode standard deviation of J,
the standard error of an R-episode mean for R = 1, 5, 10, 20, and the standard error of the
*difference* between two nearby candidates with and without common random numbers.
"""
from __future__ import annotations

import numpy as np

from ncs_engine import LoopSpec, simulate

ROWS = {
    "P1 PID (T2 DE/rand/1)": ("P1", [2.598099, 1.329863, 0.049072]),
    "P1 FOPID (T3 DE/rand/1)": ("P1", [2.522454, 1.470881, 0.182351, 0.989966, 0.766836]),
    "P2 FOPID (T4 DE/best/1 jitter)": ("P2", [0.401094, 0.478495, 4.220372, 0.734643, 0.468884]),
}


def main(n: int = 400) -> None:
    seeds = np.arange(n)
    print(f"{'controller':34s} {'mean J':>9s} {'sd':>7s} {'se R=1':>7s} {'R=5':>7s} {'R=10':>7s} {'R=20':>7s}"
          f" {'diff se CRN':>12s} {'diff se indep':>14s}")
    for label, (plant, x) in ROWS.items():
        loop = LoopSpec.paper(plant)
        J = simulate(loop, x, seeds, full_metrics=False).J
        x2 = np.array(x) * 1.02  # a neighbour 2% away
        J2 = simulate(loop, x2, seeds, full_metrics=False).J
        J2i = simulate(loop, x2, seeds + 10**6, full_metrics=False).J
        sd = J.std(ddof=1)
        d_crn = (J - J2).std(ddof=1) / np.sqrt(10)
        d_ind = np.sqrt(J.var(ddof=1) + J2i.var(ddof=1)) / np.sqrt(10)
        print(f"{label:34s} {J.mean():9.3f} {sd:7.3f} " + " ".join(f"{sd / np.sqrt(R):7.3f}" for R in (1, 5, 10, 20))
              + f" {d_crn:12.4f} {d_ind:14.4f}")
    print("diff se: standard error of the difference of two R = 10 means for candidates 2% apart")


if __name__ == "__main__":
    main()
