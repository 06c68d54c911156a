"""A stand-in for the ``safety_gymnasium`` module, so that OmniSafe can be imported next to Gymnasium 1.x.

OmniSafe 0.5.0 imports ``safety_gymnasium`` at import time (``omnisafe/envs/safety_gymnasium_env.py``
and ``safety_gymnasium_modelbased.py``) and uses it only when one of *its* Safety-Gymnasium tasks
(``SafetyPointGoal1-v0``, ...) is made: ``safety_gymnasium.make(...)`` and
``safety_gymnasium.vector.make(...)``. Every release of safety-gymnasium pins ``gymnasium==0.28.1``
(0.2.0: ``0.26.3``), which SafeShare (Gymnasium >= 1.0) cannot use, so the real package cannot be
installed here. :func:`install` puts a module with those two names into ``sys.modules`` when (and
only when) no real ``safety_gymnasium`` is importable; both raise :class:`ImportError` saying why.
SafeShare's own ids never touch it.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from typing import Any, NoReturn

__all__ = ["STUB_MARKER", "install", "is_stub", "remove"]

#: attribute set on the stand-in module (and its ``vector`` submodule)
STUB_MARKER = "__safeshare_stub__"

_MESSAGE = (
    "safety_gymnasium is not installed: this is SafeShare's stand-in "
    "(safeshare_env.integrations._safety_gymnasium_stub), which lets OmniSafe be imported next to "
    "Gymnasium 1.x. OmniSafe's own Safety-Gymnasium tasks ({what}) need the real safety-gymnasium, "
    "which pins gymnasium==0.28.1 and so cannot share a venv with SafeShare. Use SafeShare's ids "
    "(safeshare/Box-v0, safeshare/Obstacle-v0, safeshare/Box-state-v0, ...) here."
)


def _refuse(what: str) -> Any:
    def refused(*args: Any, **kwargs: Any) -> NoReturn:
        target = kwargs.get("id", kwargs.get("env_id", args[0] if args else "?"))
        raise ImportError(_MESSAGE.format(what=f"{what}({target!r})"))

    refused.__name__ = what.rsplit(".", 1)[-1]
    refused.__doc__ = f"Refuses: {what} needs the real safety-gymnasium package."
    return refused


def is_stub(module: types.ModuleType | None = None) -> bool:
    """True if ``module`` (default: ``sys.modules["safety_gymnasium"]``) is this stand-in."""
    module = sys.modules.get("safety_gymnasium") if module is None else module
    return bool(module is not None and getattr(module, STUB_MARKER, False))


def install() -> bool:
    """Register the stand-in as ``safety_gymnasium`` unless a real one is importable.

    Returns:
        True if the stand-in is (now or already) the ``safety_gymnasium`` module, False if a real
        safety-gymnasium is imported or importable (then nothing is changed).
    """
    if "safety_gymnasium" in sys.modules:
        return is_stub()
    if importlib.util.find_spec("safety_gymnasium") is not None:
        return False
    module = types.ModuleType("safety_gymnasium", __doc__)
    vector = types.ModuleType("safety_gymnasium.vector", "SafeShare's stand-in for safety_gymnasium.vector.")
    module.make = _refuse("safety_gymnasium.make")  # type: ignore[attr-defined]
    vector.make = _refuse("safety_gymnasium.vector.make")  # type: ignore[attr-defined]
    module.vector = vector  # type: ignore[attr-defined]
    module.__version__ = "0+safeshare.stub"  # type: ignore[attr-defined]
    for m in (module, vector):
        setattr(m, STUB_MARKER, True)
    sys.modules["safety_gymnasium"] = module
    sys.modules["safety_gymnasium.vector"] = vector
    return True


def remove() -> None:
    """Take the stand-in out of ``sys.modules`` again (a real ``safety_gymnasium`` is left alone)."""
    for name in ("safety_gymnasium.vector", "safety_gymnasium"):
        module = sys.modules.get(name)
        if module is not None and getattr(module, STUB_MARKER, False):
            del sys.modules[name]
