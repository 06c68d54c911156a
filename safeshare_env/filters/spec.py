"""Filter specs: ``"state"``, ``"none"`` or ``"state[release=predictive,eps=0.04]"``, a registered
filter's name with keyword arguments, as ``evaluate.py`` and ``train.py`` take them.

:func:`parse_filter_spec` reads one into ``(name, kwargs)``; :func:`merge_filter_kwargs` puts a
``--filter-kwargs`` JSON object next to a spec's own keywords (a keyword set twice is an error).
"""

from __future__ import annotations

import ast
import json
import re
from typing import Any

from .base import FILTERS

__all__ = [
    "parse_filter_spec", "canonical_spec", "split_top", "parse_filter_kwargs_json", "merge_filter_kwargs",
    "creator_error", "spec_value",
]

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_BARE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")
_CLOSE = {"[": "]", "(": ")", "{": "}"}


def split_top(text: str, what: str) -> list[str]:
    """``text`` split at the commas outside brackets and quotes.

    Raises:
        ValueError: unbalanced brackets or quotes (the message starts with ``what``).
    """
    parts, opened, quote, cur = [], [], None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in _CLOSE:
            opened.append(ch)
        elif ch in "])}":
            if not opened or _CLOSE[opened.pop()] != ch:
                raise ValueError(f"{what}: unbalanced {ch!r} in {text!r}")
        elif ch == "," and not opened:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    if quote or opened:
        raise ValueError(f"{what}: unclosed {quote or opened[-1]!r} in {text!r}")
    parts.append("".join(cur))
    return parts


def _literal(text: str, spec: str) -> Any:
    """A keyword's value: a Python literal (``0.04``, ``2``, ``'a b'``, ``True``, ``(1, 2)``),
    ``true``/``false``, ``inf``, or a bare word read as a string (``predictive``)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        pass
    if text in ("true", "false"):
        return text == "true"
    if text in ("inf", "+inf", "-inf"):
        return float(text)
    if _BARE.fullmatch(text):
        return text
    raise ValueError(f"filter spec {spec!r}: value {text!r} is not a number, string, bool or literal")


def parse_filter_spec(spec: str) -> tuple[str | None, dict[str, Any]]:
    """``(name, kwargs)`` of a filter spec: ``"none"`` (unfiltered), a registered name
    (``"state"``), or a name with keyword arguments, ``"state[eps=0.04,delta=0.01]"`` or
    ``"state[release=predictive]"``.

    Values are Python literals (numbers, quoted strings, ``True``/``False``, tuples), ``true`` /
    ``false``, ``inf``, or bare words read as strings. The kwargs go to the filter over the run's
    ``filter_kwargs`` for that (env, name) (``evaluation.runner.EvalConfig.effective_filter_kwargs``).

    Raises:
        TypeError: ``spec`` is not a string.
        ValueError: bad syntax (the message says what), keyword arguments on ``none``, or an
            unknown filter (the message lists the registered ones).
    """
    if not isinstance(spec, str):
        raise TypeError(f"a filter spec must be a string, got {type(spec).__name__}")
    text = spec.strip()
    allowed = ["none", *sorted(FILTERS)]
    name, sep, rest = text.partition("[")
    name = name.strip()
    if not _NAME.fullmatch(name):
        raise ValueError(f"filter spec {spec!r}: expected NAME or NAME[key=value,...] with NAME among {allowed}")
    if name not in allowed:
        raise ValueError(f"unknown filter(s) {[name]}; expected names among {allowed} (spec {spec!r})")
    if not sep:
        return (None if name == "none" else name), {}
    if not rest.endswith("]"):
        raise ValueError(f"filter spec {spec!r}: expected NAME[key=value,...] ending with ']'")
    body = rest[:-1]
    if name == "none":
        raise ValueError(f"filter spec {spec!r}: 'none' (unfiltered) takes no keyword arguments")
    if not body.strip():
        raise ValueError(f"filter spec {spec!r}: empty keyword list (write {name!r} for the defaults)")
    kwargs: dict[str, Any] = {}
    for item in split_top(body, f"filter spec {spec!r}"):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not _NAME.fullmatch(key) or not value:
            raise ValueError(f"filter spec {spec!r}: expected key=value, got {item.strip()!r}")
        if key in kwargs:
            raise ValueError(f"filter spec {spec!r}: keyword {key!r} given twice")
        kwargs[key] = _literal(value, spec)
    return name, kwargs


def canonical_spec(spec: str) -> str:
    """The label of a spec: without blanks around the name, the keys and the values."""
    name, sep, rest = spec.strip().partition("[")
    if not sep:
        return name.strip()
    items = [i.partition("=") for i in split_top(rest[:-1], "filter spec")]
    return f"{name.strip()}[{','.join(f'{k.strip()}={v.strip()}' for k, _, v in items)}]"


def spec_value(v: Any) -> str:
    """A keyword's value as a spec writes it (read back by :func:`parse_filter_spec`)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str) and _BARE.fullmatch(v) and v not in ("true", "false", "inf", "+inf", "-inf"):
        return v
    return repr(v)


def parse_filter_kwargs_json(text: str | None, flag: str = "--filter-kwargs") -> dict[str, Any] | None:
    """A filter's keyword arguments from a JSON object (``'{"eps": 0.04}'``); None for None or ``""``.

    Raises:
        ValueError: not JSON, or JSON that is not an object (the message names ``flag``).
    """
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{flag} must be a JSON object such as '{{\"eps\": 0.04}}': {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{flag} must be a JSON object such as '{{\"eps\": 0.04}}', got {text!r}")
    return value


def merge_filter_kwargs(spec: str, filter_kwargs: dict[str, Any] | None) -> tuple[str | None, dict[str, Any] | None]:
    """``(name, kwargs)`` of the filter ``spec`` with ``filter_kwargs`` added: the keywords of
    ``spec``'s brackets and those of ``filter_kwargs`` together (None if neither has any).

    Raises:
        TypeError: ``filter_kwargs`` not a dict or None.
        ValueError: a bad spec (:func:`parse_filter_spec`), keyword arguments for ``none``, or a
            keyword set in both (the message names it).
    """
    if filter_kwargs is not None and not isinstance(filter_kwargs, dict):
        raise TypeError(f"filter_kwargs must be a dict or None, got {type(filter_kwargs).__name__}")
    name, own = parse_filter_spec(spec)
    if name is None and filter_kwargs:
        raise ValueError(f"filter kwargs {sorted(filter_kwargs)} given for {spec!r} (unfiltered, no filter to take them)")
    both = sorted(set(own) & set(filter_kwargs or {}))
    if both:
        raise ValueError(f"filter spec {spec!r} and the filter kwargs both set {both}; give each keyword once")
    merged = {**own, **(filter_kwargs or {})}
    return name, (merged or None)


def creator_error(exc: BaseException) -> BaseException:
    """The error an env's creator raised, without ``gym.make``'s copy of it: Gymnasium re-raises a
    creator's ``TypeError``/``ValueError`` as the same type with "... was raised from the
    environment creator for ID with kwargs (...)" appended (the kwargs a second time), chained
    ``from`` the original, which this returns (``exc`` itself if it is not such a copy)."""
    cause = exc.__cause__
    if isinstance(cause, type(exc)) and str(exc).startswith(str(cause)) and "environment creator" in str(exc):
        return cause
    return exc
