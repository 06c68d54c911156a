"""The ``train.py`` command line: parse, train, print the summary."""

from __future__ import annotations

import sys
from typing import Sequence

from .config import parse_args
from .run import format_summary, train

__all__ = ["main"]


def main(argv: Sequence[str] | None = None, prog: str = "train.py") -> int:
    """Command-line entry point: exit status 0, or 2 with a message on stderr for bad input."""
    cfg = parse_args(argv, prog)
    try:
        summary = train(cfg)
    except (TypeError, ValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary, cfg))
    return 0
