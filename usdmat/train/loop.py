"""Training entry point: the trainer for a recipe's task (`usdmat.train.delight_trainer`,
`usdmat.train.svbsdf_trainer`, both on `usdmat.train.trainer.Trainer`), with resume."""

from __future__ import annotations

from pathlib import Path

from usdmat.errors import ConfigError
from usdmat.train.config import TrainConfig
from usdmat.train.delight_trainer import DelightTrainer
from usdmat.train.svbsdf_trainer import SvbsdfTrainer
from usdmat.train.trainer import CHECKPOINT, Trainer

__all__ = ["make_trainer", "train"]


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
    elif cfg.train.init:  # a new run of a recipe's later stage (a resumed one has its own weights)
        trainer.init_from(cfg.train.init)
    return trainer.run(max_minutes=max_minutes, progress=progress)
