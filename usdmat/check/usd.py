"""USD rules: `pxr.UsdValidation` (what usd-core 26.11 ships) on the default selections and on each preview
variant, plus the package layout and ARKit rules of `usdmat.check.arkit` and the MaterialX rules of
`usdmat.check.mtlx`, which run where usd-core's registry knows no MaterialX node ids (it has no usdMtlx plugin).
"""

from __future__ import annotations

import functools
import zipfile
from pathlib import Path

from usdmat.check.findings import Finding
from usdmat.errors import InputError

__all__ = ["MTLX_EXTENSION", "USD_EXTENSIONS", "usd_findings"]

USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
MTLX_EXTENSION = ".mtlx"

# usd-core has no usdMtlx plugin, so Sdr knows no MaterialX node ids and ShaderSdrCompliance reports every ND_*
# shader as MissingShaderIdInRegistry. That says nothing about the asset; only that one error, and only for
# MaterialX ids (usdmat.check.mtlx.MTLX_ID_PREFIX), is filtered, and the network is validated with MaterialX
# instead (usdmat.check.mtlx).
_MISSING_SHADER_ID = "MissingShaderIdInRegistry"
# usdchecker.cpp drops RootPackageValidator unless --rootPackageOnly: UsdzPackageValidator checks the root package
# and any nested one, so running both reports every layout error twice.
_SKIPPED_VALIDATORS = frozenset(("usdUtilsValidators:RootPackageValidator",))
# usdchecker validates every variant combination up to 1000 runs; usdmat assets have one `preview` set, so each
# variant is validated on its own (not the cartesian product) and this bounds pathological inputs.
_MAX_VARIANT_RUNS = 64


def usd_findings(path: Path, *, profile: str, mtlx: bool) -> list[Finding]:
    """Findings for a USD layer or package: package layout, `pxr.UsdValidation` on every variant, ARKit rules
    (profile "arkit"), usd-core's diagnostics, and the MaterialX networks (with `mtlx`)."""
    from pxr import Tf, Usd, UsdUtils

    from usdmat.check import arkit as rules_arkit
    from usdmat.check import mtlx as rules_mtlx

    is_package = path.suffix.lower() == ".usdz"
    if is_package and not zipfile.is_zipfile(path):
        raise InputError(f"{path} is not a zip archive, so it is not a usdz package")
    findings: list[Finding] = []
    if is_package:
        layout = rules_arkit.package_layout_rules(path)
        if any(f.rule == "usdz:ZipStructure" and f.path == str(path) for f in layout):
            return layout  # no zip directory to read: neither usd-core nor the other rules can go on
        if profile == "arkit":
            findings += rules_arkit.arkit_package_rules(path)
    # A delegate collects usd-core's warnings as data instead of letting them print over the CLI's output.
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        # Each argument is a Tf error; its commentary is the sentence meant for people.
        stage, reason = None, "; ".join(" ".join(str(getattr(e, "commentary", e)).split()) for e in exc.args)
    else:
        reason = "usd-core returned no stage"
    if stage is None:
        if not is_package:
            raise InputError(f"cannot read {path} as a USD layer: {reason}")
        # usd-core refuses compressed entries outright, so its own package validators never run: the layout
        # rules read with the standard library say why.
        findings += layout
        findings.append(Finding("usdmat:StageOpen", "error", f"usd-core cannot open the package: {reason}",
                                str(path)))
        return findings
    if profile == "arkit" and not is_package:
        findings.append(Finding("arkit:Package", "warning",
                                "ARKit clients read .usdz packages; the package rules were not run on this layer",
                                str(path)))
    filtered: set[str] = set()
    validated = _validate_all_variants(stage, profile, filtered)
    if is_package:
        # always: a forged zip directory or a compressed entry that usd-core still reads is no valid package either
        findings += rules_arkit.package_layout_rules(path, reported=tuple(validated))
    findings += validated
    findings += _diagnostic_findings(delegate)
    if filtered:
        done = "validated with the MaterialX library instead" if mtlx else "not validated (MaterialX checks off)"
        findings.append(Finding(
            "usdmat:MaterialXShaderIds", "info",
            f"{len(filtered)} MaterialX shader(s) ({rules_mtlx.MTLX_ID_PREFIX}*) are unknown to usd-core's shader registry "
            f"(no usdMtlx plugin), so ShaderSdrCompliance.{_MISSING_SHADER_ID} was filtered for them; the MaterialX "
            f"network was {done}", None))
    if mtlx:
        findings += rules_mtlx.usd_network_rules(stage)
        sibling = path.with_suffix(MTLX_EXTENSION)
        if not is_package and sibling.is_file():
            findings += rules_mtlx.mtlx_file_rules(sibling, required=False)
    return findings


@functools.lru_cache(maxsize=1)
def _validation_context():
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    names = sorted(m.name for m in registry.GetAllValidatorMetadata() if m.name not in _SKIPPED_VALIDATORS)
    return UsdValidation.ValidationContext(registry.GetOrLoadValidatorsByName(names))


def _stage_findings(stage, profile: str, filtered: set[str]) -> list[Finding]:
    """Findings of every validator (and the ARKit stage rules) for the current selections.

    Paths of the MaterialX shaders whose MissingShaderIdInRegistry error was dropped are added to `filtered`.
    """
    from usdmat.check import arkit as rules_arkit

    findings = []
    for error in _validation_context().Validate(stage):
        shaders = _filtered_mtlx_shaders(error)
        if shaders:
            filtered.update(shaders)
        else:
            findings.append(_from_validation_error(error))
    if profile == "arkit":
        findings += rules_arkit.arkit_stage_rules(stage)
    return findings


def _validate_all_variants(stage, profile: str, filtered: set[str]) -> list[Finding]:
    """Validate the default selections, then each variant of each variant set, as usdchecker does.

    Selections are authored in the session layer, which is thrown away with the stage, so the file is not touched.
    """
    from pxr import Usd

    findings = _stage_findings(stage, profile, filtered)
    variant_sets = [(prim.GetPath(), name, prim.GetVariantSet(name).GetVariantNames())
                    for prim in stage.Traverse() if prim.HasVariantSets()
                    for name in prim.GetVariantSets().GetNames()]
    runs = 0
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim_path, set_name, variants in variant_sets:
            variant_set = stage.GetPrimAtPath(prim_path).GetVariantSet(set_name)
            for variant in variants:
                if runs == _MAX_VARIANT_RUNS:
                    findings.append(Finding("usdmat:VariantLimit", "info",
                                            f"stopped after validating {runs} variants", str(prim_path)))
                    return findings
                variant_set.SetVariantSelection(variant)
                findings += _stage_findings(stage, profile, filtered)
                runs += 1
            variant_set.ClearVariantSelection()
    return findings


def _site_path(error) -> str | None:
    for site in error.GetSites():
        if site.IsProperty():
            return str(site.GetProperty().GetPath())
        if site.IsPrim():
            return str(site.GetPrim().GetPath())
        if site.GetLayer():
            return site.GetLayer().identifier
    return None


def _filtered_mtlx_shaders(error) -> list[str]:
    """Prim paths when `error` is MissingShaderIdInRegistry on MaterialX shaders only (see _MISSING_SHADER_ID)."""
    from usdmat.check.mtlx import is_mtlx_shader

    if error.GetName() != _MISSING_SHADER_ID:
        return []
    sites = [s for s in error.GetSites() if s.IsProperty() or s.IsPrim()]
    prims = [s.GetProperty().GetPrim() if s.IsProperty() else s.GetPrim() for s in sites]
    return [str(p.GetPath()) for p in prims] if prims and all(is_mtlx_shader(p) for p in prims) else []


def _from_validation_error(error) -> Finding:
    """A `pxr.UsdValidation.ValidationError` as a Finding (its identifier is the rule)."""
    from pxr import UsdValidation

    kind = error.GetType()
    severity = {UsdValidation.ValidationErrorType.Error: "error",
                UsdValidation.ValidationErrorType.Warn: "warning"}.get(kind, "info")
    validator = error.GetValidator()
    rule = error.GetIdentifier() or (validator.GetMetadata().name if validator else "usdValidation")
    return Finding(str(rule), severity, error.GetMessage(), _site_path(error))


def _diagnostic_findings(delegate) -> list[Finding]:
    """usd-core warnings issued while opening and validating (most repeat a validator's error, so only "info")."""
    return [Finding("usd:Diagnostic", "info", " ".join(d.commentary.split()), None)
            for d in delegate.TakeUncoalescedDiagnostics()]
