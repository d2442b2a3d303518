"""The README's main job on the embedded default engine."""
from __future__ import annotations

import argparse

from .cli import cmd_simulate
from .cli_common import add_loop_args


def register(sub) -> None:
    p = sub.add_parser("main", help="the README's main job: P1 over the paper's network, J with 95%% CI, a plot")
    add_loop_args(p)
    p.add_argument("--out", default="out/main")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    a.params = [2.598099, 1.329863, 0.049072]  # Table 2, DE/rand/1
    a.seeds, a.seed0 = 100, 0
    return cmd_simulate(a)
