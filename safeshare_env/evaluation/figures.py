"""The one way evaluation figures are written (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["save_figure"]


def save_figure(fig: Any, path: Path, dpi: int = 100, **layout: Any) -> Path:
    """``tight_layout(**layout)``, save ``fig`` to ``path`` as PNG, close it; return ``path``."""
    fig.tight_layout(**layout)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
