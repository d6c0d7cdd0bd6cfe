"""The formats usdmat writes, as package data: JSON Schemas (report, library, scanner profiles, synthetic datasets)
and the codeless USD schema plug-in `usdmat_capture` (``UsdmatCaptureAPI``).

They ship inside the package so that an installed wheel registers the USD schema and validates its reports exactly
as a checkout does.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SCHEMAS"]

#: Folder holding the schema files.
SCHEMAS = Path(__file__).resolve().parent
