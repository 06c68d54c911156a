"""Whether the saved runs the README shows still describe the current code (for ``readme_tables.py
--saved --check``): a saved run that records its commit (the report's ``metrics.json`` does, in
``settings.git_commit``) is stale when the code that produced it has changed since, which one
``git diff`` tells without re-running the job."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["CODE_PATHS", "saved_commit", "code_changes", "stale_runs"]

#: the code whose change makes a saved run stale
CODE_PATHS: tuple[str, ...] = ("safeshare_env", "agents", "evaluation", "evaluate.py")
ROOT = Path(__file__).resolve().parents[1]


def saved_commit(saved: Path) -> str | None:
    """The commit a saved run records (``settings.git_commit`` or ``git_commit`` of its JSON, or of
    the ``metrics.json`` in its directory); None if it records none or cannot be read."""
    path = saved / "metrics.json" if saved.is_dir() else saved
    try:
        doc: Any = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict):
        return None
    settings = doc.get("settings") if isinstance(doc.get("settings"), dict) else {}
    commit = settings.get("git_commit") or doc.get("git_commit")
    return commit if isinstance(commit, str) and commit else None


def code_changes(commit: str, paths: Sequence[str] = CODE_PATHS, root: Path = ROOT) -> list[str] | None:
    """The files under ``paths`` that differ between ``commit`` and the working tree; None if git
    cannot tell (no repository, an unknown commit)."""
    try:
        r = subprocess.run(["git", "diff", "--name-only", commit, "--", *paths], cwd=root, capture_output=True,
                           text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.split() if r.returncode == 0 else None


def stale_runs(saved: Iterable[tuple[str, Path]]) -> list[str]:
    """One line per ``(source name, saved path)`` whose recorded commit predates a change of the code."""
    out = []
    for name, path in saved:
        commit = saved_commit(path)
        changed = None if commit is None else code_changes(commit)
        if changed:
            shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if len(changed) > 5 else "")
            out.append(f"{name}: the saved run ({path}) is from {commit[:10]}; the code changed since ({shown}): "
                       f"re-run it")
    return out
