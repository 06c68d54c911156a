"""The JSON schema of the benchmark report's ``metrics.json`` and a small validator (no
``jsonschema`` dependency). The safety campaign's ``metrics.json`` is another document, with its
own schema and version (:data:`.campaign_report.CAMPAIGN_SCHEMA`, validated here too).

:data:`SCHEMA` is a JSON Schema (draft 2020-12 subset); the report writes it next to the metrics
as ``schema.json``. :func:`validate` checks a document against a schema using the keywords the
schema uses: ``type`` (a name or a list of names), ``properties``, ``required``,
``additionalProperties`` (bool or schema), ``items``, ``enum``, ``minimum``, ``maximum``.
"""

from __future__ import annotations

from typing import Any

from .metrics import METRIC_DEFINITIONS

__all__ = ["SCHEMA", "SCHEMA_VERSION", "SchemaError", "validate", "validate_metrics"]

#: the version of the benchmark report's metrics.json (the campaign's: ``.campaign_report.CAMPAIGN_SCHEMA_VERSION``)
SCHEMA_VERSION = 4  # 2: input_smoothness, interventions_per_min, mean_intervention_length; filter specs; 3: peak_input_over_stick, peak_speed; 4: compile_s

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_FRACTION = {"type": "number", "minimum": 0.0, "maximum": 1.0}
_FRACTION_OR_NULL = {"type": ["number", "null"], "minimum": 0.0, "maximum": 1.0}
_COUNT = {"type": "integer", "minimum": 0}
_NONNEG_OR_NULL = {"type": ["number", "null"], "minimum": 0.0}


def _stat(kind: dict[str, Any], what: str) -> dict[str, dict[str, Any]]:
    return {
        f"{what}_mean": {**kind, "description": f"mean over episodes of {what}"},
        f"{what}_std": {**_NONNEG_OR_NULL, "description": f"std over episodes (ddof 0) of {what}"},
    }


_RECORD_PROPS: dict[str, dict[str, Any]] = {
    "env": {"type": "string", "description": "Gymnasium id"},
    "operator": {"type": "string", "description": "registered operator name or SB3 model path"},
    "filter": {"type": "string", "description": "the filter's label: 'none', a registered safety filter's name, or a "
               "spec name[key=value,...] (that filter with these keyword arguments over the defaults)"},
    "episodes": {"type": "integer", "minimum": 1, "description": METRIC_DEFINITIONS["episodes"]},
    "seeds": {"type": "array", "items": {"type": "integer"}, "description": "seed of each episode"},
    "steps": {**_COUNT, "description": "operator steps, summed over episodes"},
    "inner_steps": {**_COUNT, "description": METRIC_DEFINITIONS["inner_steps"]},
    "violating_inner_steps": {**_COUNT, "description": METRIC_DEFINITIONS["violating_inner_steps"]},
    "episodes_violating": {**_COUNT, "description": METRIC_DEFINITIONS["episodes_violating"]},
    "failure_rate": {**_FRACTION, "description": METRIC_DEFINITIONS["failure_rate"]},
    "deepest_violation": {"type": "number", "minimum": 0.0, "description": METRIC_DEFINITIONS["deepest_violation"]},
    "peak_input_over_stick": {**_NONNEG_OR_NULL, "description": METRIC_DEFINITIONS["peak_input_over_stick"]},
    "peak_speed": {"type": "number", "minimum": 0.0, "description": METRIC_DEFINITIONS["peak_speed"]},
    **_stat({"type": "number", "minimum": 0.0}, "violating_inner_steps_per_episode"),
    **_stat(_FRACTION, "controller_time_fraction"),
    **_stat(_FRACTION, "intervened_step_fraction"),
    **_stat({"type": "number", "minimum": 0.0}, "authority_switches_per_min"),
    **_stat({"type": "number", "minimum": 0.0}, "intrusiveness"),
    **_stat(_NONNEG_OR_NULL, "input_smoothness"),
    **_stat({"type": "number", "minimum": 0.0}, "interventions_per_min"),
    **_stat(_NONNEG_OR_NULL, "mean_intervention_length"),
    **_stat(_NUM, "return"),
    **_stat(_NONNEG_OR_NULL, "tracking_rmse"),
    **_stat(_NONNEG_OR_NULL, "path_deviation"),
    **_stat({"type": "number", "minimum": 0.0}, "compute_us_per_inner_step"),
    "compile_s": {"type": "number", "minimum": 0.0, "description": METRIC_DEFINITIONS["compile_s"]},
    "success_rate": {**_FRACTION_OR_NULL, "description": METRIC_DEFINITIONS["success_rate"]},
    "success_std": {**_NONNEG_OR_NULL, "description": "std over episodes of the 0/1 success"},
    "path_deviation_episodes": {**_COUNT, "description": "episodes entering path_deviation"},
    "mean_intervention_length_episodes": {**_COUNT, "description": "episodes with at least one controller interval "
                                          "(those entering mean_intervention_length)"},
}

#: the schema of metrics.json
SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "SafeShare evaluation metrics",
    "type": "object",
    "required": ["schema_version", "settings", "versions", "metric_definitions", "records"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"type": "integer", "enum": [SCHEMA_VERSION]},
        "settings": {
            "type": "object",
            "required": ["envs", "operators", "filters", "episodes", "seed", "seeds", "workers", "filter_kwargs"],
            "properties": {
                "envs": {"type": "array", "items": {"type": "string"}},
                "operators": {
                    "type": "object",
                    "additionalProperties": {"type": "array", "items": {"type": "string"}},
                    "description": "operators evaluated on each env",
                },
                "filters": {"type": "array", "items": {"type": "string"}},
                "episodes": {"type": "integer", "minimum": 1},
                "seed": {"type": "integer", "description": "base seed: episode k uses seed + k"},
                "seeds": {"type": "array", "items": {"type": "integer"}},
                "workers": {"type": "integer", "minimum": 1},
                "backend": {"type": "string", "enum": ["local", "ray"],
                            "description": "where the episodes ran: local processes or Ray tasks"},
                "filter_kwargs": {"type": "object", "description": "'env|filter' -> kwargs given to gym.make"},
                "started_utc": {"type": "string"},
                "wall_time_s": {"type": "number", "minimum": 0.0},
                "command": {"type": "string"},
                "git_commit": {"type": ["string", "null"]},
            },
        },
        "versions": {"type": "object", "additionalProperties": {"type": ["string", "null"]}},
        "metric_definitions": {"type": "object", "additionalProperties": {"type": "string"}},
        "records": {
            "type": "array",
            "items": {
                "type": "object",
                "required": sorted(_RECORD_PROPS),
                "additionalProperties": False,
                "properties": _RECORD_PROPS,
            },
        },
    },
}


class SchemaError(ValueError):
    """The document does not follow the schema; the message gives the JSON path."""


_TYPES: dict[str, Any] = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "null": type(None),
}


def _is_type(value: Any, name: str) -> bool:
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if name == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value  # no NaN
    if name not in _TYPES:
        raise ValueError(f"schema uses unsupported type {name!r}")
    return isinstance(value, _TYPES[name])


def validate(doc: Any, schema: dict[str, Any], path: str = "$") -> None:
    """Check ``doc`` against ``schema``; raise :class:`SchemaError` naming the first bad path."""
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_is_type(doc, t) for t in types):
            raise SchemaError(f"{path}: expected {' or '.join(types)}, got {type(doc).__name__} {doc!r:.60}")
    if "enum" in schema and doc not in schema["enum"]:
        raise SchemaError(f"{path}: {doc!r} is not one of {schema['enum']}")
    if isinstance(doc, (int, float)) and not isinstance(doc, bool):
        if "minimum" in schema and doc < schema["minimum"]:
            raise SchemaError(f"{path}: {doc} < minimum {schema['minimum']}")
        if "maximum" in schema and doc > schema["maximum"]:
            raise SchemaError(f"{path}: {doc} > maximum {schema['maximum']}")
    if isinstance(doc, dict):
        missing = [k for k in schema.get("required", []) if k not in doc]
        if missing:
            raise SchemaError(f"{path}: missing required key(s) {missing}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for k, v in doc.items():
            if k in props:
                validate(v, props[k], f"{path}.{k}")
            elif extra is False:
                raise SchemaError(f"{path}: unexpected key {k!r}; allowed {sorted(props)}")
            elif isinstance(extra, dict):
                validate(v, extra, f"{path}.{k}")
    if isinstance(doc, list) and "items" in schema:
        for i, v in enumerate(doc):
            validate(v, schema["items"], f"{path}[{i}]")


def validate_metrics(doc: Any) -> None:
    """Check a loaded ``metrics.json`` against :data:`SCHEMA` (raises :class:`SchemaError`)."""
    validate(doc, SCHEMA)
