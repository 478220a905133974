"""Print closed forms for any built-in class of Lambda^{-1}.

    python derivations/derive_class.py --dim 3 --class cubic --what correlator --format markdown

Same as ``vctg derive``; see :mod:`vctg_theory.derive_cli`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vctg_theory.derive_cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
