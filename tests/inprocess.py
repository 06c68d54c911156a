"""Run a top-level script's ``main`` in the test process, as its command line would.

A subprocess pays 3-5 s of imports (the package, numba's cache, matplotlib, scipy.stats) per
call; the suite runs these scripts dozens of times. One test per script still runs it through a
real subprocess (its ``--help``, the demo), so the script file itself stays covered.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]


def run_main(script: str, args: list[str]) -> SimpleNamespace:
    """``script.main(args)`` (``script`` a module at the repository's root, e.g. ``"evaluate"``):
    its exit status (argparse's ``SystemExit`` included), stdout and stderr."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    module = importlib.import_module(script)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = module.main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    return SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())
