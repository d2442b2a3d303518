"""Renew ``CALLEES_SHA256`` in every module whose compiled code calls another file's (see
``ncs_core.compiled``). Run after editing ncs_netem/rng.py or ncs_netem/channel.py:

    .venv/bin/python scripts/restamp_compiled.py
"""
from __future__ import annotations

from ncs_core.compiled import CALLEES, restamp

# callees first: restamping ncs_netem.channel changes the file that ncs_engine.kernel's digest covers
for module in sorted(CALLEES, key=lambda mod: len(CALLEES[mod])):
    print(f"{module}: {'restamped' if restamp(module) else 'up to date'}")
