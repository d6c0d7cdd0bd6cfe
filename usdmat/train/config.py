"""Training configuration: frozen dataclasses read from TOML (tomllib), validated into `ConfigError`s.

A config file has top-level `name`, `task` ("delight" | "svbsdf"), `seed`, optional `extends` (a path relative to
the file, whose tables are merged underneath this one, so an ablation row states only what it changes), and the
tables `[train]`, `[data]`, `[model]`, `[loss]`. Every key has a default; unknown keys are errors (a typo must not
silently train the wrong model). This module imports no torch, so configs can be checked anywhere.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from usdmat.errors import ConfigError

__all__ = [
    "TASKS",
    "DataSection",
    "DelightLoss",
    "ModelSection",
    "SvbsdfLoss",
    "TrainConfig",
    "TrainSection",
    "config_from_dict",
    "load_config",
]

TASKS = ("delight", "svbsdf")
#: [train] keys left out of the recipe's digest: they may change between the invocations of one run (`init` is
#: where the first stage's weights were read from, which a resumed run no longer reads)
_RUN_CONTROL = ("steps", "max_minutes", "threads", "checkpoint_every", "log_every", "val_every", "init")
#: keys added after checkpoints were written: left out of the digest while at their default, so that those
#: checkpoints still resume
_ADDED_LATER = {"loss": {"identity": 0.0}}


@dataclass(frozen=True)
class TrainSection:
    """Optimisation and run control. Learning rate halves every `lr_halve_every` steps (0: never)."""

    steps: int = 3000
    batch_size: int = 8
    crop: int = 128
    lr: float = 2e-3
    disc_lr: float = 2e-3
    lr_halve_every: int = 900
    betas: tuple[float, float] = (0.5, 0.999)
    weight_decay: float = 0.0
    optimizer: str = "adam"  # "adam" | "adamw"
    max_minutes: float = 0.0  # 0: no time budget
    checkpoint_every: int = 250
    log_every: int = 10
    val_every: int = 250
    threads: int = 2
    grad_clip: float = 1.0  # 0: off
    #: a checkpoint whose model weights start this run (fresh optimisers, step 0): a later stage of a recipe
    #: grown from an earlier one. "" starts from the initialisation of [model].
    init: str = ""


@dataclass(frozen=True)
class DataSection:
    """Where training data comes from, and the augmentation policy (paper section 4.1 "Data augmentation").

    source: "synth" (render a bank with `usdmat.synth`), "disk" (a dataset folder in the synth layout) or "real"
    (a folder of real captures, see `usdmat.train.data`). `input` (svbsdf only): "diffuse" trains M_BSDF on I_d,
    "delight" on the output of the delight model at `delight_model` run over I_l.
    """

    source: str = "synth"
    path: str = ""
    bank_count: int = 2000
    bank_size: int = 256
    seed_offset: int = 0
    pool_split: str = "train"  # "train" | "val" | "none"
    families: tuple[str, ...] = ()
    clean_fraction: float = 0.0
    val_count: int = 16
    val_seed_offset: int = 900_000
    workers: int = 2
    cache: str = ""  # "" -> <out>/bank.npz
    rescale: bool = True
    ppi_range: tuple[float, float] = (300.0, 1200.0)
    flips: bool = True
    input: str = "diffuse"
    delight_model: str = ""


@dataclass(frozen=True)
class ModelSection:
    """Network sizes (see `usdmat.train.networks`); `size_multiple` of the exported model is 2**depth."""

    base_width: int = 16
    depth: int = 4
    max_width: int = 64
    norm: str = "none"
    attention: bool = True
    residual: bool = True
    identity_init: bool = True
    decoder_scale: float = 0.5
    gate: str = "spatial"          # attention gates: "spatial" (one map, Oktay et al.) or "channel" (a map per channel)
    channel_multiple: int = 1      # decoder / gate widths rounded up to this (16 suits onnxruntime on AVX-512)
    init_gain: float = 1.3867504905630728  # orthogonal init gain; LeakyReLU(0.2)'s keeps activations alive
    disc_width: int = 32
    version: str = "0.1.0"


@dataclass(frozen=True)
class DelightLoss:
    """λ of the paper's L_im and L_full (section 4.1; the defaults are its tuned values), plus `clean`.

    `clean` is the do-no-harm term: it weighs mean |M_D(I_l) − I_l| in image space on the bank's clean samples (little or no shading),
    where the right answer is to change nothing. `identity` is CycleGAN's identity term on every sample: mean
    |M_D(I_d) − I_d|, since a scan that is already diffuse needs no delighting: meant to tell the lamp's shading
    (remove) from shading baked into the albedo (keep), which it does only in part. `reverse` weighs M_R's own
    image loss (the paper: 1).
    """

    l1: float = 1.0
    perc: float = 0.3
    freq: float = 0.2
    adv: float = 0.15
    cycle: float = 0.25
    clean: float = 0.0
    identity: float = 0.0
    #: weight of the reverse direction L_im(I_l, M_R(I_d)); 0 with `cycle` 0 trains M_D alone (the supervised
    #: stage: M_R would only cost time)
    reverse: float = 1.0


@dataclass(frozen=True)
class SvbsdfLoss:
    """Weights of the M_BSDF loss (`usdmat.train.losses.svbsdf_loss`), `render_pairs` light/view pairs."""

    normal: float = 1.0
    roughness: float = 1.0
    specular: float = 1.0
    transmittance: float = 1.0
    opacity: float = 0.5
    render: float = 1.0
    adv: float = 0.05
    render_pairs: int = 16
    render_stride: int = 2  # the render term on every 2nd pixel per axis (random phase): 1/4 of its cost


@dataclass(frozen=True)
class TrainConfig:
    """A whole training recipe. Build with `load_config` (TOML) or `config_from_dict`."""

    name: str
    task: str
    seed: int = 0
    train: TrainSection = field(default_factory=TrainSection)
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    loss: DelightLoss | SvbsdfLoss = field(default_factory=DelightLoss)
    source: str = ""  # file it came from, for provenance

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict (round-trips through `config_from_dict`)."""
        d = dataclasses.asdict(self)
        d.pop("source")
        return d

    def digest(self) -> str:
        """Short hash of the recipe, stored in checkpoints to refuse a mismatched resume.

        Run-control keys (steps, time budget, threads, logging and checkpoint intervals) are left out, so a run
        can be resumed for more steps or with another budget.
        """
        d = self.to_dict()
        for key in _RUN_CONTROL:
            d["train"].pop(key, None)
        for table, keys in _ADDED_LATER.items():
            for key, default in keys.items():
                if d[table].get(key, default) == default:
                    d[table].pop(key, None)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def override(self, **sections: dict) -> TrainConfig:
        """A copy with keys of some tables changed, e.g. ``cfg.override(train={"steps": 10})``; validated again."""
        raw = self.to_dict()
        for table, changes in sections.items():
            if table not in ("train", "data", "model", "loss"):
                raise ConfigError(f"cannot override unknown table [{table}]")
            raw[table] = raw[table] | dict(changes)
        return config_from_dict(raw, source=self.source)


def _coerce(value, hint, where: str):
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    raise ConfigError(f"{where}: unsupported type {hint}")  # pragma: no cover - programming error


def _section(cls, table, where: str):
    if table is None:
        return cls()
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}] must be a table")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(table) - set(hints))
    if unknown:
        raise ConfigError(f"[{where}]: unknown key(s) {unknown}; valid keys are {sorted(hints)}")
    return cls(**{k: _coerce(v, hints[k], f"[{where}] {k}") for k, v in table.items()})


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _revalidate(cfg: TrainConfig) -> TrainConfig:
    t, d, m = cfg.train, cfg.data, cfg.model
    _check(cfg.task in TASKS, f"task must be one of {TASKS}, got {cfg.task!r}")
    _check(t.steps >= 1, f"[train] steps must be >= 1, got {t.steps}")
    _check(t.batch_size >= 1, f"[train] batch_size must be >= 1, got {t.batch_size}")
    _check(t.lr > 0 and t.disc_lr > 0, "[train] lr and disc_lr must be > 0")
    _check(t.optimizer in ("adam", "adamw"), f"[train] optimizer must be 'adam' or 'adamw', got {t.optimizer!r}")
    _check(all(0.0 <= b < 1.0 for b in t.betas), f"[train] betas must lie in [0, 1), got {t.betas}")
    _check(t.max_minutes >= 0, "[train] max_minutes must be >= 0 (0 disables the budget)")
    for key in ("checkpoint_every", "log_every", "val_every", "lr_halve_every"):
        _check(getattr(t, key) >= 0, f"[train] {key} must be >= 0")
    _check(t.threads >= 1, "[train] threads must be >= 1")
    _check(m.depth >= 1 and m.base_width >= 4 and m.max_width >= m.base_width,
           "[model] needs depth >= 1, base_width >= 4 and max_width >= base_width")
    _check(m.norm in ("none", "group"), f"[model] norm must be 'none' or 'group', got {m.norm!r}")
    _check(0 < m.decoder_scale <= 1, "[model] decoder_scale must lie in (0, 1]")
    _check(m.gate in ("spatial", "channel"), f"[model] gate must be 'spatial' or 'channel', got {m.gate!r}")
    _check(1 <= m.channel_multiple <= 64, "[model] channel_multiple must lie in 1-64")
    _check(0 < m.init_gain <= 4, "[model] init_gain must lie in (0, 4]")
    _check(not (m.identity_init and not m.residual),
           "[model] identity_init = true needs residual = true (a direct model has no residual head to zero)")
    multiple = 2**m.depth
    _check(t.crop % multiple == 0, f"[train] crop ({t.crop}) must be a multiple of 2**depth = {multiple}")
    _check(d.source in ("synth", "disk", "real"), f"[data] source must be 'synth', 'disk' or 'real', got {d.source!r}")
    _check(d.source == "synth" or bool(d.path), f"[data] source = {d.source!r} needs [data] path = the folder")
    _check(d.bank_size >= t.crop, f"[data] bank_size ({d.bank_size}) must be >= [train] crop ({t.crop})")
    _check(d.bank_count >= 1 and d.val_count >= 0, "[data] bank_count must be >= 1 and val_count >= 0")
    _check(d.pool_split in ("train", "val", "none"), "[data] pool_split must be 'train', 'val' or 'none'")
    _check(0.0 <= d.clean_fraction < 1.0, "[data] clean_fraction must lie in [0, 1)")
    lo, hi = d.ppi_range
    _check(0 < lo <= hi, f"[data] ppi_range must be [low, high] with 0 < low <= high, got {list(d.ppi_range)}")
    _check(d.workers >= 1, "[data] workers must be >= 1")
    _check(d.input in ("diffuse", "delight"), f"[data] input must be 'diffuse' or 'delight', got {d.input!r}")
    _check(d.input != "delight" or bool(d.delight_model),
           "[data] input = 'delight' needs [data] delight_model = path to a delight.onnx")
    _check(cfg.task == "svbsdf" or d.input == "diffuse", "[data] input applies to task = 'svbsdf' only")
    expected = DelightLoss if cfg.task == "delight" else SvbsdfLoss
    _check(isinstance(cfg.loss, expected), f"[loss] does not match task {cfg.task!r}")
    _check(all(v >= 0 for v in dataclasses.asdict(cfg.loss).values()), "[loss] weights must be >= 0")
    if cfg.task == "delight":
        _check(cfg.loss.l1 + cfg.loss.perc + cfg.loss.freq > 0, "[loss] needs at least one of l1, perc, freq > 0")
        _check(cfg.loss.clean == 0 or d.clean_fraction > 0,
               "[loss] clean > 0 needs [data] clean_fraction > 0 (clean samples to apply it to)")
    else:
        _check(cfg.loss.render_pairs >= 1, "[loss] render_pairs must be >= 1")
        _check(cfg.loss.render_stride >= 1, "[loss] render_stride must be >= 1")
    return cfg


def config_from_dict(raw: dict, source: str = "") -> TrainConfig:
    """Validate a parsed TOML / JSON dict into a `TrainConfig` (raises ConfigError with the offending key)."""
    allowed = {"name", "task", "seed", "extends", "train", "data", "model", "loss"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {unknown}; valid keys are {sorted(allowed)}")
    task = raw.get("task")
    if task not in TASKS:
        raise ConfigError(f"task must be one of {TASKS}, got {task!r}")
    name = raw.get("name", Path(source).stem if source else task)
    cfg = TrainConfig(
        name=_coerce(name, str, "name"),
        task=task,
        seed=_coerce(raw.get("seed", 0), int, "seed"),
        train=_section(TrainSection, raw.get("train"), "train"),
        data=_section(DataSection, raw.get("data"), "data"),
        model=_section(ModelSection, raw.get("model"), "model"),
        loss=_section(DelightLoss if task == "delight" else SvbsdfLoss, raw.get("loss"), "loss"),
        source=source,
    )
    return _revalidate(cfg)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_raw(path: Path, seen: tuple[Path, ...]) -> dict:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: 'extends' loops back on itself ({' -> '.join(p.name for p in seen)})")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must be a path string")
    base = _read_raw(path.parent / parent, seen + (path,))
    base.pop("name", None)  # a child without a name is named after its own file, not its parent
    return _merge(base, raw)


def load_config(path: str | Path) -> TrainConfig:
    """Read and validate a TOML training config (following `extends`).

    Raises
    ------
    ConfigError
        Missing file, bad TOML, unknown keys, wrong types or inconsistent options (the message names the key).
    """
    path = Path(path)
    return config_from_dict(_read_raw(path, ()), source=str(path))
