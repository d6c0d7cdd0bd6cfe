"""Training losses: image terms, the paper's delighting objective (section 4.1) and the M_BSDF loss.

Perceptual term: the paper uses LPIPS (AlexNet). Its weights cannot be had offline here, so `perceptual_loss`
is a documented stand-in without learned features: (1 − multi-scale SSIM) plus an L1 on image gradients. It
rewards the same things LPIPS is used for here (local structure and edges rather than exact values); it is *not*
LPIPS, and the model card says so.

All image losses take (N, C, H, W) tensors in the same space (the trainer passes sRGB-encoded [0, 1] images).
"""

from __future__ import annotations

import dataclasses

import torch
from torch.nn import functional as F

from usdmat.train import shading
from usdmat.train.config import DelightLoss, SvbsdfLoss

__all__ = [
    "angular_loss",
    "bce_dice_loss",
    "delight_objective",
    "dice_loss",
    "focal_frequency_loss",
    "gradient_loss",
    "image_loss",
    "l1_loss",
    "lsgan_d_loss",
    "lsgan_g_loss",
    "ms_ssim",
    "perceptual_loss",
    "render_loss",
    "ssim",
    "svbsdf_loss",
]


def l1_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference."""
    return (pred - target).abs().mean()


def _gaussian_1d(size: int, sigma: float, like: torch.Tensor) -> torch.Tensor:
    coords = torch.arange(size, dtype=like.dtype, device=like.device) - (size - 1) / 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    return g / g.sum()


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    # Separable Gaussian, valid region: two 1-D depthwise passes cost 2k instead of k² per pixel.
    c = x.shape[1]
    x = F.conv2d(x, g.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return F.conv2d(x, g.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def ssim(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0, window: int = 11,
         sigma: float = 1.5, return_cs: bool = False):
    """SSIM (Wang et al. 2004) with a Gaussian window, valid region only, mean over everything.

    With `return_cs`, also returns the contrast-structure term used by multi-scale SSIM.
    """
    c = pred.shape[1]
    g = _gaussian_1d(min(window, pred.shape[-1], pred.shape[-2]), sigma, pred)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    # one blur call over the five moments (x, y, x², y², xy) stacked along channels
    moments = _blur(torch.cat([pred, target, pred * pred, target * target, pred * target], dim=1), g)
    mu_x, mu_y, exx, eyy, exy = moments.split(c, dim=1)
    sxx, syy, sxy = exx - mu_x**2, eyy - mu_y**2, exy - mu_x * mu_y
    cs = (2 * sxy + c2) / (sxx + syy + c2)
    s = ((2 * mu_x * mu_y + c1) / (mu_x**2 + mu_y**2 + c1)) * cs
    return (s.mean(), cs.mean()) if return_cs else s.mean()


def ms_ssim(pred: torch.Tensor, target: torch.Tensor, scales: int = 3, data_range: float = 1.0) -> torch.Tensor:
    """Multi-scale SSIM (Wang et al. 2003) over `scales` dyadic levels with the standard exponents, renormalised.

    Three scales (not five) because training crops are 128²; the contrast-structure terms are clamped at a small
    positive value so the product stays differentiable early in training.
    """
    weights = torch.tensor([0.0448, 0.2856, 0.3001, 0.2363, 0.1333][:scales], dtype=pred.dtype, device=pred.device)
    weights = weights / weights.sum()
    terms = []
    for i in range(scales):
        s, cs = ssim(pred, target, data_range, return_cs=True)
        terms.append((s if i == scales - 1 else cs).clamp_min(1e-4))
        if i < scales - 1:
            pred, target = F.avg_pool2d(pred, 2), F.avg_pool2d(target, 2)
    return torch.prod(torch.stack(terms) ** weights)


def gradient_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 between horizontal and vertical finite differences (edges, fine texture)."""
    dx = lambda t: t[..., :, 1:] - t[..., :, :-1]
    dy = lambda t: t[..., 1:, :] - t[..., :-1, :]
    return 0.5 * (l1_loss(dx(pred), dx(target)) + l1_loss(dy(pred), dy(target)))


def perceptual_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """LPIPS stand-in (see the module docstring): (1 − MS-SSIM) + gradient L1; 0 for identical images."""
    return (1.0 - ms_ssim(pred, target)) + gradient_loss(pred, target)


def focal_frequency_loss(pred: torch.Tensor, target: torch.Tensor, alpha: float = 1.0) -> torch.Tensor:
    """Focal frequency loss (Jiang et al., ICCV 2021), as their reference implementation with default options.

    The squared distance between the orthonormal 2-D spectra is weighted, per frequency, by its own magnitude
    to the power `alpha`, normalised to [0, 1] per image and channel and detached, so the hard frequencies
    dominate. Zero for identical images.
    """
    fp = torch.fft.fft2(pred.float(), norm="ortho")
    ft = torch.fft.fft2(target.float(), norm="ortho")
    dist = (fp.real - ft.real) ** 2 + (fp.imag - ft.imag) ** 2
    with torch.no_grad():
        w = dist.sqrt() ** alpha
        w = w / w.amax(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
        w = torch.nan_to_num(w, nan=0.0).clamp(0.0, 1.0)
    return (w * dist).mean()


def lsgan_d_loss(real_pred: torch.Tensor, fake_pred: torch.Tensor) -> torch.Tensor:
    """Least-squares GAN discriminator loss as CycleGAN: ½[(D(real) − 1)² + D(fake)²]."""
    return 0.5 * (((real_pred - 1.0) ** 2).mean() + (fake_pred**2).mean())


def lsgan_g_loss(fake_pred: torch.Tensor) -> torch.Tensor:
    """Least-squares GAN generator loss: (D(fake) − 1)²."""
    return ((fake_pred - 1.0) ** 2).mean()


def image_loss(pred: torch.Tensor, target: torch.Tensor, w: DelightLoss,
               adv: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """L_im = λ1 L1 + λperc L_perc + λfreq L_freq + λadv L_adv; terms with weight 0 are not computed.

    Returns the total and a dict of the unweighted terms (for the log).
    """
    parts: dict[str, torch.Tensor] = {"l1": l1_loss(pred, target)}
    total = w.l1 * parts["l1"]
    if w.perc > 0:
        parts["perc"] = perceptual_loss(pred, target)
        total = total + w.perc * parts["perc"]
    if w.freq > 0:
        parts["freq"] = focal_frequency_loss(pred, target)
        total = total + w.freq * parts["freq"]
    if w.adv > 0 and adv is not None:
        parts["adv"] = adv
        total = total + w.adv * adv
    return total, {k: float(v.detach()) for k, v in parts.items()}


def delight_objective(
    i_l: torch.Tensor,
    i_d: torch.Tensor,
    fake_d: torch.Tensor,
    fake_l: torch.Tensor | None,
    w: DelightLoss,
    cyc_l: torch.Tensor | None = None,
    cyc_d: torch.Tensor | None = None,
    adv_d: torch.Tensor | None = None,
    adv_l: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The full objective of the paper's section 4.1 for the two generators.

    L_full = L_im(I_d, M_D(I_l)) + L_im(I_l, M_R(I_d)) + λ_cycle [L_im(I_d, M_D(M_R(I_d))) + L_im(I_l, M_R(M_D(I_l)))]

    Parameters
    ----------
    i_l, i_d : (N, 3, H, W) directional and diffuse ground truth, sRGB [0, 1]
    fake_d, fake_l : M_D(I_l) and M_R(I_d) in the same space; fake_l may be None when `w.reverse` is 0
    cyc_d, cyc_l : M_D(M_R(I_d)) and M_R(M_D(I_l)); required when w.cycle > 0
    adv_d, adv_l : LSGAN generator terms of the two discriminators on fake_d / fake_l. The adversarial term is
        applied to the direct outputs only (as CycleGAN), not again to the cycled ones.
    """
    total, log_d = image_loss(fake_d, i_d, w, adv_d)
    log = {f"D_{k}": v for k, v in log_d.items()}
    if w.reverse > 0:
        if fake_l is None:
            raise ValueError("reverse weight > 0 needs M_R's output fake_l")
        total_r, log_r = image_loss(fake_l, i_l, w, adv_l)
        total = total + w.reverse * total_r
        log |= {f"R_{k}": v for k, v in log_r.items()}
    if w.cycle > 0:
        if cyc_l is None or cyc_d is None:
            raise ValueError("cycle weight > 0 needs the cycled images cyc_l and cyc_d")
        no_adv = dataclasses.replace(w, adv=0.0)
        c_d, _ = image_loss(cyc_d, i_d, no_adv)
        c_l, _ = image_loss(cyc_l, i_l, no_adv)
        total = total + w.cycle * (c_d + c_l)
        log["cycle"] = float((c_d + c_l).detach())
    return total, log


# --------------------------------------------------------------------------- M_BSDF


def angular_loss(pred_normal: torch.Tensor, target_normal: torch.Tensor, mask: torch.Tensor | None = None
                 ) -> torch.Tensor:
    """Mean angle (radians) between unit normals (N, 3, H, W); `mask` (N, 1, H, W) weights pixels (holes out).

    The cosine is clamped just inside ±1: acos has an infinite slope at 1, which would blow up the gradient of a
    perfect prediction.
    """
    cos = (pred_normal * target_normal).sum(dim=1, keepdim=True).clamp(-1.0 + 1e-6, 1.0 - 1e-6)
    ang = torch.acos(cos)
    if mask is None:
        return ang.mean()
    return (ang * mask).sum() / mask.sum().clamp_min(1.0)


def dice_loss(logit: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Soft Dice loss 1 − (2|P∩T| + ε) / (|P| + |T| + ε) per image, averaged (P = sigmoid(logit))."""
    p = torch.sigmoid(logit).flatten(1)
    t = target.flatten(1)
    inter = (p * t).sum(1)
    return (1.0 - (2 * inter + eps) / (p.sum(1) + t.sum(1) + eps)).mean()


def bce_dice_loss(logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy on logits plus soft Dice, for the opacity map (holes are a minority class)."""
    return F.binary_cross_entropy_with_logits(logit, target) + dice_loss(logit, target)


def render_loss(pred: dict[str, torch.Tensor], gt: dict[str, torch.Tensor], l: torch.Tensor, v: torch.Tensor,
                stride: int = 1) -> torch.Tensor:
    """Render-aware term: the eq. (1) BRDF of prediction and ground truth under K light/view pairs, plus T·A·O.

    Reflection is compared as mean |log(1 + cosθ_l f̂) − log(1 + cosθ_l f)|, the log taming specular peaks (the
    metric's cube root has an infinite slope at zero, so it is not used for gradients); transmission as
    mean |T̂ÂÔ − TAO|. The two halves are summed with equal weight like L_BSDF.

    Parameters
    ----------
    pred, gt : dicts with "albedo" (N, 3, H, W) linear, "normal" (N, 3, H, W) unit, "roughness", "specular",
        "transmittance", "opacity" (N, 1, H, W) in [0, 1] (predicted opacity soft: sigmoid of the logit)
    l, v : (K, 3) light and view directions
    stride : evaluate on every `stride`-th pixel in each axis, from a random phase (torch's RNG). The term is
        per-pixel, so this is an unbiased estimate at 1/stride² of the cost: rendering K pairs over a 256² batch
        is otherwise the most expensive part of an M_BSDF step on a CPU.
    """
    if stride > 1:
        oy, ox = (int(o) for o in torch.randint(stride, (2,)))
        pred = {k: t[..., oy::stride, ox::stride] for k, t in pred.items()}
        gt = {k: t[..., oy::stride, ox::stride] for k, t in gt.items()}
    cos_l = l[:, 2].clamp_min(0.0).view(1, -1, 1, 1, 1)

    def shade(m: dict[str, torch.Tensor]) -> torch.Tensor:
        f = shading.brdf(m["albedo"], m["normal"], m["roughness"], m["specular"], m["opacity"], l, v)
        return torch.log1p(cos_l * f)

    refl = (shade(pred) - shade(gt)).abs().mean()
    trans = (shading.transmitted_albedo(pred["albedo"], pred["transmittance"], pred["opacity"])
             - shading.transmitted_albedo(gt["albedo"], gt["transmittance"], gt["opacity"])).abs().mean()
    return refl + trans


def svbsdf_loss(pred: dict[str, torch.Tensor], target: dict[str, torch.Tensor], albedo: torch.Tensor,
                w: SvbsdfLoss, l: torch.Tensor, v: torch.Tensor, adv: torch.Tensor | None = None,
                render_stride: int = 1) -> tuple[torch.Tensor, dict[str, float]]:
    """M_BSDF loss: per-map L1 (R, S, T, and the normal's xy), angular error, BCE + Dice on opacity, render, adv.

    Parameters
    ----------
    pred : network outputs (`networks.SVBSDF_OUTPUTS`)
    target : "normal_xy" (N, 2, H, W), "normal" (N, 3, H, W), "roughness", "specular", "transmittance",
        "opacity" (N, 1, H, W) float {0, 1}, "albedo" (N, 3, H, W) linear ground truth
    albedo : (N, 3, H, W) linear albedo the pipeline will use with the predicted maps (the linearised input:
        the paper takes I_d ≈ A), so the render term judges what the asset will actually look like
    render_stride : pixel subsampling of the render term (see `render_loss`)
    """
    mask = target["opacity"]
    normal = shading.normal_from_xy(pred["normal_xy"])
    parts = {
        # R, S, N are undefined in holes (nothing is there), so they are not supervised there.
        "normal": angular_loss(normal, target["normal"], mask) + (
            (pred["normal_xy"] - target["normal_xy"]).abs() * mask).sum() / (2 * mask.sum()).clamp_min(1.0),
        "roughness": ((pred["roughness"] - target["roughness"]).abs() * mask).sum() / mask.sum().clamp_min(1.0),
        "specular": ((pred["specular"] - target["specular"]).abs() * mask).sum() / mask.sum().clamp_min(1.0),
        "transmittance": l1_loss(pred["transmittance"], target["transmittance"]),
        "opacity": bce_dice_loss(pred["opacity_logit"], target["opacity"]),
    }
    if w.render > 0:
        p = {"albedo": albedo, "normal": normal, "roughness": pred["roughness"], "specular": pred["specular"],
             "transmittance": pred["transmittance"], "opacity": torch.sigmoid(pred["opacity_logit"])}
        g = {k: target[k] for k in ("albedo", "normal", "roughness", "specular", "transmittance", "opacity")}
        parts["render"] = render_loss(p, g, l, v, stride=render_stride)
    if w.adv > 0 and adv is not None:
        parts["adv"] = adv
    total = sum(getattr(w, k) * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}
