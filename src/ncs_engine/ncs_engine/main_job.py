"""The README's main job on the embedded default engine: a tuning run a newcomer can watch.

It tunes a PI^lambda D^mu controller for the paper's plant P1 over the paper's network with
DE/rand/1 at the paper's budget (20 members, 200 generations, 10 episodes per evaluation), then
re-evaluates the winner on 500 fresh seeds (chosen among the final population on 100) and plots it.
"""
from __future__ import annotations

import argparse


def register(sub) -> None:
    try:
        from ncs_tuner.cli import add_tune_args, cmd_tune
    except ImportError:  # the tuner package is not installed
        return
    p = sub.add_parser("main", help="the README's main job: tune a FOPID for P1 over the paper's network")
    add_tune_args(p)
    p.set_defaults(func=lambda a: cmd_tune(a), out="out/main")


def run(a: argparse.Namespace) -> int:  # pragma: no cover - kept for callers of the old name
    try:  # optional, as in register(): ncs_tuner depends on this package, not the other way round
        from ncs_tuner.cli import cmd_tune
    except ImportError:
        raise SystemExit("ncs main: needs the ncs_tuner package, which is not installed") from None
    return cmd_tune(a)
