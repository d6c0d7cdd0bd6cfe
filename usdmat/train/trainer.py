"""The trainer base: what the delighting and SVBSDF trainers share.

`Trainer` owns seeding, the data bank, checkpoints that resume exactly (models, optimisers,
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
import pickle
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

from usdmat.errors import ConfigError
from usdmat.train.config import TrainConfig
from usdmat.train.data import Bank, BankSampler, from_u16, load_or_build_bank
from usdmat.train.export import (
    export_onnx,
    measured_receptive_field,
    model_metadata,
    parity_check,
    stamp_tile_halo,
)
from usdmat.train.networks import conv_flops_per_pixel, count_parameters

__all__ = ["CHECKPOINT", "Trainer", "destandardise", "standardise"]

CHECKPOINT = "checkpoint.pt"


def standardise(x: torch.Tensor, stats) -> torch.Tensor:
    """(x - mean) / std per channel of (N, C, H, W) images; `stats` = (mean[C], std[C]) of a bank's channels."""
    mean = torch.tensor(stats[0], dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    std = torch.tensor(stats[1], dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    return (x - mean) / std


def destandardise(x: torch.Tensor, stats) -> torch.Tensor:
    """The inverse of `standardise`."""
    mean = torch.tensor(stats[0], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(stats[1], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return x * std + mean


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

    def init_from(self, path) -> None:
        """Start from the model weights of another run's checkpoint (`[train] init`): the next stage of a recipe.

        Only the models are taken, and every model this run builds must be in the checkpoint with the same shapes;
        optimisers, schedules, step and data order start fresh. Only a new run calls it (`usdmat.train.loop.train`):
        a resumed one restores its own checkpoint instead.
        """
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"[train] init: no checkpoint at {path}")
        try:
            state = torch.load(path, map_location=self.device, weights_only=False)
            saved = state["models"]
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, KeyError, TypeError) as exc:
            # a truncated or foreign file: say which, not a pickle traceback
            raise ConfigError(f"[train] init: {path} is not a training checkpoint ({exc})") from None
        missing = [k for k in self.models if k not in saved]
        if missing:
            raise ConfigError(f"[train] init: {path} has no weights for {', '.join(missing)}")
        for k, m in self.models.items():
            try:
                m.load_state_dict(saved[k])
            except RuntimeError as exc:
                raise ConfigError(f"[train] init: {path}: {k} does not fit this [model] ({exc})") from None
        self.log(f"started from the weights of {path} (step {state.get('step', '?')})")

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
        a = self.val_bank.arrays
        if kind == "delight":
            images = a["directional"]
        else:  # M_BSDF's six channels: its input image beside the directional scan
            images = np.concatenate([a["input" if "input" in a else "diffuse"], a["directional"]], axis=-1)
        probes = []
        for i in range(0, min(len(images), 8) - 3, 4):
            t = [from_u16(images[j]) for j in range(i, i + 4)]
            probes.append(np.concatenate([np.concatenate(t[:2], 1), np.concatenate(t[2:], 1)], 0))
        return probes
