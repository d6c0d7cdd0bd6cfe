"""Torch mirror of `usdmat.material`: the eq. (1) BSDF and the elliptical grid mapping, differentiable.

The SVBSDF loss renders predicted and ground-truth maps under a fixed set of light/view pairs, so it needs the same
BRDF as the numpy reference; tests check this module against `usdmat.material` to float32 precision. Maps here are
channels-first, (N, C, H, W), as the networks produce them; directions are (K, 3) and broadcast to (N, K, 3, H, W).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from usdmat.material import F0_DIELECTRIC

__all__ = [
    "brdf",
    "disc_to_square",
    "light_view_pairs",
    "normal_from_xy",
    "square_to_disc",
    "srgb_to_linear",
    "transmitted_albedo",
    "xy_from_normal",
]

_EPS = 1e-7


def square_to_disc(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Elliptical grid mapping (Fong 2015), square [-1, 1]² to the unit disc; mirrors `material.square_to_disc`."""
    x = x.clamp(-1.0, 1.0)
    y = y.clamp(-1.0, 1.0)
    u = x * torch.sqrt((1.0 - 0.5 * y * y).clamp_min(0.0))
    v = y * torch.sqrt((1.0 - 0.5 * x * x).clamp_min(0.0))
    return u, v


def disc_to_square(u: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse elliptical grid mapping, disc to square; mirrors `material.disc_to_square` (used for targets only)."""
    r = torch.sqrt(u * u + v * v)
    scale = torch.where(r > 1.0, 1.0 / r.clamp_min(1e-12), torch.ones_like(r))
    u, v = u * scale, v * scale
    s2 = 2.0 * math.sqrt(2.0)
    uu, vv = u * u, v * v
    x = 0.5 * torch.sqrt((2.0 + uu - vv + s2 * u).clamp_min(0.0)) - 0.5 * torch.sqrt((2.0 + uu - vv - s2 * u).clamp_min(0.0))
    y = 0.5 * torch.sqrt((2.0 - uu + vv + s2 * v).clamp_min(0.0)) - 0.5 * torch.sqrt((2.0 - uu + vv - s2 * v).clamp_min(0.0))
    return x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0)


def normal_from_xy(xy: torch.Tensor) -> torch.Tensor:
    """Unit normals (N, 3, H, W) from network outputs (N, 2, H, W) in [-1, 1]²."""
    u, v = square_to_disc(xy[:, 0], xy[:, 1])
    # The small floor keeps the sqrt differentiable on the disc's rim, where z = 0 exactly.
    z = torch.sqrt((1.0 - u * u - v * v).clamp_min(1e-8))
    n = torch.stack([u, v, z], dim=1)
    return n / n.norm(dim=1, keepdim=True).clamp_min(_EPS)


def xy_from_normal(normal: torch.Tensor) -> torch.Tensor:
    """Targets (N, 2, H, W) in [-1, 1]² from unit normals (N, 3, H, W) with z >= 0."""
    n = normal / normal.norm(dim=1, keepdim=True).clamp_min(_EPS)
    x, y = disc_to_square(n[:, 0], n[:, 1])
    return torch.stack([x, y], dim=1)


def srgb_to_linear(encoded: torch.Tensor) -> torch.Tensor:
    """sRGB decoding (IEC 61966-2-1), as `usdmat.color.srgb_to_linear`."""
    x = encoded.clamp_min(0.0)
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def light_view_pairs(count: int, seed: int = 0, min_cos: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A fixed, seeded set of light and view directions on the upper hemisphere for the render loss.

    Directions are cosine-distributed (more of them near the normal, where most energy is) with z >= `min_cos`,
    so grazing pairs that a flatbed never sees do not dominate. This is a training-loss sampling choice; the
    evaluation metric uses the 50 documented pairs of `usdmat.metrics`.

    Returns
    -------
    l, v : (count, 3) float32 unit vectors
    """
    rng = np.random.default_rng(seed)

    def sample() -> np.ndarray:
        u1 = rng.uniform(0.0, 1.0 - min_cos**2, count)
        phi = rng.uniform(0.0, 2.0 * np.pi, count)
        r = np.sqrt(u1)
        return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u1)], axis=1).astype(np.float32)

    return sample(), sample()


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(dim=2)


def brdf(
    albedo: torch.Tensor,
    normal: torch.Tensor,
    roughness: torch.Tensor,
    specular: torch.Tensor,
    opacity: torch.Tensor,
    l: torch.Tensor,
    v: torch.Tensor,
) -> torch.Tensor:
    """Reflection of eq. (1), O · (A/π + S · F D G / (4 (n·l)(n·v))), for K light/view pairs.

    Parameters
    ----------
    albedo : (N, 3, H, W) linear RGB
    normal : (N, 3, H, W) unit tangent-space normals
    roughness, specular, opacity : (N, 1, H, W) in [0, 1] (opacity may be soft during training)
    l, v : (K, 3) unit directions toward light and viewer

    Returns
    -------
    (N, K, 3, H, W) 1/sr; zero where l or v is below the shading hemisphere.
    """
    l = l / l.norm(dim=-1, keepdim=True)
    v = v / v.norm(dim=-1, keepdim=True)
    h = l + v
    h = h / h.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    n = normal[:, None]  # (N, 1, 3, H, W)
    shape = (1, l.shape[0], 3, 1, 1)
    lk, vk, hk = l.reshape(shape), v.reshape(shape), h.reshape(shape)
    n_l, n_v, n_h = _dot(n, lk), _dot(n, vk), _dot(n, hk)  # (N, K, H, W)
    v_h = (v * h).sum(dim=-1).reshape(1, -1, 1, 1)
    alpha = (roughness**2).clamp_min(1e-3)  # (N, 1, H, W), broadcasts over K
    a2 = alpha * alpha
    c_h = n_h.clamp(0.0, 1.0)
    denom = c_h * c_h * (a2 - 1.0) + 1.0
    d = a2 / (math.pi * denom * denom)

    def g1(c: torch.Tensor) -> torch.Tensor:
        c = c.clamp(0.0, 1.0)
        return 2.0 * c / (c + torch.sqrt(a2 + (1.0 - a2) * c * c)).clamp_min(_EPS)

    g = g1(n_l) * g1(n_v)
    f = F0_DIELECTRIC + (1.0 - F0_DIELECTRIC) * (1.0 - v_h.clamp(0.0, 1.0)) ** 5
    visible = ((n_l > 0) & (n_v > 0)).to(albedo.dtype)
    spec = specular * f * d * g / (4.0 * n_l * n_v).clamp_min(_EPS) * visible
    diffuse = albedo[:, None] / math.pi * visible[:, :, None]
    return opacity[:, None] * (diffuse + spec[:, :, None])


def transmitted_albedo(albedo: torch.Tensor, transmittance: torch.Tensor, opacity: torch.Tensor) -> torch.Tensor:
    """T·A·O (N, 3, H, W), the transmission term of the paper's metrics."""
    return transmittance * opacity * albedo
