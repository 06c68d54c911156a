"""The JSON schema of the benchmark report's ``metrics.json`` and its validator. The safety
campaign's ``metrics.json`` is another document, with its own schema and version
(:data:`.campaign_report.CAMPAIGN_SCHEMA`, validated here too).

:data:`SCHEMA` is a JSON Schema (draft 2020-12); the report writes it next to the metrics as
``schema.json``. :func:`validate` checks a document with ``jsonschema`` (numbers exclude NaN,
integers exclude floats such as ``2.0``) and raises :class:`SchemaError` with the JSON path.
"""

from __future__ import annotations

from typing import Any

import jsonschema

from .metrics import METRIC_DEFINITIONS

__all__ = ["SCHEMA", "SCHEMA_VERSION", "SchemaError", "validate", "validate_metrics"]

#: the version of the benchmark report's metrics.json (the campaign's: ``.campaign_report.CAMPAIGN_SCHEMA_VERSION``)
SCHEMA_VERSION = 5  # 2: input_smoothness, interventions_per_min, mean_intervention_length; filter specs;
# 3: peak_input_over_stick, peak_speed; 4: compile_s; 5: ratios_to_least_restrictive (issue 27, item 3)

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

_RATIO = {"type": ["number", "null"], "minimum": 0.0,
          "description": "the filter's mean over the paired episodes / the reference's; null where the reference's "
                         "mean is 0 (infinite if the filter's is above 0, undefined if both are 0)"}
_RATIO_PROPS: dict[str, dict[str, Any]] = {
    "env": {"type": "string"},
    "filter": {"type": "string", "description": "the compared filter's label"},
    "reference": {"type": "string", "description": "the least restrictive filter's label ('hj' or an hj[...] spec)"},
    "episodes": {"type": "integer", "minimum": 1, "description": "paired episodes (the seeds both ran)"},
    "seeds": {"type": "array", "items": {"type": "integer"}},
    "controller_time": {**_FRACTION, "description": "mean controller time fraction of the filter"},
    "reference_controller_time": {**_FRACTION, "description": "the same mean of the reference"},
    "controller_time_ratio": _RATIO,
    "intrusiveness": {"type": "number", "minimum": 0.0, "description": "mean intrusiveness of the filter"},
    "reference_intrusiveness": {"type": "number", "minimum": 0.0, "description": "the same mean of the reference"},
    "intrusiveness_ratio": _RATIO,
}
_RATIO_ROW = {"type": "object", "required": sorted(_RATIO_PROPS), "additionalProperties": False,
              "properties": {**_RATIO_PROPS, "operator": {"type": "string"}}}
_RATIO_ENV_ROW = {**_RATIO_ROW, "properties": _RATIO_PROPS}
#: metrics.json's ratios to the least restrictive filter (evaluation.hj_ratios): empty lists without hj in the run
_RATIOS = {
    "type": "object",
    "required": ["reference", "zero_rule", "envs", "rows"],
    "additionalProperties": False,
    "properties": {
        "reference": {"type": "string"},
        "zero_rule": {"type": "string"},
        "envs": {"type": "array", "items": {
            "type": "object", "required": ["env", "reference", "bound", "filters"], "additionalProperties": False,
            "properties": {
                "env": {"type": "string"},
                "reference": {"type": "string"},
                "bound": {"type": "object", "required": ["u_max", "env_u_max", "input_scale", "source"],
                          "additionalProperties": False,
                          "description": "the input bound the reference ran under: its u_max, the env's (null: the "
                                         "other filters ran unbounded), the stick's full scale, where u_max came from",
                          "properties": {"u_max": {"type": "number", "exclusiveMinimum": 0.0},
                                         "env_u_max": {"type": ["number", "null"]},
                                         "input_scale": {"type": "number"},
                                         "source": {"enum": ["filter_kwargs", "env", "stick"]}}},
                "filters": {"type": "array", "items": _RATIO_ENV_ROW,
                            "description": "per filter, the env's operators pooled"},
            }}},
        "rows": {"type": "array", "items": {**_RATIO_ROW, "required": sorted([*_RATIO_PROPS, "operator"])},
                 "description": "per (env, operator, filter)"},
    },
}

#: the schema of metrics.json
SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "SafeShare evaluation metrics",
    "type": "object",
    "required": ["schema_version", "settings", "versions", "metric_definitions", "records",
                 "ratios_to_least_restrictive"],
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
        "ratios_to_least_restrictive": _RATIOS,
    },
}


class SchemaError(ValueError):
    """The document does not follow the schema; the message gives the JSON path."""


def _is_number(checker: Any, value: Any) -> bool:
    """JSON numbers: ints and floats, not bools, not NaN (json.dumps would write it as ``NaN``)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value


def _is_integer(checker: Any, value: Any) -> bool:
    """Python ints only (not bools, not a float such as ``2.0``)."""
    return isinstance(value, int) and not isinstance(value, bool)


#: draft 2020-12, with the number and integer types above
_Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine_many(
        {"number": _is_number, "integer": _is_integer}),
)


def validate(doc: Any, schema: dict[str, Any]) -> None:
    """Check ``doc`` against ``schema`` (``jsonschema``, draft 2020-12); raise :class:`SchemaError`
    naming the JSON path of the most relevant error.

    Raises:
        SchemaError: ``doc`` does not follow ``schema``.
        jsonschema.SchemaError: ``schema`` itself is not a valid schema.
    """
    _Validator.check_schema(schema)
    error = jsonschema.exceptions.best_match(_Validator(schema).iter_errors(doc))
    if error is not None:
        raise SchemaError(f"{error.json_path}: {error.message}") from error


def validate_metrics(doc: Any) -> None:
    """Check a loaded ``metrics.json`` against :data:`SCHEMA` (raises :class:`SchemaError`)."""
    validate(doc, SCHEMA)
