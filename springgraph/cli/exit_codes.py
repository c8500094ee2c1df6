"""Exit statuses of every ``springgraph`` command (README, "Exit codes")."""

from __future__ import annotations

EXIT_OK = 0
"""The command finished (a result that is ``reliable: false`` too, unless ``--strict``)."""

EXIT_ERROR = 2
"""Bad input or a failed run: a one-line ``error: ...`` on stderr (argparse usage errors use 2 as well)."""

EXIT_UNRELIABLE = 3
"""``--strict`` (``solve``, ``demo``): the outputs were written but the result is ``reliable: false``."""
