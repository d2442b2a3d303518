"""``python -m ncs_cli ...``: the ``ncs`` command."""
import sys

from .cli import main

sys.exit(main())
