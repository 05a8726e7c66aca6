"""The ``handover`` console script and ``python -m handover``: the signal handlers first, then the CLI.

Its own module (not in ``interrupts``, which the CLI imports) so that no two modules import each other.
"""

from __future__ import annotations

from handover import interrupts


def main() -> int:
    """Install the interrupt handlers before the heavy imports, then run the CLI; returns the exit code."""
    interrupts.install()
    from handover.cli import main as cli_main

    return cli_main()
