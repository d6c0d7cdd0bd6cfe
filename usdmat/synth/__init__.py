"""Synthetic flatbed scans: procedural and real-statistics materials rendered by a flatbed-scanner simulator.

numpy and scipy only (Pillow decodes the shipped texture pool and does in-memory JPEG). The training code calls
`render_sample` per item; `usdmat.synth.dataset` writes and reads the same samples on disk.

    >>> from usdmat.synth import render_sample
    >>> s = render_sample(0, 32)
    >>> s.directional.shape, s.material.albedo.shape
    ((32, 32, 3), (32, 32, 3))
"""

from __future__ import annotations

from usdmat.synth.config import (
                                 FAMILIES,
                                 PROCEDURAL_FAMILIES,
                                 FamilyConfig,
                                 LayerConfig,
                                 PoolConfig,
                                 ScannerConfig,
                                 SensorConfig,
                                 SynthConfig,
)
from usdmat.synth.render import SYNTH_VERSION, SynthSample, render_sample

__all__ = [
                                 "FAMILIES",
                                 "PROCEDURAL_FAMILIES",
                                 "SYNTH_VERSION",
                                 "FamilyConfig",
                                 "LayerConfig",
                                 "PoolConfig",
                                 "ScannerConfig",
                                 "SensorConfig",
                                 "SynthConfig",
                                 "SynthSample",
                                 "render_sample",
]
