"""``ncs main``, the README's main job: a tuning run a newcomer can watch (run by scripts/main.sh).

It tunes a PI^lambda D^mu controller for the paper's plant P1 over the paper's network with
DE/rand/1 at the paper's budget (20 members, 200 generations, 10 episodes per evaluation), then
re-evaluates the winner on 500 fresh seeds (chosen among the final population on 100) and plots it:
``ncs tune`` with ``--out out/main`` by default. Registered into the ``ncs`` command through the
``ncs.commands`` entry point ``main = ncs_tuner.main_job:register``.
"""
from __future__ import annotations

from . import cli


def register(sub) -> None:
    """Add ``ncs main`` to the ``ncs`` subparsers ``sub`` (the ``ncs.commands`` hook)."""
    p = sub.add_parser("main", help="the README's main job: tune a FOPID for P1 over the paper's network")
    cli.add_tune_args(p)
    p.set_defaults(func=lambda a: cli.cmd_tune(a), out="out/main")
