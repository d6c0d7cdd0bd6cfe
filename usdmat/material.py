"""The material model of the paper's eq. (1): maps, their contract, and the BSDF that shades them.

`Svbsdf` is the in-memory contract between estimation and export (docs/ARCHITECTURE.md, Map conventions). The
BSDF is a Lambertian diffuse lobe plus a grey dielectric GGX lobe (F0 = 0.04, Schlick Fresnel, separable Smith
G) weighted by the specular map S, a thin-sheet diffuse transmission T·A/π, and binary opacity O that removes
both. Everything is vectorised: maps are (H, W[, 3]) and directions broadcast against them, so K light/view
pairs are evaluated as (K, 1, 1, 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from usdmat.errors import InputError

__all__ = [
    "F0_DIELECTRIC",
    "IOR",
    "METRES_PER_INCH",
    "Svbsdf",
    "brdf",
    "btdf",
    "disc_to_square",
    "ggx_alpha",
    "ggx_distribution",
    "normal_from_xy",
    "normalize",
    "schlick_fresnel",
    "smith_g1",
    "square_to_disc",
    "transmitted_albedo",
    "xy_from_normal",
]

F0_DIELECTRIC = 0.04  # IOR 1.5: ((1.5 - 1) / (1.5 + 1))^2
IOR = 1.5
METRES_PER_INCH = 0.0254
_EPS = 1e-7


def _check(name: str, arr: np.ndarray, shape: tuple, lo: float | None, hi: float | None) -> None:
    if arr.shape != shape:
        raise InputError(f"Svbsdf.{name}: expected shape {shape}, got {arr.shape}")
    if arr.dtype == np.bool_:
        return
    if not np.all(np.isfinite(arr)):
        raise InputError(f"Svbsdf.{name}: contains NaN or Inf")
    if lo is not None and hi is not None and arr.size:
        amin, amax = float(arr.min()), float(arr.max())
        if amin < lo - 1e-4 or amax > hi + 1e-4:
            raise InputError(f"Svbsdf.{name}: values must lie in [{lo}, {hi}], got [{amin:.4g}, {amax:.4g}]")


@dataclass(frozen=True, eq=False)
class Svbsdf:
    """A spatially varying BSDF in the paper's parameterisation (docs/ARCHITECTURE.md, Map conventions).

    Parameters
    ----------
    albedo : (H, W, 3) float32, linear sRGB primaries, [0, 1]
        Diffuse reflectance, also the colour of transmitted light.
    normal : (H, W, 3) float32, unit vectors
        Tangent space, +X image right, +Y image up (OpenGL), +Z toward the sensor.
    roughness : (H, W) float32, [0, 1]
        Perceptual roughness; GGX alpha = roughness ** 2.
    specular : (H, W) float32, [0, 1]
        Weight of the grey dielectric GGX lobe (F0 = 0.04).
    transmittance : (H, W) float32, [0, 1]
        Thin-sheet diffuse transmission, coloured by the albedo.
    opacity : (H, W) bool
        False marks a hole: no reflection, no transmission.
    texel_size : float
        Metres per pixel (0.0254 / ppi).
    metadata : dict
        Free-form provenance (source file, device, model versions); not validated.
    height : (H, W) float32 or None
        Measured relief in metres, the convention of `usdmat.measure.height`: 0 at the glass (where the sample
        touches it, the points nearest the sensor), negative above it (recessed, seen from the scanned face). Set
        only when the scans measured it (turned sets); the exporters then write a displacement texture. None: no
        relief is known, none is exported.
    """

    albedo: np.ndarray
    normal: np.ndarray
    roughness: np.ndarray
    specular: np.ndarray
    transmittance: np.ndarray
    opacity: np.ndarray
    texel_size: float
    metadata: dict = field(default_factory=dict)
    height: np.ndarray | None = None

    def __post_init__(self) -> None:
        albedo = np.asarray(self.albedo)
        if albedo.ndim != 3 or albedo.shape[2] != 3:
            raise InputError(f"Svbsdf.albedo: expected shape (H, W, 3), got {albedo.shape}")
        h, w = albedo.shape[:2]
        if h < 1 or w < 1:
            raise InputError(f"Svbsdf: empty maps ({h}x{w})")
        arrays = {
            "albedo": (np.asarray(self.albedo, dtype=np.float32), (h, w, 3), 0.0, 1.0),
            "normal": (np.asarray(self.normal, dtype=np.float32), (h, w, 3), -1.0, 1.0),
            "roughness": (np.asarray(self.roughness, dtype=np.float32), (h, w), 0.0, 1.0),
            "specular": (np.asarray(self.specular, dtype=np.float32), (h, w), 0.0, 1.0),
            "transmittance": (np.asarray(self.transmittance, dtype=np.float32), (h, w), 0.0, 1.0),
            "opacity": (np.asarray(self.opacity).astype(bool, copy=False), (h, w), None, None),
        }
        if self.height is not None:
            arrays["height"] = (np.asarray(self.height, dtype=np.float32), (h, w), None, None)
        for name, (arr, shape, lo, hi) in arrays.items():
            _check(name, arr, shape, lo, hi)
            if lo is not None and arr.size and (float(arr.min()) < lo or float(arr.max()) > hi):
                arr = np.clip(arr, lo, hi)  # within the tolerance of _check, but outside: clip (a copy)
            else:
                # Already float32 (bool) and in range: no copy (a 22 MP material is 0.8 GB of maps). The Svbsdf keeps
                # a read-only view; the caller's array keeps its own flags, so pass copies of arrays you will
                # keep modifying.
                arr = arr.view()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        band = 256  # rows per band: the checks below need no full-size temporaries
        for r0 in range(0, h, band):
            normal = self.normal[r0:r0 + band]
            # |n| plane by plane: np.linalg.norm over a length-3 last axis is several times slower
            lengths = normal[..., 0] * normal[..., 0]
            lengths += normal[..., 1] * normal[..., 1]
            lengths += normal[..., 2] * normal[..., 2]
            np.sqrt(lengths, out=lengths)
            if np.abs(lengths - 1.0).max(initial=0.0) > 1e-3:
                raise InputError("Svbsdf.normal: vectors must have unit length (renormalise before building an "
                                 "Svbsdf)")
        for r0 in range(0, h, band):
            if np.any(self.normal[r0:r0 + band, :, 2] < -1e-6):
                raise InputError("Svbsdf.normal: tangent-space normals must point out of the surface (z >= 0)")
        ts = float(self.texel_size)
        if not np.isfinite(ts) or ts <= 0:
            raise InputError(f"Svbsdf.texel_size must be a positive number of metres per pixel, got {self.texel_size}")
        object.__setattr__(self, "texel_size", ts)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return self.albedo.shape[:2]

    @property
    def ppi(self) -> float:
        """Pixels per inch implied by the texel size."""
        return METRES_PER_INCH / self.texel_size

    @property
    def physical_size(self) -> tuple[float, float]:
        """(width, height) in metres."""
        h, w = self.shape
        return w * self.texel_size, h * self.texel_size

    @classmethod
    def from_maps(
        cls,
        albedo: np.ndarray,
        *,
        ppi: float,
        normal: np.ndarray | None = None,
        roughness: np.ndarray | float = 0.8,
        specular: np.ndarray | float = 0.0,
        transmittance: np.ndarray | float = 0.0,
        opacity: np.ndarray | bool = True,
        metadata: dict | None = None,
        height: np.ndarray | None = None,
    ) -> Svbsdf:
        """Build an Svbsdf filling missing maps with documented defaults.

        Defaults: flat normal (0, 0, 1), roughness 0.8, specular 0, transmittance 0, fully opaque, no height.
        """
        albedo = np.asarray(albedo, dtype=np.float32)
        if albedo.ndim != 3 or albedo.shape[2] != 3:
            raise InputError(f"albedo: expected shape (H, W, 3), got {albedo.shape}")
        if not np.isfinite(ppi) or ppi <= 0:
            raise InputError(f"ppi must be positive, got {ppi}")
        h, w = albedo.shape[:2]

        def plane(value, dtype=np.float32):
            arr = np.asarray(value)
            return np.full((h, w), arr, dtype=dtype) if arr.ndim == 0 else arr.astype(dtype)

        if normal is None:
            normal = np.zeros((h, w, 3), np.float32)
            normal[..., 2] = 1.0
        return cls(
            albedo=albedo,
            normal=np.asarray(normal, dtype=np.float32),
            roughness=plane(roughness),
            specular=plane(specular),
            transmittance=plane(transmittance),
            opacity=plane(opacity, bool),
            texel_size=METRES_PER_INCH / float(ppi),
            metadata=dict(metadata or {}),
            height=height,
        )

    def replace(self, **changes) -> Svbsdf:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


# --------------------------------------------------------------------------- GGX helpers


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    v = np.asarray(v, dtype=np.float32)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return (v / np.maximum(n, _EPS)).astype(np.float32)


def ggx_alpha(roughness: np.ndarray) -> np.ndarray:
    """GGX alpha from perceptual roughness (alpha = R^2), floored so a mirror stays finite."""
    return np.maximum(np.asarray(roughness, dtype=np.float32) ** 2, 1e-3)


def ggx_distribution(n_dot_h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """GGX / Trowbridge-Reitz normal distribution D(h), normalised so that ∫ D (n·h) dω = 1."""
    a2 = alpha * alpha
    c = np.clip(n_dot_h, 0.0, 1.0)
    denom = c * c * (a2 - 1.0) + 1.0
    return a2 / (np.pi * denom * denom)


def smith_g1(n_dot_x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Smith masking for GGX, one direction: 2 (n·x) / ((n·x) + sqrt(a² + (1 - a²)(n·x)²))."""
    c = np.clip(n_dot_x, 0.0, 1.0)
    a2 = alpha * alpha
    return 2.0 * c / np.maximum(c + np.sqrt(a2 + (1.0 - a2) * c * c), _EPS)


def schlick_fresnel(v_dot_h: np.ndarray, f0: float = F0_DIELECTRIC) -> np.ndarray:
    """Schlick's approximation F = F0 + (1 - F0)(1 - v·h)^5."""
    c = np.clip(v_dot_h, 0.0, 1.0)
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def _expand(scalar_map: np.ndarray) -> np.ndarray:
    return np.asarray(scalar_map, dtype=np.float32)[..., None]


def specular_lobe(normal, roughness, specular, l, v) -> np.ndarray:
    """S · F(v·h) D(h) G(l, v) / (4 (n·l)(n·v)), broadcast over pixels and directions; (...,) float32.

    Zero where l or v lies below the shading normal's hemisphere.
    """
    n = np.asarray(normal, dtype=np.float32)
    l = normalize(l)
    v = normalize(v)
    h = normalize(l + v)
    n_l = np.sum(n * l, axis=-1)
    n_v = np.sum(n * v, axis=-1)
    n_h = np.sum(n * h, axis=-1)
    v_h = np.sum(v * h, axis=-1)
    alpha = ggx_alpha(roughness)
    d = ggx_distribution(n_h, alpha)
    g = smith_g1(n_l, alpha) * smith_g1(n_v, alpha)
    f = schlick_fresnel(v_h)
    visible = (n_l > 0) & (n_v > 0)
    spec = np.asarray(specular, np.float32) * f * d * g / np.maximum(4.0 * n_l * n_v, _EPS)
    return np.where(visible, spec, 0.0).astype(np.float32)


def brdf(albedo, normal, roughness, specular, opacity, l, v) -> np.ndarray:
    """Reflection of eq. (1): O · (A/π + S · F D G / (4 (n·l)(n·v))).

    Parameters
    ----------
    albedo : (..., 3) linear RGB
    normal : (..., 3) unit tangent-space normals
    roughness, specular : (...) in [0, 1]
    opacity : (...) bool or {0, 1}
    l, v : (..., 3) directions toward light and viewer (tangent space), broadcast against the maps,
        e.g. (K, 1, 1, 3) for K pairs over (H, W) maps.

    Returns
    -------
    (..., 3) float32, 1/sr. Zero where l or v is below the shading hemisphere, and in holes.
    """
    n = np.asarray(normal, dtype=np.float32)
    l_u, v_u = normalize(l), normalize(v)
    n_l = np.sum(n * l_u, axis=-1)
    n_v = np.sum(n * v_u, axis=-1)
    visible = ((n_l > 0) & (n_v > 0)).astype(np.float32)
    spec = specular_lobe(n, roughness, specular, l_u, v_u)
    o = np.asarray(opacity, dtype=np.float32)
    diffuse = np.asarray(albedo, dtype=np.float32) / np.float32(np.pi)
    return (_expand(o * visible) * diffuse + _expand(o * spec)).astype(np.float32)


def btdf(albedo, transmittance, opacity) -> np.ndarray:
    """Thin-sheet diffuse transmission for light from the back hemisphere: O · T · A / π; (..., 3) float32."""
    t = _expand(np.asarray(transmittance, np.float32) * np.asarray(opacity, np.float32))
    return (t * np.asarray(albedo, np.float32) / np.float32(np.pi)).astype(np.float32)


def transmitted_albedo(albedo, transmittance, opacity) -> np.ndarray:
    """The product T·A·O the paper's metrics use (section 6); (..., 3) float32."""
    t = _expand(np.asarray(transmittance, np.float32) * np.asarray(opacity, np.float32))
    return (t * np.asarray(albedo, np.float32)).astype(np.float32)


# --------------------------------------------------------------------------- normal parameterisation


def square_to_disc(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elliptical grid mapping (Fong 2015) from the square [-1, 1]² to the unit disc."""
    x = np.clip(np.asarray(x, np.float32), -1.0, 1.0)
    y = np.clip(np.asarray(y, np.float32), -1.0, 1.0)
    u = x * np.sqrt(np.maximum(1.0 - 0.5 * y * y, 0.0))
    v = y * np.sqrt(np.maximum(1.0 - 0.5 * x * x, 0.0))
    return u.astype(np.float32), v.astype(np.float32)


def disc_to_square(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse elliptical grid mapping, unit disc to [-1, 1]² (points outside the disc are pulled onto it)."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    r = np.sqrt(u * u + v * v)
    scale = np.where(r > 1.0, 1.0 / np.maximum(r, 1e-12), 1.0)
    u, v = u * scale, v * scale
    s2 = 2.0 * np.sqrt(2.0)
    uu, vv = u * u, v * v
    x = 0.5 * np.sqrt(np.maximum(2.0 + uu - vv + s2 * u, 0.0)) - 0.5 * np.sqrt(np.maximum(2.0 + uu - vv - s2 * u, 0.0))
    y = 0.5 * np.sqrt(np.maximum(2.0 - uu + vv + s2 * v, 0.0)) - 0.5 * np.sqrt(np.maximum(2.0 - uu + vv - s2 * v, 0.0))
    return np.clip(x, -1, 1).astype(np.float32), np.clip(y, -1, 1).astype(np.float32)


def normal_from_xy(xy: np.ndarray) -> np.ndarray:
    """Unit normals from network outputs in [-1, 1]² (channels last, (..., 2)) through the elliptical grid mapping."""
    xy = np.asarray(xy, np.float32)
    u, v = square_to_disc(xy[..., 0], xy[..., 1])
    z = np.sqrt(np.maximum(1.0 - u * u - v * v, 0.0))
    return normalize(np.stack([u, v, z], axis=-1))


def xy_from_normal(normal: np.ndarray) -> np.ndarray:
    """Network targets in [-1, 1]² (..., 2) from unit normals with z >= 0; inverse of :func:`normal_from_xy`."""
    n = normalize(normal)
    x, y = disc_to_square(n[..., 0], n[..., 1])
    return np.stack([x, y], axis=-1)
