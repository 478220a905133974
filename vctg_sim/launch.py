"""Entry point of the ``vctg`` executable: :func:`main` holds ``SIGINT`` and ``SIGTERM``
while the command line loads (numpy, scipy, matplotlib: slow to import), then
hands over to :func:`vctg_sim.cli.main`, which releases them inside its signal handling.

Without the hold, a Ctrl-C during start-up ends the program with a ``KeyboardInterrupt``
traceback from whatever module was being imported; with it, the signal is delivered once
the command is ready and ends it like any other interrupt: one line, exit 130 (143 for
``SIGTERM``).  Only this module and the package face run before the hold: nothing heavy.
"""

from __future__ import annotations

import signal
import sys

__all__ = ["main", "START_HELD"]

#: signals held from the start of :func:`main` until :func:`vctg_sim.cli.main` handles them
START_HELD = {signal.SIGINT, signal.SIGTERM}


def main(argv=None) -> int:
    """``vctg ...``: :func:`vctg_sim.cli.main` with the start-up signals held."""
    signal.pthread_sigmask(signal.SIG_BLOCK, START_HELD)
    from vctg_sim.cli import main as cli_main  # after the hold: the point of this module

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
