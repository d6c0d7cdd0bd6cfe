"""`usdmat train`: train the delighting or SVBSDF network from a TOML recipe and export it as ONNX.

A thin shell over :func:`usdmat.train.loop.train`. PyTorch is imported only when the command runs; without it the
command says how to install the training extra instead of failing with a traceback.
"""

from __future__ import annotations

import sys

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = "Train M_D (delight) or M_BSDF (svbsdf) from a TOML config; writes checkpoints, a log and ONNX into OUT."
EXAMPLE = """\
usdmat train delight --config configs/delight_full.toml --out runs/delight
usdmat train svbsdf --config configs/svbsdf_full.toml --out runs/svbsdf --max-minutes 50
usdmat train delight --config configs/delight_full.toml --out runs/delight --resume
usdmat train delight --config configs/delight_identity.toml --out runs/stage2 --init runs/stage1/checkpoint.pt
"""

_TASKS = ("delight", "svbsdf")  # usdmat.train.config.TASKS, repeated so --help imports nothing heavy


def add_arguments(parser) -> None:
    """Add the arguments of `usdmat train` to an argparse parser."""
    parser.add_argument("task", choices=_TASKS, help="which network to train (must match the config's task)")
    parser.add_argument("--config", required=True, metavar="FILE", help="TOML recipe (see configs/)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="run folder: data bank, checkpoint.pt, log.jsonl, <task>.onnx, summary.json")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt exactly")
    parser.add_argument("--max-minutes", type=float, default=None, metavar="M",
                        help="stop this invocation cleanly after M minutes, then checkpoint and export "
                             "(default: the config's [train] max_minutes; 0 = no limit)")
    parser.add_argument("--steps", type=int, default=None, metavar="N",
                        help="override [train] steps (e.g. to extend a resumed run)")
    parser.add_argument("--threads", type=int, default=None, metavar="N", help="override [train] threads")
    parser.add_argument("--init", default=None, metavar="CHECKPOINT",
                        help="override [train] init: start a new run from the model weights of this checkpoint")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    """Run `usdmat train`; returns the exit code."""
    import os

    from usdmat.errors import ConfigError

    # Passive OpenMP waiting: on a machine shared with other jobs, spinning worker threads make every step several
    # times slower (measured here: 5 s instead of 0.9 s for one U-Net step). Must be set before torch loads.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        import onnx  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"training needs PyTorch and onnx ({exc.name} is missing): "
                          "pip install 'usdmat[train]'") from None
    from usdmat.train.config import load_config
    from usdmat.train.loop import train

    cfg = load_config(args.config)
    if cfg.task != args.task:
        raise ConfigError(f"{args.config} is a {cfg.task!r} recipe; run `usdmat train {cfg.task} ...` "
                          f"or pick a {args.task} config")
    overrides = {k: v for k, v in (("steps", args.steps), ("threads", args.threads), ("init", args.init))
                 if v is not None}
    if args.max_minutes is not None and args.max_minutes < 0:
        raise ConfigError("--max-minutes must be >= 0")
    if overrides:
        cfg = cfg.override(train=overrides)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    summary = train(cfg, args.out, resume=args.resume, max_minutes=args.max_minutes, log=log,
                    progress=False if args.quiet else None)
    files = ", ".join(f"{k}: {v['path']} (parity {v['parity_max_abs_diff']:.1e})"
                      for k, v in summary["exported"].items())
    print(f"{summary['task']}: {summary['steps']} steps in {summary['wall_seconds'] / 60:.1f} min "
          f"(stopped by {summary['stopped_by']}); exported {files}")
    if summary["validation"]:
        print("validation: " + " ".join(f"{k}={v:.4g}" for k, v in summary["validation"].items()))
    return 0
