"""Training of the paper's networks (PyTorch): M_D / M_R delighting, M_BSDF estimation, ONNX export, evaluation.

Imported only by `usdmat train` and `usdmat eval`; `import usdmat` never loads it. This package's ``__init__``
imports nothing so that `usdmat.train.evaluate` (onnxruntime only) and `usdmat.train.config` (stdlib only) stay
usable without torch; the torch modules are:

- `networks`: attention-guided U-Net (M_D, M_R, M_BSDF) and the 4-layer PatchGAN
- `shading`: torch mirror of the eq. (1) BSDF and the elliptical grid mapping
- `losses`: L1, perceptual stand-in, focal frequency, LSGAN, cycle, the delighting objective, the M_BSDF loss
- `data`: the rendered-once data bank and the augmenting sampler
- `trainer`: the shared training loop with exact resume; `delight_trainer`, `svbsdf_trainer`: one per task;
  `loop`: `train`, the entry point that picks one
- `export`: ONNX export with the contract metadata and the parity check

and torch-free: `config` (TOML recipes) and `evaluate` (the paper's tables on ONNX models).
"""

__all__: list[str] = []
