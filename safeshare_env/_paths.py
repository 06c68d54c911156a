"""Where SafeShare keeps what it computes once per machine (solved HJ grids, fitted clones)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["user_cache_dir"]


def user_cache_dir(name: str, env_var: str) -> Path:
    """``$env_var`` if set, else ``$XDG_CACHE_HOME/safeshare/<name>``, else
    ``~/.cache/safeshare/<name>``: never inside the repository."""
    if os.environ.get(env_var):
        return Path(os.environ[env_var]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "safeshare" / name
