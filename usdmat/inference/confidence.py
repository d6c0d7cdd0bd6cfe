"""Do no harm, per map: ship an estimated map only as far as held-out data shows it beats its constant default.

Every map an estimator makes has an honest fallback that needs no model: the scan itself as albedo ("no
delighting"), the flat normal, constant roughness and specular, T = 0 and O = 1 (no holes). A *calibration*
(``calibration.json`` beside the ONNX models, written by ``usdmat calibrate``) records, for each map, the shrink
weight ``w`` in [0, 1] that did best against that default on held-out scans:

- albedo: ``scan + w * (delit - scan)`` (linear light)
- normal: ``normalize((1 - w) * flat + w * n)``
- roughness, specular: ``c + w * (x - c)`` with the calibrated constant ``c``
- transmittance: ``w * T``
- opacity (binary): the estimate when ``w >= 0.5``, else all opaque

``w`` is the best weight that loses against the default on no held-out dataset, so a map that helps on average
but hurts one kind of material (say, T on opaque sheets) is shrunk or not shipped; ``w = 0`` means the default
ships and the map is reported as "default".

The albedo's gate may also be per scan: M_D's own *claimed shading* (:func:`claimed_shading`, how far it changed
the scan locally) is large where a scan really is lit from one side (relief, cast shadows) and smaller where it
mistakes a print or a diffuse-lit sheet for a shaded one, so a scan whose claim reaches the gate's
``strong_threshold`` gets its ``strong_weight`` instead of ``weight`` (both fitted on held-out scans by the same
rule). The pair is optional in the file: usdmat before it reads such a calibration as ``weight`` for every scan.

A calibration belongs to the exact model files it was fitted for (their sha256): with none, or one for other
files, every estimated map falls back to its default.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdmat.errors import ModelError

__all__ = [
    "CALIBRATION_FILE",
    "CALIBRATION_SCHEMA",
    "MAP_NAMES",
    "SOURCES",
    "UNCALIBRATED_CONSTANT",
    "Calibration",
    "MapGate",
    "blend_albedo",
    "claimed_shading",
    "default_svbsdf",
    "describe_claim",
    "gate_albedo",
    "gate_svbsdf",
    "load_calibration",
    "map_provenance",
]

CALIBRATION_FILE = "calibration.json"
CALIBRATION_SCHEMA = "usdmat.calibration/1"
MAP_NAMES = ("albedo", "normal", "roughness", "specular", "transmittance", "opacity")
#: where a shipped map came from (report.json ``extra.maps.<map>.source``)
SOURCES = ("measured", "estimated", "default")
#: roughness / specular constant when no calibration supplies one (the naive UMat-like baseline)
UNCALIBRATED_CONSTANT = 0.5
_BAND = 512
# claimed_shading: luminance floor (linear) so that black pixels do not dominate the logs; the high-pass blur (px);
# the tile (px) and the most tiles per side it looks at
_SHADING_FLOOR = 1e-3
_SHADING_SIGMA = 8.0
_SHADING_TILE = 256
_SHADING_TILES = 4


@dataclass(frozen=True)
class MapGate:
    """How far one estimated map is trusted.

    Parameters
    ----------
    weight : float in [0, 1]
        Shrink weight toward the default (0: the default ships, 1: the estimate as the network made it).
    constant : float or None
        The default's value for roughness / specular (None for the other maps, whose default is fixed).
    held_out : dict
        What the calibration measured: per dataset, the default's error, the gated estimate's, and the gain.
    reason : str
        One line for the report.
    strong_weight, strong_threshold : float or None
        Albedo only: the weight for a scan whose :func:`claimed_shading` is at least `strong_threshold`
        (both None: one weight for every scan).
    """

    weight: float
    constant: float | None = None
    held_out: dict = field(default_factory=dict)
    reason: str = ""
    strong_weight: float | None = None
    strong_threshold: float | None = None

    def __post_init__(self):
        for value in (self.weight, self.strong_weight):
            if value is not None and not (0.0 <= float(value) <= 1.0):
                raise ValueError(f"gate weight must be in [0, 1], got {value!r}")
        if (self.strong_weight is None) != (self.strong_threshold is None):
            raise ValueError("strong_weight and strong_threshold go together")
        if self.strong_threshold is not None and not (float(self.strong_threshold) >= 0.0):
            raise ValueError(f"strong_threshold must be >= 0, got {self.strong_threshold!r}")

    @property
    def per_scan(self) -> bool:
        """True when the weight depends on the scan's claimed shading."""
        return self.strong_threshold is not None

    @property
    def max_weight(self) -> float:
        """The largest weight any scan can get: 0 means the estimate never ships, so it need not be made."""
        return max(float(self.weight), float(self.strong_weight or 0.0))

    def weight_for(self, shading: float | None) -> float:
        """The weight for a scan whose :func:`claimed_shading` is `shading` (None: not measured)."""
        if self.per_scan and shading is not None and shading >= self.strong_threshold:
            return float(self.strong_weight)
        return float(self.weight)

    @property
    def source(self) -> str:
        """"estimated" when any of the estimate ships, else "default"."""
        return "estimated" if self.max_weight > 0 else "default"

    def to_json(self) -> dict:
        doc = {"weight": float(self.weight), "constant": self.constant, "held_out": self.held_out,
               "reason": self.reason}
        if self.per_scan:
            doc |= {"strong_weight": float(self.strong_weight), "strong_threshold": float(self.strong_threshold)}
        return doc

    @classmethod
    def from_json(cls, doc: dict) -> MapGate:
        def number(key):
            return None if doc.get(key) is None else float(doc[key])

        return cls(float(doc["weight"]), number("constant"), dict(doc.get("held_out") or {}),
                   str(doc.get("reason", "")), number("strong_weight"), number("strong_threshold"))


@dataclass(frozen=True)
class Calibration:
    """Per-map gates for one pair of model files.

    Parameters
    ----------
    gates : {map name: MapGate}, every name of :data:`MAP_NAMES`
    models : {"delight" | "svbsdf": sha256} of the files the calibration was fitted for
    datasets : list of str, the held-out datasets used
    criterion : str, how the weights were chosen
    path : str or None, the file it was read from
    """

    gates: dict
    models: dict = field(default_factory=dict)
    datasets: tuple = ()
    criterion: str = ""
    path: str | None = None

    def __post_init__(self):
        missing = [m for m in MAP_NAMES if m not in self.gates]
        if missing:
            raise ValueError(f"calibration lacks gates for {', '.join(missing)}")

    def gate(self, name: str) -> MapGate:
        return self.gates[name]

    @property
    def svbsdf_maps(self) -> tuple:
        """The maps whose M_BSDF estimate ships (weight > 0; opacity, a binary map, at weight >= 0.5): the heads
        that must run. The others ship as their defaults whatever the network says."""
        return tuple(m for m in MAP_NAMES if m != "albedo"
                     and self.gates[m].weight >= (0.5 if m == "opacity" else 0.0) and self.gates[m].weight > 0)

    @property
    def svbsdf_needed(self) -> bool:
        """False when every map M_BSDF makes ships as its default, so the network need not run."""
        return bool(self.svbsdf_maps)

    @classmethod
    def uncalibrated(cls, reason: str) -> Calibration:
        """Every map at its default: what ships when no calibration vouches for the models."""
        gates = {m: MapGate(0.0, UNCALIBRATED_CONSTANT if m in ("roughness", "specular") else None, {}, reason)
                 for m in MAP_NAMES}
        return cls(gates=gates, criterion="none: " + reason)

    @classmethod
    def identity(cls, reason: str = "trusted as is") -> Calibration:
        """Every estimated map at full weight (for callers that gate elsewhere, and for tests)."""
        gates = {m: MapGate(1.0, UNCALIBRATED_CONSTANT if m in ("roughness", "specular") else None, {}, reason)
                 for m in MAP_NAMES}
        return cls(gates=gates, criterion="identity: " + reason)

    def to_json(self) -> dict:
        return {"schema": CALIBRATION_SCHEMA, "models": dict(self.models), "datasets": list(self.datasets),
                "criterion": self.criterion, "maps": {m: self.gates[m].to_json() for m in MAP_NAMES}}

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1) + "\n"

    @classmethod
    def from_json(cls, doc: dict, path: str | None = None) -> Calibration:
        if not isinstance(doc, dict) or doc.get("schema") != CALIBRATION_SCHEMA:
            raise ModelError(f"{path or 'calibration'}: not a {CALIBRATION_SCHEMA} document")
        try:
            gates = {m: MapGate.from_json(g) for m, g in doc["maps"].items() if m in MAP_NAMES}
            return cls(gates=gates, models={str(k): str(v) for k, v in doc.get("models", {}).items()},
                       datasets=tuple(doc.get("datasets", ())), criterion=str(doc.get("criterion", "")), path=path)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelError(f"{path or 'calibration'}: invalid calibration ({exc})") from None


def load_calibration(model_infos: dict, folder=None) -> Calibration:
    """The calibration for these model files, or :meth:`Calibration.uncalibrated` when there is none.

    Parameters
    ----------
    model_infos : {"delight" | "svbsdf": ModelInfo} of the models that will run (their ``path`` and ``sha256``)
    folder : where to look for ``calibration.json``; default the folder of the svbsdf model (else the delight one)

    A calibration whose recorded sha256 differs from a model that will run is not used: it vouches for other
    weights. A malformed file is a ModelError (a broken installation, not a reason to guess).
    """
    if folder is None:
        info = model_infos.get("svbsdf") or model_infos.get("delight")
        if info is None:
            return Calibration.uncalibrated("no models")
        folder = Path(info.path).parent
    path = Path(folder) / CALIBRATION_FILE
    if not path.is_file():
        return Calibration.uncalibrated(f"no {CALIBRATION_FILE} beside the models (run `usdmat calibrate`)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: cannot read the calibration ({exc})") from None
    calibration = Calibration.from_json(doc, str(path))
    for kind, info in model_infos.items():
        if info is not None and calibration.models.get(kind) != info.sha256:
            return Calibration.uncalibrated(f"{path} was fitted for other {kind} weights (sha256 differs)")
    return calibration


def blend_albedo(scan: np.ndarray, delit: np.ndarray, weight: float) -> np.ndarray:
    """``scan + weight * (delit - scan)`` in row bands, written into a new array.

    Parameters
    ----------
    scan, delit : (H, W, 3) float32, linear
    weight : float in [0, 1]
    """
    if weight >= 1.0:
        return delit
    out = np.empty_like(delit, dtype=np.float32)
    for r0 in range(0, delit.shape[0], _BAND):
        s, d = scan[r0:r0 + _BAND], delit[r0:r0 + _BAND]
        np.subtract(d, s, out=out[r0:r0 + _BAND])
        out[r0:r0 + _BAND] *= np.float32(weight)
        out[r0:r0 + _BAND] += s
    return out


def claimed_shading(scan: np.ndarray, delit: np.ndarray) -> float:
    """How much shading M_D says it removed: the mean of |ρ - G(ρ)| for ρ = ln lum(delit) - ln lum(scan), lum being
    the mean of R, G and B (linear, floored at 1e-3) and G a Gaussian blur of 8 px.

    0.1 is a 10% local change on average. High-passed, so that a change of exposure or the lamp's slow fall-off
    over a large scan (which only the coarse pass of a large scan removes) does not count: relief shading and cast
    shadows are what tell a scan lit from one side. Measured on 256 px tiles (at most 4 x 4, each centred in an
    equal cell), the size of the scans the gates are fitted on, and averaged. Both images are the same shape,
    (H, W, 3), linear; NaN if the estimate is not finite.
    """
    from scipy.ndimage import gaussian_filter

    if scan.shape != delit.shape:
        raise ValueError(f"scan {scan.shape} and delit {delit.shape} differ in shape")

    def starts(size):
        # each tile centred in one of up to 4 equal cells: spread over the scan, and off its very edges, where a
        # scan often shows lid or margin rather than material
        if size <= _SHADING_TILE:
            return [0]
        count = min(_SHADING_TILES, math.ceil(size / _SHADING_TILE))  # (cells narrower than a tile: tiles overlap)
        cell = size / count
        return [min(size - _SHADING_TILE, max(0, round((i + 0.5) * cell - _SHADING_TILE / 2))) for i in range(count)]

    def log_luminance(image):
        return np.log(np.maximum(image.mean(axis=-1, dtype=np.float32), np.float32(_SHADING_FLOOR)))

    claims = []
    for y in starts(scan.shape[0]):
        for x in starts(scan.shape[1]):
            window = np.s_[y:y + _SHADING_TILE, x:x + _SHADING_TILE]
            # the scan clipped to [0, 1] as it is blended (gate_albedo), the estimate as it is
            ratio = log_luminance(delit[window]) - log_luminance(np.clip(scan[window], 0.0, 1.0))
            ratio -= gaussian_filter(ratio, _SHADING_SIGMA, mode="reflect")
            claims.append(float(np.mean(np.abs(ratio), dtype=np.float64)))
    return float(np.mean(claims))


def gate_albedo(scan, delit, gate: MapGate):
    """The delit scan with its albedo shrunk toward the scan itself (:func:`blend_albedo`) by the gate's weight
    for this scan (:meth:`MapGate.weight_for` its :func:`claimed_shading`); `delit` as it is at weight 1.

    Parameters
    ----------
    scan : usdmat.Scan, the directional scan that was delit
    delit : usdmat.inference.delight.DelitScan
    gate : MapGate, the albedo's

    Returns
    -------
    DelitScan whose ``details`` record ``calibrated_weight`` (and ``claimed_shading`` for a per-scan gate).
    """
    from dataclasses import replace

    details = dict(delit.details)
    shading = None
    if gate.per_scan:
        shading = claimed_shading(scan.image, delit.albedo)
        if not math.isfinite(shading):  # a broken estimate claims nothing: the base weight
            shading = None
        details |= {"claimed_shading": shading, "strong_threshold": float(gate.strong_threshold)}
    weight = gate.weight_for(shading)
    details["calibrated_weight"] = weight
    if weight >= 1.0:
        return replace(delit, details=details)
    albedo = blend_albedo(np.clip(scan.image, 0.0, 1.0), delit.albedo, weight)
    return replace(delit, albedo=albedo, details=details)


def _shrink_normal(normal: np.ndarray, weight: float) -> np.ndarray:
    if weight >= 1.0:
        return normal
    out = np.empty_like(normal, dtype=np.float32)
    for r0 in range(0, normal.shape[0], _BAND):
        band = normal[r0:r0 + _BAND] * np.float32(weight)
        band[..., 2] += np.float32(1.0 - weight)
        band /= np.linalg.norm(band, axis=-1, keepdims=True)  # z > 0 for z >= 0 inputs, so never zero
        out[r0:r0 + _BAND] = band
    return out


def default_svbsdf(delit, calibration: Calibration, metadata: dict | None = None):
    """The Svbsdf that ships when no M_BSDF map is trusted: the delit albedo, the flat normal, the calibrated
    constant roughness and specular, T = 0 and O = 1.

    Parameters
    ----------
    delit : usdmat.inference.delight.DelitScan
    calibration : Calibration
    metadata : dict for `Svbsdf.metadata`
    """
    from usdmat.material import METRES_PER_INCH, Svbsdf

    h, w = delit.albedo.shape[:2]
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = 1.0

    def constant(name):
        c = calibration.gate(name).constant
        return np.full((h, w), UNCALIBRATED_CONSTANT if c is None else c, np.float32)

    return Svbsdf(albedo=delit.albedo, normal=normal, roughness=constant("roughness"),
                  specular=constant("specular"), transmittance=np.zeros((h, w), np.float32),
                  opacity=np.ones((h, w), bool), texel_size=METRES_PER_INCH / delit.ppi,
                  metadata=dict(metadata or {}))


def gate_svbsdf(svbsdf, calibration: Calibration):
    """Apply the gates of every map but the albedo (gated before M_BSDF runs, see :func:`blend_albedo`).

    Parameters
    ----------
    svbsdf : usdmat.Svbsdf, as the network estimated it
    calibration : Calibration

    Returns
    -------
    Svbsdf with the gated maps; its metadata is unchanged.
    """
    shape = svbsdf.shape
    changes = {}
    g = calibration.gate("normal")
    if g.weight < 1.0:
        changes["normal"] = _shrink_normal(svbsdf.normal, g.weight)
    for name in ("roughness", "specular"):
        g = calibration.gate(name)
        if g.weight < 1.0:
            c = np.float32(UNCALIBRATED_CONSTANT if g.constant is None else g.constant)
            changes[name] = (c + np.float32(g.weight) * (getattr(svbsdf, name) - c)).astype(np.float32)
    g = calibration.gate("transmittance")
    if g.weight < 1.0:
        changes["transmittance"] = (svbsdf.transmittance * np.float32(g.weight)).astype(np.float32)
    if calibration.gate("opacity").weight < 0.5:
        changes["opacity"] = np.ones(shape, bool)
    return svbsdf.replace(**changes) if changes else svbsdf


def describe_claim(details: dict) -> str | None:
    """"claimed shading 0.156 < 0.33" from a gated DelitScan's ``details`` (:func:`gate_albedo`); None when its
    gate was one weight for every scan."""
    if "claimed_shading" not in details:
        return None
    shading, threshold = details["claimed_shading"], details["strong_threshold"]
    if shading is None:
        return "claimed shading not finite"
    return f"claimed shading {shading:.3f} {'>=' if shading >= threshold else '<'} {threshold:g}"


def map_provenance(calibration: Calibration, *, delighted: bool, albedo: dict | None = None) -> dict:
    """report.json's ``extra.maps``: per map its source, confidence (the shrink weight) and why.

    `delighted` is False for a diffuse (dual-lamp) scan, whose albedo is the scan itself. `albedo` is the
    ``details`` of the gated DelitScan (:func:`gate_albedo`): with a per-scan gate, the weight this scan got.
    """
    out = {}
    for name in MAP_NAMES:
        g = calibration.gate(name)
        weight = float(g.weight)
        reason = g.reason
        if name == "opacity":
            weight = 1.0 if weight >= 0.5 else 0.0
        if name == "albedo" and albedo and "calibrated_weight" in albedo:
            weight = float(albedo["calibrated_weight"])
            claim = describe_claim(albedo)
            if claim:
                reason = f"{claim}: weight {weight:g}; {g.reason}"
        entry = {"source": "estimated" if weight > 0 else "default", "confidence": weight, "reason": reason}
        if name == "albedo" and not delighted:
            # a dual-lamp scan lights the sample from both sides: the scan is the albedo, no network involved
            entry = {"source": "measured", "confidence": 1.0,
                     "reason": "diffuse (dual-lamp) scan used as the albedo: no delighting needed"}
        if name in ("roughness", "specular"):
            entry["constant"] = UNCALIBRATED_CONSTANT if g.constant is None else float(g.constant)
        if calibration.path:
            entry["calibration"] = calibration.path
        out[name] = entry
    return out
