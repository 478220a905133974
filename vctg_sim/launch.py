"""Entry point of the ``vctg`` executable: :func:`main` loads the command line (numpy,
scipy, matplotlib: slow to import) so that an interrupt meanwhile ends the program at
once, in one line, and then hands over to :func:`vctg_sim.cli.main`.

Without this, a Ctrl-C during start-up ends the program with a ``KeyboardInterrupt``
traceback from whatever module was being imported (and a ``SIGTERM`` with none at all).
Here ``SIGINT`` and ``SIGTERM`` during the import print ``vctg CMD: interrupted by SIGINT
during start-up: saved N of M packings in DIR; rerun the same command to resume`` (the
packings of an earlier run of the same command: this run has written nothing yet) and
exit with 128 + signal, without waiting for the import to finish.  From the end of the
import until :func:`vctg_sim.cli.main` handles them, the two signals are held; once the
command has finished, they are ignored while Python exits.  Only this module and the
package face run before: nothing heavy (standard library only).
"""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

__all__ = ["main", "START_HELD", "startup_note"]

#: signals held from the end of the import until :func:`vctg_sim.cli.main` handles them
START_HELD = {signal.SIGINT, signal.SIGTERM}
#: ``vctg run`` / ``vctg demo`` keep their ensemble here (as vctg_sim.scene.run)
_ENSEMBLE_SUBDIR = "ensemble"


class _StartupSignal(BaseException):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


def _raise_startup_signal(signum, frame):
    raise _StartupSignal(signum)


def startup_note(argv) -> tuple[str, str]:
    """``(prog, note)`` for an interrupt before the command ran: the command's name and
    what its folder holds (the one line of :func:`vctg_sim.cli.main` on an interrupt).
    Reads the arguments by hand (the parser is not loaded yet): ``jam`` keeps packings in
    ``--out``, ``run`` / ``demo`` in ``--out``/ensemble (default ``vctg-out``)."""
    args = list(argv)
    cmd = next((a for a in args if not a.startswith("-")), None)
    prog = f"vctg {cmd}" if cmd in ("jam", "run", "demo", "derive") else "vctg"
    out = None
    for i, a in enumerate(args):
        if a == "--out" and i + 1 < len(args):
            out = args[i + 1]
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
    if cmd in ("run", "demo"):
        folder = Path(out or "vctg-out") / _ENSEMBLE_SUBDIR
    elif cmd == "jam" and out:
        folder = Path(out)
    else:
        return prog, "nothing was written"
    try:
        total = int(json.loads((folder / "manifest.json").read_text())["n_packings"])
    except (OSError, ValueError, KeyError, TypeError):
        return prog, f"no packings saved in {folder}"
    saved = sum((folder / f"packing_{k:05d}.npz").exists() for k in range(total))
    return prog, f"saved {saved} of {total} packings in {folder}; rerun the same command to resume"


def main(argv=None) -> int:
    """``vctg ...``: :func:`vctg_sim.cli.main`, loaded so that an interrupt during the
    load ends the program at once with one line (see the module docstring)."""
    old_term = signal.signal(signal.SIGTERM, _raise_startup_signal)
    try:
        from vctg_sim.cli import main as cli_main  # the point of this module: interruptible

        signal.pthread_sigmask(signal.SIG_BLOCK, START_HELD)
    except (KeyboardInterrupt, _StartupSignal) as exc:
        signum = exc.signum if isinstance(exc, _StartupSignal) else int(signal.SIGINT)
        prog, note = startup_note(sys.argv[1:] if argv is None else argv)
        name = signal.Signals(signum).name
        sys.stderr.write(f"\n{prog}: interrupted by {name} during start-up: {note}\n")
        sys.stderr.flush()
        os._exit(128 + signum)  # nothing to clean up: no file written, no worker started
    signal.signal(signal.SIGTERM, old_term)
    try:
        code = cli_main(argv)
    except KeyboardInterrupt:  # past cli.main's own handling: the command had finished
        code = 128 + int(signal.SIGINT)
    # The command has finished and said so; a signal while Python exits (a fraction of a
    # second) would only turn its exit status into "killed by SIGINT", without the line.
    for s in START_HELD:
        signal.signal(s, signal.SIG_IGN)
    return code


if __name__ == "__main__":
    sys.exit(main())
