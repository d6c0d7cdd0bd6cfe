"""Training loops: delighting (M_D + M_R + two discriminators, cycle consistency) and SVBSDF (M_BSDF + discriminator).

Both trainers share `Trainer`: seeding, the data bank, checkpoints that resume exactly (models, optimisers,
schedulers, grad scaler, step, and every RNG state including the sampler's), a progress bar with the losses, a
JSON-lines log (``<out>/log.jsonl``), periodic validation on a held-out bank, a wall-clock budget after which the
run stops cleanly, and ONNX export at the end. Mixed precision is used only on CUDA (CPU autocast is slower here).

Run layout::

    OUT/bank.npz  bank_val.npz   the rendered data (reused on resume)
    OUT/checkpoint.pt             latest state (every `checkpoint_every` steps, at the end, and on Ctrl-C)
    OUT/log.jsonl                 one JSON object per logged step / validation
    OUT/delight.onnx | svbsdf.onnx, OUT/summary.json   written when the run finishes or its time budget runs out
"""

from __future__ import annotations

import json
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

from usdmat.errors import ConfigError
from usdmat.train import losses as L
from usdmat.train import shading
from usdmat.train.config import TrainConfig
from usdmat.train.data import Bank, BankSampler, channel_stats, load_or_build_bank
from usdmat.train.export import (
    export_onnx,
    measured_receptive_field,
    model_metadata,
    parity_check,
    stamp_tile_halo,
)
from usdmat.train.networks import (
    PatchDiscriminator,
    ResidualUNet,
    SvbsdfNet,
    conv_flops_per_pixel,
    count_parameters,
)

__all__ = ["DelightTrainer", "SvbsdfTrainer", "Trainer", "make_trainer", "train"]

CHECKPOINT = "checkpoint.pt"


def _std(x: torch.Tensor, stats) -> torch.Tensor:
    mean = torch.tensor(stats[0], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(stats[1], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def _destd(x: torch.Tensor, stats) -> torch.Tensor:
    mean = torch.tensor(stats[0], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(stats[1], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return x * std + mean


def _psnr(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-image PSNR (N,) of [0, 1] images, clipped like the metric module does."""
    mse = ((a.clamp(0, 1) - b.clamp(0, 1)) ** 2).flatten(1).mean(1)
    return 10.0 * torch.log10(1.0 / mse.clamp_min(1e-10))


class Trainer:
    """Shared machinery; subclasses define the models (`build`), one step (`train_step`), `validate`, `export`.

    Parameters
    ----------
    cfg : TrainConfig
    out_dir : run folder (created)
    bank, val_bank : pre-built banks (tests); default: load or build them under `out_dir`
    log : callable for human-readable messages
    """

    task = ""

    def __init__(self, cfg: TrainConfig, out_dir, *, bank: Bank | None = None, val_bank: Bank | None = None,
                 log=print) -> None:
        if cfg.task != self.task:
            raise ConfigError(f"config {cfg.name!r} is for task {cfg.task!r}, not {self.task!r}")
        self.cfg = cfg
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        self.amp = self.device.type == "cuda"
        torch.set_num_threads(cfg.train.threads)
        self._seed_everything(cfg.seed)
        cache = Path(cfg.data.cache) if cfg.data.cache else self.out / "bank.npz"
        self.bank = bank or load_or_build_bank(cache, cfg.data, cfg.task, log=log, progress=self._render_progress)
        if val_bank is None and cfg.data.val_count > 0:
            val_bank = load_or_build_bank(
                cache.with_name(cache.stem + "_val.npz"), cfg.data, cfg.task, log=log,
                count=cfg.data.val_count, seed_offset=cfg.data.val_seed_offset,
                pool_split="val" if cfg.data.pool_split != "none" else "none")
        self.val_bank = val_bank
        self.prepare_data()
        self.sampler = self.make_sampler()
        self.models: dict[str, torch.nn.Module] = {}
        self.optims: dict[str, torch.optim.Optimizer] = {}
        self.scheds: dict[str, torch.optim.lr_scheduler.LRScheduler] = {}
        self.build()
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.step = 0
        self.elapsed = 0.0  # training seconds over all sessions of this run
        self.last: dict[str, float] = {}
        self.last_val: dict[str, float] = {}
        self._val_step = -1

    # ------------------------------------------------------------------ hooks for subclasses
    def prepare_data(self) -> None:
        """Adjust the banks after loading (e.g. compute the delit input); default nothing."""

    def make_sampler(self) -> BankSampler:
        raise NotImplementedError

    def build(self) -> None:
        raise NotImplementedError

    def train_step(self, batch: dict) -> dict[str, float]:
        raise NotImplementedError

    def validate(self) -> dict[str, float]:
        raise NotImplementedError

    def export(self) -> dict:
        raise NotImplementedError

    # ------------------------------------------------------------------ shared
    @staticmethod
    def _seed_everything(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    def _render_progress(self, done: int, total: int) -> None:
        if done == total or done % max(total // 10, 1) == 0:
            self.log(f"data: rendered {done}/{total}")

    def _optimizer(self, params, lr: float) -> torch.optim.Optimizer:
        t = self.cfg.train
        cls = torch.optim.AdamW if t.optimizer == "adamw" else torch.optim.Adam
        return cls(params, lr=lr, betas=tuple(t.betas), weight_decay=t.weight_decay)

    def _scheduler(self, opt) -> torch.optim.lr_scheduler.LRScheduler:
        every = self.cfg.train.lr_halve_every
        return torch.optim.lr_scheduler.StepLR(opt, step_size=max(every, 1), gamma=0.5 if every else 1.0)

    def _backward_step(self, loss: torch.Tensor, name: str, params) -> None:
        opt = self.optims[name]
        opt.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if self.cfg.train.grad_clip > 0:
            self.scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(params, self.cfg.train.grad_clip)
        self.scaler.step(opt)

    def _autocast(self):
        return torch.autocast(device_type=self.device.type, dtype=torch.float16, enabled=self.amp)

    def batch(self) -> dict:
        b = self.sampler.sample(self.cfg.train.batch_size)
        return {k: v.to(self.device) for k, v in b.items()}

    def one_step(self) -> dict[str, float]:
        """Draw a batch, take one optimisation step on every model, advance the schedules; returns the losses."""
        for m in self.models.values():
            m.train()
        losses = self.train_step(self.batch())
        self.scaler.update()
        for s in self.scheds.values():
            s.step()
        self.step += 1
        self.last = losses
        return losses

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "config_digest": self.cfg.digest(),
            "config": self.cfg.to_dict(),
            "step": self.step,
            "elapsed": self.elapsed,
            "models": {k: m.state_dict() for k, m in self.models.items()},
            "optims": {k: o.state_dict() for k, o in self.optims.items()},
            "scheds": {k: s.state_dict() for k, s in self.scheds.items()},
            "scaler": self.scaler.state_dict(),
            "sampler": self.sampler.state(),
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
                    "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []},
            "last_val": self.last_val,
        }

    def save_checkpoint(self, path=None) -> Path:
        """Write the full training state atomically (temp file + rename)."""
        path = Path(path or self.out / CHECKPOINT)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        return path

    def load_checkpoint(self, path=None) -> None:
        """Restore a state saved by `save_checkpoint`; the next step is the one the saved run would have taken."""
        path = Path(path or self.out / CHECKPOINT)
        if not path.is_file():
            raise ConfigError(f"--resume: no checkpoint at {path}")
        state = torch.load(path, map_location=self.device, weights_only=False)
        if state["config_digest"] != self.cfg.digest():
            raise ConfigError(f"{path} was written by another recipe (config digest {state['config_digest']}, this "
                              f"config {self.cfg.digest()}); resume with the same config or use a new --out")
        for k, m in self.models.items():
            m.load_state_dict(state["models"][k])
        for k, o in self.optims.items():
            o.load_state_dict(state["optims"][k])
        for k, s in self.scheds.items():
            s.load_state_dict(state["scheds"][k])
        self.scaler.load_state_dict(state["scaler"])
        self.sampler.set_state(state["sampler"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"].cpu())
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        if rng["cuda"]:
            torch.cuda.set_rng_state_all(rng["cuda"])
        self.step = int(state["step"])
        self.elapsed = float(state["elapsed"])
        self.last_val = dict(state.get("last_val", {}))

    # ------------------------------------------------------------------ run
    def _write_log(self, record: dict) -> None:
        with open(self.out / "log.jsonl", "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record) + "\n")

    def summary(self) -> dict:
        """Sizes and costs of the trained networks (parameters, conv FLOPs per pixel)."""
        return {name: {"parameters": count_parameters(m), "flops_per_pixel": conv_flops_per_pixel(m)}
                for name, m in self.models.items()}

    def run(self, *, max_minutes: float | None = None, progress: bool | None = None) -> dict:
        """Train up to `cfg.train.steps` (or until the time budget), then checkpoint, export and summarise.

        Ctrl-C saves a checkpoint and re-raises KeyboardInterrupt (the CLI exits with 130); `--resume` continues.

        Returns
        -------
        dict, also written to ``<out>/summary.json``: steps, wall seconds, stop reason, last losses, validation,
        exported files and parity, network sizes.
        """
        t = self.cfg.train
        budget = (t.max_minutes if max_minutes is None else max_minutes) * 60.0
        show = sys.stderr.isatty() if progress is None else progress
        start = time.monotonic()
        session_start = self.elapsed
        reason = "steps"
        bar = None
        if show:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            bar = Progress(TextColumn(f"{self.task}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                           TimeRemainingColumn(), TextColumn("{task.fields[losses]}"))
            bar.start()
            task_id = bar.add_task(self.task, total=t.steps, completed=self.step, losses="")
        try:
            while self.step < t.steps:
                if budget and time.monotonic() - start >= budget:
                    reason = "time budget"
                    break
                t0 = time.monotonic()
                losses = self.one_step()
                self.elapsed = session_start + (time.monotonic() - start)
                if t.log_every and (self.step % t.log_every == 0 or self.step == 1):
                    lr = self.optims[next(iter(self.optims))].param_groups[0]["lr"]
                    self._write_log({"step": self.step, "time": round(self.elapsed, 2),
                                     "step_s": round(time.monotonic() - t0, 3), "lr": lr, **losses})
                if bar is not None:
                    text = " ".join(f"{k}={v:.3g}" for k, v in list(losses.items())[:6])
                    bar.update(task_id, completed=self.step, losses=text)
                elif t.log_every and self.step % (10 * t.log_every) == 0:
                    self.log(f"step {self.step}/{t.steps} " + " ".join(f"{k}={v:.4g}" for k, v in losses.items()))
                if t.val_every and self.val_bank is not None and self.step % t.val_every == 0:
                    self._run_validation()
                if t.checkpoint_every and self.step % t.checkpoint_every == 0:
                    self.save_checkpoint()
        except KeyboardInterrupt:
            self.save_checkpoint()
            self.log(f"interrupted at step {self.step}; checkpoint saved in {self.out / CHECKPOINT} (use --resume)")
            raise
        finally:
            if bar is not None:
                bar.stop()
        if self.val_bank is not None and self._val_step != self.step:
            self._run_validation()
        self.save_checkpoint()
        files = self.export()
        summary = {"task": self.task, "config": self.cfg.name, "steps": self.step, "target_steps": t.steps,
                   "stopped_by": reason, "wall_seconds": round(self.elapsed, 1), "seed": self.cfg.seed,
                   "last_losses": self.last, "validation": self.last_val, "exported": files,
                   "networks": self.summary(), "device": self.device.type}
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
        return summary

    def _run_validation(self) -> None:
        for m in self.models.values():
            m.eval()
        with torch.no_grad():
            self.last_val = self.validate()
        self._val_step = self.step
        self._write_log({"step": self.step, "time": round(self.elapsed, 2), "val": self.last_val})
        self.log(f"val @ {self.step}: " + " ".join(f"{k}={v:.4g}" for k, v in self.last_val.items()))

    def trained_record(self) -> dict:
        return {"steps": self.step, "seed": self.cfg.seed, "config": self.cfg.name,
                "wall_seconds": round(self.elapsed, 1)}

    def _export(self, net, kind: str, input_stats, output_stats=None) -> dict:
        path = self.out / f"{kind}.onnx"
        meta = model_metadata(kind, version=self.cfg.model.version, input_stats=input_stats,
                              output_stats=output_stats, ppi_range=self.cfg.data.ppi_range,
                              size_multiple=net.size_multiple, rf=measured_receptive_field(net),
                              trained=self.trained_record())
        net = net.cpu().eval()
        export_onnx(net, kind, path, metadata=meta)
        diff = parity_check(net, kind, path)
        net.to(self.device)
        self.log(f"exported {path} (torch vs onnxruntime max |diff| = {diff:.2e})")
        probes = self._halo_probes(kind)
        halo = stamp_tile_halo(kind, path, probes) if probes else {"halo": None, "tried": {}, "max_abs_diff": 0.0}
        self.log(f"tile halo {halo['halo']} px (max |tiled - untiled| {halo['max_abs_diff']:.1e}; tried "
                 f"{ {k: float(f'{v:.1e}') for k, v in halo['tried'].items()} })")
        return {"path": str(path), "parity_max_abs_diff": diff, "receptive_field": int(meta["usdmat.receptive_field"]),
                "size_multiple": net.size_multiple, "tile_halo": halo}

    def _halo_probes(self, kind: str) -> list:
        """2x2 mosaics of validation inputs (sRGB [0, 1]): probes large enough to put tile seams through."""
        images = self.val_bank.arrays["directional" if kind == "delight" else "diffuse"]
        probes = []
        for i in range(0, min(len(images), 8) - 3, 4):
            t = [images[j].astype(np.float32) / 65535.0 for j in range(i, i + 4)]
            probes.append(np.concatenate([np.concatenate(t[:2], 1), np.concatenate(t[2:], 1)], 0))
        return probes


class DelightTrainer(Trainer):
    """The paper's cycle-consistent residual delighting (section 4.1) plus the do-no-harm term of issue 8.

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

    def build(self) -> None:
        m, t, w = self.cfg.model, self.cfg.train, self.cfg.loss
        kw = {"base": m.base_width, "depth": m.depth, "max_width": m.max_width, "norm": m.norm,
              "attention": m.attention, "residual": m.residual, "identity_init": m.identity_init,
              "gate": m.gate, "channel_multiple": m.channel_multiple, "init_gain": m.init_gain}
        id_d = self._identity("directional", "diffuse") if m.identity_init else ((0.0,) * 3, (0.0,) * 3)
        id_r = self._identity("diffuse", "directional") if m.identity_init else ((0.0,) * 3, (0.0,) * 3)
        self.models["M_D"] = ResidualUNet(**kw, identity_scale=id_d[0], identity_shift=id_d[1]).to(self.device)
        self.models["M_R"] = ResidualUNet(**kw, identity_scale=id_r[0], identity_shift=id_r[1]).to(self.device)
        gen = list(self.models["M_D"].parameters()) + list(self.models["M_R"].parameters())
        self.optims["G"] = self._optimizer(gen, t.lr)
        self.scheds["G"] = self._scheduler(self.optims["G"])
        if w.adv > 0:
            self.models["D_D"] = PatchDiscriminator(3, m.disc_width, init_gain=m.init_gain).to(self.device)
            self.models["D_L"] = PatchDiscriminator(3, m.disc_width, init_gain=m.init_gain).to(self.device)
            disc = list(self.models["D_D"].parameters()) + list(self.models["D_L"].parameters())
            self.optims["D"] = self._optimizer(disc, t.disc_lr)
            self.scheds["D"] = self._scheduler(self.optims["D"])
        self.weights = L.ImageWeights(l1=w.l1, perc=w.perc, freq=w.freq, adv=w.adv, cycle=w.cycle)

    def forward(self, i_l: torch.Tensor, i_d: torch.Tensor, cycle: bool) -> dict[str, torch.Tensor]:
        """All generator outputs in sRGB space: fake_d = M_D(I_l), fake_l = M_R(I_d), and the cycled pair."""
        sl, sd = self.bank.stats["directional"], self.bank.stats["diffuse"]
        md, mr = self.models["M_D"], self.models["M_R"]
        x_l, x_d = _std(i_l, sl), _std(i_d, sd)
        fd = x_l + md(x_l)  # standardised like I_d: directly M_R's input space
        fl = x_d + mr(x_d)
        out = {"fake_d": _destd(fd, sd), "fake_l": _destd(fl, sl)}
        if cycle:
            out["cyc_l"] = _destd(fd + mr(fd), sl)
            out["cyc_d"] = _destd(fl + md(fl), sd)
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
                adv_l = L.lsgan_g_loss(self.models["D_L"](out["fake_l"] * 2 - 1))
            total, log = L.delight_objective(i_l, i_d, out["fake_d"], out["fake_l"], self.weights,
                                             out.get("cyc_l"), out.get("cyc_d"), adv_d, adv_l)
            if w.clean > 0 and bool(clean.any()):
                # Do no harm: on clean samples the delit image should be the input itself.
                harm = (out["fake_d"][clean] - i_l[clean]).abs().mean()
                total = total + w.clean * harm
                log["clean"] = float(harm.detach())
        gen = [p for k in ("M_D", "M_R") for p in self.models[k].parameters()]
        self._backward_step(total, "G", gen)
        if adv:
            with self._autocast():
                d_loss = 0.5 * (
                    L.lsgan_d_loss(self.models["D_D"](i_d * 2 - 1), self.models["D_D"](out["fake_d"].detach() * 2 - 1))
                    + L.lsgan_d_loss(self.models["D_L"](i_l * 2 - 1), self.models["D_L"](out["fake_l"].detach() * 2 - 1)))
            disc = [p for k in ("D_D", "D_L") for p in self.models[k].parameters()]
            self._backward_step(d_loss, "D", disc)
            log["disc"] = float(d_loss.detach())
        log["total"] = float(total.detach())
        return log

    def delight_images(self, i_l: torch.Tensor) -> torch.Tensor:
        """M_D applied to sRGB images (N, 3, H, W) with H, W multiples of 2**depth; returns sRGB."""
        sl, sd = self.bank.stats["directional"], self.bank.stats["diffuse"]
        x = _std(i_l, sl)
        return _destd(x + self.models["M_D"](x), sd)

    def validate(self) -> dict[str, float]:
        a = self.val_bank.arrays
        gains, worse, clean_gain = [], 0, []
        for i in range(0, len(self.val_bank), 4):
            i_l = torch.from_numpy(a["directional"][i:i + 4].astype(np.float32) / 65535.0).permute(0, 3, 1, 2)
            i_d = torch.from_numpy(a["diffuse"][i:i + 4].astype(np.float32) / 65535.0).permute(0, 3, 1, 2)
            i_l, i_d = i_l.to(self.device), i_d.to(self.device)
            gain = _psnr(self.delight_images(i_l), i_d) - _psnr(i_l, i_d)
            gains += gain.tolist()
            worse += int((gain < -0.5).sum())
            clean_gain += gain[torch.from_numpy(a["clean"][i:i + 4]).to(self.device)].tolist()
        out = {"psnr_gain_db": float(np.mean(gains)), "worse_0p5db": float(worse)}
        if clean_gain:
            out["clean_psnr_gain_db"] = float(np.mean(clean_gain))
        return out

    def export(self) -> dict:
        st = self.bank.stats
        return {"delight": self._export(self.models["M_D"], "delight", st["directional"], st["diffuse"])}


class SvbsdfTrainer(Trainer):
    """M_BSDF on I_d (or on the delight model's output), AdamW, 256² crops, with a conditional PatchGAN."""

    task = "svbsdf"

    def prepare_data(self) -> None:
        d = self.cfg.data
        for bank in (self.bank, self.val_bank):
            if bank is None:
                continue
            if d.input == "delight":
                from usdmat.train.evaluate import delight_array

                lit = bank.arrays["directional"]
                delit = np.empty_like(lit)
                for i in range(0, len(lit), 64):  # in chunks: a float copy of the whole bank is gigabytes
                    out = delight_array(lit[i:i + 64].astype(np.float32) / 65535.0, d.delight_model)
                    delit[i:i + 64] = np.round(np.clip(out, 0, 1) * 65535).astype(np.uint16)
                bank.arrays["input"] = delit
                self.log(f"data: delit {len(lit)} samples with {d.delight_model}")
            else:
                bank.arrays["input"] = bank.arrays["diffuse"]
            bank.stats["input"] = channel_stats(bank.arrays["input"])
        # the model is standardised with the training bank's statistics, also for validation
        self.input_stats = self.bank.stats["input"]
        self.pairs = [torch.from_numpy(p).to(self.device)
                      for p in shading.light_view_pairs(self.cfg.loss.render_pairs, seed=self.cfg.seed)]

    def make_sampler(self) -> BankSampler:
        d = self.cfg.data
        return BankSampler(self.bank, self.cfg.train.crop, self.cfg.seed + 1, rescale=d.rescale, flips=d.flips,
                           ppi_range=d.ppi_range, image_keys=("input",), with_maps=True)

    def build(self) -> None:
        m, t, w = self.cfg.model, self.cfg.train, self.cfg.loss
        self.models["M_BSDF"] = SvbsdfNet(
            base=m.base_width, depth=m.depth, max_width=m.max_width, norm=m.norm, attention=m.attention,
            decoder_scale=m.decoder_scale, gate=m.gate, channel_multiple=m.channel_multiple, init_gain=m.init_gain,
        ).to(self.device)
        self.optims["G"] = self._optimizer(self.models["M_BSDF"].parameters(), t.lr)
        self.scheds["G"] = self._scheduler(self.optims["G"])
        if w.adv > 0:
            # conditional: the image and the maps together (3 + normal 3 + R, S, T 3 + opacity 1)
            self.models["D"] = PatchDiscriminator(10, m.disc_width, init_gain=m.init_gain).to(self.device)
            self.optims["D"] = self._optimizer(self.models["D"].parameters(), t.disc_lr)
            self.scheds["D"] = self._scheduler(self.optims["D"])
        self.weights = L.SvbsdfWeights(normal=w.normal, roughness=w.roughness, specular=w.specular,
                                       transmittance=w.transmittance, opacity=w.opacity, render=w.render, adv=w.adv)

    @staticmethod
    def _disc_input(image, normal, r, s, t, o) -> torch.Tensor:
        return torch.cat([image * 2 - 1, normal, r * 2 - 1, s * 2 - 1, t * 2 - 1, o * 2 - 1], dim=1)

    def _targets(self, batch: dict) -> dict:
        tgt = {k: batch[k] for k in ("normal", "roughness", "specular", "transmittance", "opacity", "albedo")}
        tgt["normal_xy"] = shading.xy_from_normal(batch["normal"])
        return tgt

    def _loss(self, batch: dict, adv: bool) -> tuple[torch.Tensor, dict, dict]:
        image = batch["input"]
        pred = self.models["M_BSDF"](_std(image, self.input_stats))
        adv_term = None
        if adv:
            fake = self._disc_input(image, shading.normal_from_xy(pred["normal_xy"]), pred["roughness"],
                                    pred["specular"], pred["transmittance"], torch.sigmoid(pred["opacity_logit"]))
            adv_term = L.lsgan_g_loss(self.models["D"](fake))
        stride = self.cfg.loss.render_stride if self.models["M_BSDF"].training else 1
        total, log = L.svbsdf_loss(pred, self._targets(batch), shading.srgb_to_linear(image), self.weights,
                                   *self.pairs, adv_term, render_stride=stride)
        return total, log, pred

    def train_step(self, batch: dict) -> dict[str, float]:
        adv = self.cfg.loss.adv > 0
        with self._autocast():
            total, log, pred = self._loss(batch, adv)
        self._backward_step(total, "G", list(self.models["M_BSDF"].parameters()))
        if adv:
            b = batch
            with self._autocast():
                real = self._disc_input(b["input"], b["normal"], b["roughness"], b["specular"], b["transmittance"],
                                        b["opacity"])
                fake = self._disc_input(b["input"], shading.normal_from_xy(pred["normal_xy"]), pred["roughness"],
                                        pred["specular"], pred["transmittance"],
                                        torch.sigmoid(pred["opacity_logit"])).detach()
                d_loss = L.lsgan_d_loss(self.models["D"](real), self.models["D"](fake))
            self._backward_step(d_loss, "D", list(self.models["D"].parameters()))
            log["disc"] = float(d_loss.detach())
        log["total"] = float(total.detach())
        return log

    def validate(self) -> dict[str, float]:
        a = self.val_bank.arrays
        sums: dict[str, float] = {}
        n = 0
        for i in range(0, len(self.val_bank), 4):
            sl = slice(i, i + 4)
            rst = a["rst"][sl].astype(np.float32) / 65535.0
            batch = {
                "input": a["input"][sl].astype(np.float32) / 65535.0,
                "albedo": a["albedo"][sl].astype(np.float32) / 65535.0,
                "normal": a["normal"][sl].astype(np.float32),
                "roughness": rst[..., 0:1], "specular": rst[..., 1:2], "transmittance": rst[..., 2:3],
                "opacity": a["opacity"][sl].astype(np.float32)[..., None],
            }
            batch = {k: torch.from_numpy(np.ascontiguousarray(v)).permute(0, 3, 1, 2).to(self.device)
                     for k, v in batch.items()}
            _, log, _ = self._loss(batch, adv=False)
            k = batch["input"].shape[0]
            for key, v in log.items():
                sums[key] = sums.get(key, 0.0) + v * k
            n += k
        return {f"val_{k}": v / n for k, v in sums.items()}

    def export(self) -> dict:
        return {"svbsdf": self._export(self.models["M_BSDF"], "svbsdf", self.input_stats)}


def make_trainer(cfg: TrainConfig, out_dir, **kwargs) -> Trainer:
    """The trainer for `cfg.task`."""
    return (DelightTrainer if cfg.task == "delight" else SvbsdfTrainer)(cfg, out_dir, **kwargs)


def train(cfg: TrainConfig, out_dir, *, resume: bool = False, max_minutes: float | None = None, log=print,
          progress: bool | None = None) -> dict:
    """Build the trainer, optionally resume from ``<out>/checkpoint.pt``, run, export; returns the summary."""
    trainer = make_trainer(cfg, out_dir, log=log)
    if resume:
        trainer.load_checkpoint()
        log(f"resumed at step {trainer.step} ({trainer.elapsed / 60:.1f} min trained so far)")
    elif (Path(out_dir) / CHECKPOINT).exists():
        raise ConfigError(f"{Path(out_dir) / CHECKPOINT} exists: pass --resume to continue it, or choose a new --out")
    return trainer.run(max_minutes=max_minutes, progress=progress)
