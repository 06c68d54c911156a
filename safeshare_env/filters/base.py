"""The protocol every safety filter (input law) follows, and the registry of filters by name.

An input law knows nothing of Gymnasium. The environment calls it once per inner period
(``control_dt``) with what the law's ``measurement`` says it may read, and applies what it returns:

- ``measurement = "state"``: ``y = (p, p')``, shape ``(N, 2n)``;
- ``measurement = "output"``: ``y = p``, shape ``(N, n)`` (the law never sees the velocity).

All arrays carry a leading batch axis ``N`` (one row per environment), so the same law steps one
environment or thousands (the vector env of a later issue).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["InputLaw", "InterventionEvent", "register_filter", "make_filter", "common_step_info", "FILTERS", "REGIONS"]

#: region codes used in ``info["region"]``
REGIONS = ("safe", "hysteresis", "danger")


class InterventionEvent(NamedTuple):
    """One change of authority, as logged by a filter.

    Attributes:
        t: time (s) of the inner period at which it happened.
        kind: ``"engage"`` (operator -> controller), ``"switch"`` (group -> other group) or
            ``"release"`` (controller -> operator).
        group: index of the constraint group that has authority afterwards (-1: the operator).
        rows: indices of the rows in danger that caused it (empty for a release).
    """

    t: float
    kind: str
    group: int
    rows: tuple[int, ...]


@runtime_checkable
class InputLaw(Protocol):
    """What the environment needs of a safety filter stepped in Python, once per inner period.

    A law with ``compiled = True`` (the shared-control laws) is stepped by the compiled kernels
    instead (:mod:`safeshare_env.law`): the env needs only its ``name``, ``measurement``,
    ``num_envs`` and ``reset`` (and the info builders ``env_info``, ``vector_info_columns`` and
    ``vector_extra_info``)."""

    name: str
    measurement: Literal["state", "output"]
    num_envs: int

    def reset(
        self,
        y: NDArray,
        t: float = 0.0,
        index: NDArray | None = None,
        reference: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> None:
        """Start new episodes for the environments ``index`` (all if None) at measurement ``y``
        (with the task's reference at ``t`` in the tracking case)."""

    def __call__(
        self, t: float, y: NDArray, u_h: NDArray, reference: tuple[NDArray, NDArray, NDArray] | None = None
    ) -> NDArray:
        """The applied input ``u_s`` ``(N, n)`` for this inner period."""

    def begin_step(self) -> None:
        """Clear the per-step accumulators (called before an operator step's inner periods)."""

    def step_info(self, y_end: NDArray) -> dict[str, Any]:
        """Per-env info of the step just taken (arrays over the batch), given the end measurement."""


FILTERS: dict[str, Callable[..., InputLaw]] = {}


def register_filter(name: str, factory: Callable[..., InputLaw]) -> None:
    """Register a filter factory ``factory(env, **kwargs) -> InputLaw`` under ``name``."""
    FILTERS[name] = factory


def filter_keywords(cls: type) -> list[str]:
    """The keywords a filter class takes: the keyword-only parameters of its ``__init__`` and,
    where it passes ``**kwargs`` on, those of its bases' (the one list of each filter's keywords)."""
    import inspect

    out: list[str] = []
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        out += [p.name for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in out]
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
            break
    return out


def class_factory(cls: type, label: str | None = None) -> Callable[..., InputLaw]:
    """The registry's factory of a filter class built as ``cls(system, set, control_dt, num_envs,
    **kwargs)``: an unknown keyword is refused by name, with the class's own list; a filter that
    takes ``u_max`` gets the env's actuator bound unless ``kwargs`` declares one."""
    from .._validation import check_keywords

    keywords = filter_keywords(cls)
    where = label or f"the {getattr(cls, 'name', cls.__name__)!r} filter"

    def factory(env: Any, num_envs: int = 1, **kwargs: Any) -> InputLaw:
        check_keywords(kwargs, keywords, where)
        if "u_max" in keywords and "u_max" not in kwargs:  # the filter knows the env's actuator
            kwargs["u_max"] = env.u_max
        return cls(env.system, env.set, env.control_dt, num_envs, **kwargs)

    factory.keywords = keywords  # type: ignore[attr-defined]
    return factory


def make_filter(name: str, env: Any, **kwargs: Any) -> InputLaw:
    """Build the registered filter ``name`` for ``env`` (a :class:`SafeShareEnv`)."""
    if not isinstance(name, str):
        raise TypeError(f"safety filter name must be a str, got {type(name).__name__}")
    if name not in FILTERS:
        # the reports call the unfiltered arm "none"; gym.make takes None for it
        hint = " (the unfiltered env is safety_filter=None, not the string)" if name.lower() == "none" else ""
        raise ValueError(f"unknown safety filter {name!r}; expected one of {sorted(FILTERS)}{hint}")
    return FILTERS[name](env, **kwargs)


def check_law_arguments(system: Any, admissible_set: Any, control_dt: Any, num_envs: Any) -> tuple[float, int]:
    """Validate what every input law is built from; return ``(control_dt, num_envs)``.

    Raises:
        TypeError: ``system`` or ``admissible_set`` of the wrong type.
        ValueError: dimensions that differ, a bad period or batch size.
    """
    from .._validation import check_positive
    from ..sets import AdmissibleSet
    from ..system import LinearMechanicalSystem

    if not isinstance(system, LinearMechanicalSystem):
        raise TypeError(f"system must be a LinearMechanicalSystem, got {type(system).__name__}")
    if not isinstance(admissible_set, AdmissibleSet):
        raise TypeError(f"admissible_set must be an AdmissibleSet, got {type(admissible_set).__name__}")
    if system.n != admissible_set.n:
        raise ValueError(f"system has n = {system.n} but the admissible set has n = {admissible_set.n}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    return check_positive(control_dt, "control_dt"), int(num_envs)


def common_step_info(law: Any, region: NDArray) -> dict[str, Any]:
    """The ``info`` arrays every filter reports for the step just taken (and the step's count
    into ``total_intervened_steps``): ``intervened``, ``authority``, ``region`` and the totals."""
    law.total_intervened_steps += law._step_intervened
    return {
        "intervened": law._step_intervened.copy(),
        "authority": law.authority.copy(),
        "region": region,
        "total_interventions": law.total_interventions.copy(),
        "total_intervened_steps": law.total_intervened_steps.copy(),
    }


def region_names(codes: NDArray) -> list[str]:
    """Turn region codes (0 safe, 1 hysteresis, 2 danger) into names."""
    return [REGIONS[int(c)] for c in np.atleast_1d(codes)]
