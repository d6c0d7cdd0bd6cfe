"""The report.json rule: the report beside an asset is readable JSON that its JSON Schema accepts."""

from __future__ import annotations

import json
from pathlib import Path

from usdmat.check.findings import Finding
from usdmat.schemas import SCHEMAS

__all__ = ["REPORT_SCHEMA", "report_findings"]

# The JSON Schema for report.json, shipped as package data.
REPORT_SCHEMA = SCHEMAS / "report.schema.json"


def report_findings(report: Path, schema_path: Path = REPORT_SCHEMA) -> list[Finding]:
    """Findings for `report` against the schema at `schema_path` (an "info" one when there is no schema file)."""
    if not schema_path.is_file():
        return [Finding("report:Schema", "info", f"report.json not checked: no schema at {schema_path}",
                        str(report))]
    import jsonschema

    try:
        data = json.loads(report.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return [Finding("report:Json", "error", f"report.json is not readable JSON: {exc}", str(report))]
    schema = json.loads(schema_path.read_text(encoding="utf-8"))
    validator_class = jsonschema.validators.validator_for(schema)
    try:
        validator_class.check_schema(schema)
    except jsonschema.SchemaError as exc:
        return [Finding("report:Schema", "error", f"the schema {schema_path} is invalid: {exc.message}",
                        str(schema_path))]
    errors = sorted(validator_class(schema).iter_errors(data), key=lambda e: list(map(str, e.absolute_path)))
    return [Finding("report:Schema", "error", error.message,
                    f"{report}#" + "".join(f"/{part}" for part in error.absolute_path)) for error in errors]
