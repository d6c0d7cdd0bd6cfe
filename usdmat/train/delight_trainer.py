"""The delighting trainer: M_D and M_R with two PatchGAN discriminators and cycle consistency."""

from __future__ import annotations

import numpy as np
import torch

from usdmat.metrics.image import psnr
from usdmat.train import losses as L
from usdmat.train.data import BankSampler, from_u16
from usdmat.train.networks import PatchDiscriminator, ResidualUNet
from usdmat.train.trainer import Trainer, destandardise, standardise

__all__ = ["DelightTrainer"]

#: Validation PSNRs are capped here (an MSE floor of 1e-10): a clean sample whose input already equals its target
#: would otherwise have an infinite PSNR and make the mean gain -inf.
PSNR_CAP_DB = 100.0


def _capped_psnr(a: np.ndarray, b: np.ndarray) -> float:
    return min(psnr(a, b), PSNR_CAP_DB)


class DelightTrainer(Trainer):
    """The paper's cycle-consistent residual delighting (section 4.1) plus two do-no-harm terms: `[loss] clean`
    (on clean samples the delit image should be the input itself) and `[loss] identity` (M_D(I_d) = I_d on every
    sample: a diffuse scan needs no delighting).

    Losses are computed on sRGB-encoded [0, 1] images (de-standardised network outputs); the networks see
    standardised images (I_l with the directional-set statistics, I_d with the diffuse-set ones).
    """

    task = "delight"

    def make_sampler(self) -> BankSampler:
        d = self.cfg.data
        return BankSampler(self.bank, self.cfg.train.crop, self.cfg.seed + 1, rescale=d.rescale, flips=d.flips,
                           ppi_range=d.ppi_range, image_keys=("directional", "diffuse"))

    def _identity(self, src: str, dst: str) -> tuple[tuple, tuple]:
        # residual that keeps the image unchanged: destd_dst(x + r) = destd_src(x)  =>  r = x (s_src/s_dst - 1)
        # + (m_src - m_dst)/s_dst, per channel (see networks.ResidualUNet).
        (ms, ss), (md, sd) = self.bank.stats[src], self.bank.stats[dst]
        scale = tuple(a / b - 1.0 for a, b in zip(ss, sd))
        shift = tuple((a - b) / c for a, b, c in zip(ms, md, sd))
        return scale, shift

    def _uses_reverse(self) -> bool:
        """Whether M_R (and the directional discriminator) take part: not in the supervised stage."""
        w = self.cfg.loss
        return w.reverse > 0 or w.cycle > 0

    def build(self) -> None:
        m, t, w = self.cfg.model, self.cfg.train, self.cfg.loss
        kw = {"base": m.base_width, "depth": m.depth, "max_width": m.max_width, "norm": m.norm,
              "attention": m.attention, "residual": m.residual, "identity_init": m.identity_init,
              "gate": m.gate, "channel_multiple": m.channel_multiple, "init_gain": m.init_gain}
        id_d = self._identity("directional", "diffuse") if m.identity_init else ((0.0,) * 3, (0.0,) * 3)
        id_r = self._identity("diffuse", "directional") if m.identity_init else ((0.0,) * 3, (0.0,) * 3)
        self.models["M_D"] = ResidualUNet(**kw, identity_scale=id_d[0], identity_shift=id_d[1]).to(self.device)
        if self._uses_reverse():
            self.models["M_R"] = ResidualUNet(**kw, identity_scale=id_r[0], identity_shift=id_r[1]).to(self.device)
        gen = [p for k in ("M_D", "M_R") if k in self.models for p in self.models[k].parameters()]
        self.optims["G"] = self._optimizer(gen, t.lr)
        self.scheds["G"] = self._scheduler(self.optims["G"])
        if w.adv > 0:
            self.models["D_D"] = PatchDiscriminator(3, m.disc_width, init_gain=m.init_gain).to(self.device)
            disc = list(self.models["D_D"].parameters())
            if self._uses_reverse():
                self.models["D_L"] = PatchDiscriminator(3, m.disc_width, init_gain=m.init_gain).to(self.device)
                disc += list(self.models["D_L"].parameters())
            self.optims["D"] = self._optimizer(disc, t.disc_lr)
            self.scheds["D"] = self._scheduler(self.optims["D"])

    def forward(self, i_l: torch.Tensor, i_d: torch.Tensor, cycle: bool) -> dict[str, torch.Tensor]:
        """All generator outputs in sRGB space: fake_d = M_D(I_l), fake_l = M_R(I_d) (when M_R exists), and the
        cycled pair."""
        sl, sd = self.bank.stats["directional"], self.bank.stats["diffuse"]
        md = self.models["M_D"]
        x_l = standardise(i_l, sl)
        fd = x_l + md(x_l)  # standardised like I_d: directly M_R's input space
        out = {"fake_d": destandardise(fd, sd)}
        if "M_R" not in self.models:
            return out
        mr = self.models["M_R"]
        x_d = standardise(i_d, sd)
        fl = x_d + mr(x_d)
        out["fake_l"] = destandardise(fl, sl)
        if cycle:
            out["cyc_l"] = destandardise(fd + mr(fd), sl)
            out["cyc_d"] = destandardise(fl + md(fl), sd)
        return out

    def train_step(self, batch: dict) -> dict[str, float]:
        i_l, i_d, clean = batch["directional"], batch["diffuse"], batch["clean"]
        w = self.cfg.loss
        adv = w.adv > 0
        with self._autocast():
            out = self.forward(i_l, i_d, cycle=w.cycle > 0)
            adv_d = adv_l = None
            if adv:
                adv_d = L.lsgan_g_loss(self.models["D_D"](out["fake_d"] * 2 - 1))
                if "D_L" in self.models:
                    adv_l = L.lsgan_g_loss(self.models["D_L"](out["fake_l"] * 2 - 1))
            total, log = L.delight_objective(i_l, i_d, out["fake_d"], out.get("fake_l"), self.cfg.loss,
                                             out.get("cyc_l"), out.get("cyc_d"), adv_d, adv_l)
            if w.clean > 0 and bool(clean.any()):
                # Do no harm: on clean samples the delit image should be the input itself.
                harm = (out["fake_d"][clean] - i_l[clean]).abs().mean()
                total = total + w.clean * harm
                log["clean"] = float(harm.detach())
            if w.identity > 0:
                # CycleGAN's identity term: I_d is already diffuse, so M_D must hand it back unchanged.
                kept = self.delight_images(i_d)
                same = (kept - i_d).abs().mean()
                total = total + w.identity * same
                log["identity"] = float(same.detach())
        gen = [p for k in ("M_D", "M_R") if k in self.models for p in self.models[k].parameters()]
        self._backward_step(total, "G", gen)
        if adv:
            with self._autocast():
                d_loss = L.lsgan_d_loss(self.models["D_D"](i_d * 2 - 1),
                                        self.models["D_D"](out["fake_d"].detach() * 2 - 1))
                if "D_L" in self.models:
                    d_loss = 0.5 * (d_loss + L.lsgan_d_loss(self.models["D_L"](i_l * 2 - 1),
                                                            self.models["D_L"](out["fake_l"].detach() * 2 - 1)))
            disc = [p for k in ("D_D", "D_L") if k in self.models for p in self.models[k].parameters()]
            self._backward_step(d_loss, "D", disc)
            log["disc"] = float(d_loss.detach())
        log["total"] = float(total.detach())
        return log

    def delight_images(self, i_l: torch.Tensor) -> torch.Tensor:
        """M_D applied to sRGB images (N, 3, H, W) with H, W multiples of 2**depth; returns sRGB."""
        sl, sd = self.bank.stats["directional"], self.bank.stats["diffuse"]
        x = standardise(i_l, sl)
        return destandardise(x + self.models["M_D"](x), sd)

    def validate(self) -> dict[str, float]:
        a = self.val_bank.arrays
        gains, worse, clean_gain = [], 0, []
        for i in range(0, len(self.val_bank), 4):
            i_l, i_d = from_u16(a["directional"][i:i + 4]), from_u16(a["diffuse"][i:i + 4])
            x = torch.from_numpy(i_l).permute(0, 3, 1, 2).to(self.device)
            delit = self.delight_images(x).detach().permute(0, 2, 3, 1).float().cpu().numpy()
            gain = np.array([_capped_psnr(d, r) - _capped_psnr(l, r) for d, l, r in zip(delit, i_l, i_d)])
            gains += gain.tolist()
            worse += int((gain < -0.5).sum())
            clean_gain += gain[a["clean"][i:i + 4]].tolist()
        out = {"psnr_gain_db": float(np.mean(gains)), "worse_0p5db": float(worse)}
        if clean_gain:
            out["clean_psnr_gain_db"] = float(np.mean(clean_gain))
        return out

    def export(self) -> dict:
        st = self.bank.stats
        return {"delight": self._export(self.models["M_D"], "delight", st["directional"], st["diffuse"])}
