"""The working representation of a procedural material before it becomes an `Svbsdf`, and colour helpers.

A `Layer` holds every ground-truth map plus a height field; families build one, layers (prints, wrinkles, fly-away
fibres, mixing) edit it, and `usdmat.synth.materials` turns it into an `Svbsdf` with normals taken from the height.
Height is the displacement toward the sensor, in metres; albedo never contains baked shading (the scanner renders
shading from the height).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdmat.color import srgb_to_linear
from usdmat.synth.config import SynthConfig
from usdmat.synth.noise import pixel_grid

__all__ = ["Context", "Layer", "blend_layers", "hsv_colour", "rotation_angle", "textile_colour"]


@dataclass
class Layer:
    """Ground-truth maps of one material under construction (mutable, internal).

    Attributes
    ----------
    height : (H, W) float32, metres, displacement toward the sensor (larger = nearer the glass)
    albedo : (H, W, 3) float32, linear
    roughness, specular, transmittance : (H, W) float32, [0, 1]
    opacity : (H, W) bool, False = hole
    thickness : float, metres (sheet thickness: where the lid rests)
    """

    height: np.ndarray
    albedo: np.ndarray
    roughness: np.ndarray
    specular: np.ndarray
    transmittance: np.ndarray
    opacity: np.ndarray
    thickness: float

    @classmethod
    def flat(cls, shape: tuple[int, int], albedo, *, roughness=0.8, specular=0.0, transmittance=0.0,
             thickness=0.5e-3) -> Layer:
        """A flat, uniform layer (tests and the clean set)."""
        h, w = shape
        return cls(
            height=np.zeros(shape, np.float32),
            albedo=np.broadcast_to(np.asarray(albedo, np.float32), (h, w, 3)).copy(),
            roughness=np.full(shape, roughness, np.float32),
            specular=np.full(shape, specular, np.float32),
            transmittance=np.full(shape, transmittance, np.float32),
            opacity=np.ones(shape, bool),
            thickness=float(thickness),
        )


@dataclass
class Context:
    """What every family needs to know: output size, texel size, the recipe, the real pool.

    Attributes
    ----------
    shape : (H, W)
    texel : float, metres per pixel
    config : SynthConfig
    pool : usdmat.synth.pool.TexturePool or None
    x, y : (1, W), (H, 1) float32, pixel-centre coordinates in metres (y grows with the row index)
    """

    shape: tuple
    texel: float
    config: SynthConfig
    pool: object = None
    x: np.ndarray = field(init=False)
    y: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.x, self.y = pixel_grid(self.shape, self.texel)

    def px(self, metres: float) -> float:
        """Metres to pixels."""
        return metres / self.texel


def hsv_colour(h: float, s: float, v: float) -> np.ndarray:
    """Linear RGB (3,) float32 from hue [0, 1), saturation and value of the *sRGB-encoded* colour."""
    i = int(h * 6.0) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return srgb_to_linear(np.asarray(rgb, np.float32))


def textile_colour(rng: np.random.Generator, *, value=(0.15, 0.95), saturation=(0.0, 0.85)) -> np.ndarray:
    """A plausible dyed-material colour, linear (3,): a third are near-neutral, the rest any hue."""
    s = rng.uniform(0.0, 0.12) if rng.random() < 0.33 else rng.uniform(*saturation)
    return hsv_colour(float(rng.random()), float(s), float(rng.uniform(*value)))


def rotation_angle(rng: np.random.Generator, config: SynthConfig) -> float:
    """Orientation of a structure (radians): axis-aligned ± jitter, or uniform."""
    lc = config.layers
    if rng.random() < lc.axis_aligned_probability:
        base = rng.integers(0, 4) * (np.pi / 2)
        return float(base + np.deg2rad(rng.uniform(-lc.rotation_jitter_deg, lc.rotation_jitter_deg)))
    return float(rng.uniform(0.0, 2 * np.pi))


def blend_layers(a: Layer, b: Layer, mask: np.ndarray) -> Layer:
    """``b`` where ``mask`` (H, W) bool, else ``a``; heights are kept (each part keeps its own relief)."""
    return Layer(
        height=np.where(mask, b.height, a.height).astype(np.float32, copy=False),
        albedo=np.stack([np.where(mask, b.albedo[..., c], a.albedo[..., c]) for c in range(3)], axis=-1
                        ).astype(np.float32, copy=False),
        roughness=np.where(mask, b.roughness, a.roughness).astype(np.float32, copy=False),
        specular=np.where(mask, b.specular, a.specular).astype(np.float32, copy=False),
        transmittance=np.where(mask, b.transmittance, a.transmittance).astype(np.float32, copy=False),
        opacity=np.where(mask, b.opacity, a.opacity),
        thickness=max(a.thickness, b.thickness),
    )
