"""Model registry: find `delight.onnx` / `svbsdf.onnx`, read their metadata and check them against the contract.

The contract lives in docs/contracts.md (docs/ARCHITECTURE.md, ONNX contracts): the `usdmat.*` keys of
`metadata_props`, one input `image` (N, C, H, W) float32 with dynamic H and W (C = 3 for delight; 6 for svbsdf:
the delit image and the directional scan), and named outputs with fixed channel counts. Everything the inference code needs (standardisation, PPI range, size multiple, receptive
field) is read from the file, never written twice. A model that does not match is refused with a `ModelError`
saying which rule it broke.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdmat.errors import ModelError
from usdmat.hashing import file_sha256

__all__ = [
    "ENV_VAR",
    "INPUT_CHANNELS",
    "KINDS",
    "OUTPUT_CHANNELS",
    "Model",
    "ModelInfo",
    "find_model",
    "load_model",
    "read_info",
    "resolve_models_dir",
]

#: model kinds and their file names
KINDS = {"delight": "delight.onnx", "svbsdf": "svbsdf.onnx"}

#: required graph outputs per kind: name -> channel count
OUTPUT_CHANNELS = {
    "delight": {"residual": 3},
    "svbsdf": {"normal_xy": 2, "roughness": 1, "specular": 1, "transmittance": 1, "opacity_logit": 1},
}

#: input channels per kind: delight sees the scan; svbsdf the delit image (0-2) and the directional scan (3-5),
#: whose highlights are its only cue to gloss
INPUT_CHANNELS = {"delight": 3, "svbsdf": 6}
#: what the svbsdf contract of 3 channels (the delit image alone) is called in error messages
_OLD_SVBSDF = ("this is an M_BSDF of the old 3-channel contract (the delit image only); usdmat now feeds M_BSDF "
               "6 channels (the delit image and the directional scan, docs/contracts.md): use svbsdf.onnx from this "
               "usdmat version or re-export with `usdmat train svbsdf`")

ENV_VAR = "USDMAT_MODELS"
INPUT_NAME = "image"
_PREFIX = "usdmat."
_REQUIRED = ("model", "version", "input_encoding", "input_mean", "input_std", "ppi_range", "size_multiple",
             "outputs", "receptive_field")
_REQUIRED_DELIGHT = ("output_mean", "output_std")


@dataclass(frozen=True)
class ModelInfo:
    """What a model file declares about itself, checked against the contract.

    Attributes
    ----------
    kind : {"delight", "svbsdf"}
    path : str, absolute
    version : str
    sha256 : str, hex digest of the file (provenance: two runs used the same weights)
    input_encoding : "srgb"
    input_mean, input_std : tuple of C float (`INPUT_CHANNELS`), applied per channel to the sRGB-encoded input
    output_mean, output_std : tuple of 3 float or None (delight only: de-standardisation of I_l + residual)
    ppi_range : (lo, hi) float, the resolutions the model was trained on
    size_multiple : int, H and W of every input must be multiples of it
    receptive_field : int, pixels (full width)
    tile_halo : int or None, the context per tile side measured at export (``usdmat.tile_halo``, see
        `usdmat.inference.halo`); None: half the receptive field (exact tiling)
    outputs : tuple of str
    trained : dict, the training record (steps, seed, config, wall seconds) when the file carries one
    """

    kind: str
    path: str
    version: str
    sha256: str
    input_encoding: str
    input_mean: tuple
    input_std: tuple
    output_mean: tuple | None
    output_std: tuple | None
    ppi_range: tuple
    size_multiple: int
    receptive_field: int
    outputs: tuple
    trained: dict = field(default_factory=dict)
    tile_halo: int | None = None

    def to_json(self) -> dict:
        """A JSON-serialisable record for report.json and provenance."""
        return {
            "kind": self.kind, "path": self.path, "version": self.version, "sha256": self.sha256,
            "input_encoding": self.input_encoding, "input_mean": list(self.input_mean),
            "input_std": list(self.input_std),
            "output_mean": None if self.output_mean is None else list(self.output_mean),
            "output_std": None if self.output_std is None else list(self.output_std),
            "ppi_range": list(self.ppi_range), "size_multiple": self.size_multiple,
            "receptive_field": self.receptive_field, "tile_halo": self.tile_halo, "outputs": list(self.outputs),
            "trained": dict(self.trained),
        }


class Model:
    """A checked model: its `ModelInfo` and a cached onnxruntime session.

    `run` takes one standardised batch (N, C, h, w) float32 (C = `INPUT_CHANNELS` of its kind) whose h and w are multiples of `info.size_multiple`
    and returns every output by name, (N, C, h, w) float32.
    """

    def __init__(self, info: ModelInfo, session, outputs=None):
        self.info = info
        self.session = session
        self._output_names = list(info.outputs) if outputs is None else list(outputs)
        self._arena = None

    @property
    def output_channels(self) -> dict[str, int]:
        """Output name -> channel count, in the contract's order."""
        return {name: OUTPUT_CHANNELS[self.info.kind][name] for name in self._output_names}

    def restricted(self, outputs) -> Model:
        """This model computing only `outputs` (names of its outputs, kept in the contract's order).

        The graph loses every node that no kept output depends on, so a head whose map does not ship costs nothing;
        the kept nodes, weights and operators are the same, so the kept outputs are the values the whole network
        gives. The restricted session is cached like any other (`usdmat.inference.session.get_session`).
        """
        from usdmat.inference.session import get_session

        names = [n for n in self.info.outputs if n in set(outputs)]
        unknown = sorted(set(outputs) - set(self.info.outputs))
        if unknown or not names:
            raise ModelError(f"{self.info.path}: cannot restrict a {self.info.kind} model to outputs {list(outputs)}; "
                             f"it has {list(self.info.outputs)}")
        if names == list(self.info.outputs):
            return self
        threads, providers = self.session.get_session_options().intra_op_num_threads, self.session.get_providers()
        session = get_session(self.info.path, threads=threads, providers=providers, outputs=names)
        return Model(self.info, session, outputs=names)

    def _has_cpu_arena(self) -> bool:
        # onnxruntime refuses the shrink option (InvalidArgument) for a session without a CPU arena
        if self._arena is None:
            try:
                self._arena = bool(self.session.get_session_options().enable_cpu_mem_arena)
            except AttributeError:  # not an onnxruntime session (a stand-in): nothing to release
                self._arena = False
        return self._arena

    def run(self, batch: np.ndarray, *, release_memory: bool = False) -> dict[str, np.ndarray]:
        """Run the network on one batch; see the class docstring for shapes.

        `release_memory`: give the session's memory arena back to the system after this run (the last tile of a
        pass), so an idle session does not keep its high-water mark.
        """
        batch = np.ascontiguousarray(batch, dtype=np.float32)
        options = None
        if release_memory and self._has_cpu_arena():
            import onnxruntime as ort

            options = ort.RunOptions()
            options.add_run_config_entry("memory.enable_memory_arena_shrinkage", "cpu:0")
        if not self._has_cpu_arena():  # no arena to keep clear (or a stand-in session)
            results = self.session.run(self._output_names, {INPUT_NAME: batch}, options)
            return dict(zip(self._output_names, results))
        import onnxruntime as ort

        # The outputs go straight into arrays of ours: outputs allocated by onnxruntime come from its arena and are
        # still alive when the arena shrinks after the last tile, which then keeps the regions holding them (about
        # 0.35 GB of M_BSDF's 0.8 GB at 1232², held by an idle session for the rest of the conversion).
        n, _, h, w = batch.shape
        channels = OUTPUT_CHANNELS[self.info.kind]
        outputs = {name: np.empty((n, channels[name], h, w), np.float32) for name in self._output_names}
        binding = self.session.io_binding()
        binding.bind_cpu_input(INPUT_NAME, batch)
        for name, array in outputs.items():
            binding.bind_ortvalue_output(name, ort.OrtValue.ortvalue_from_numpy(array))
        self.session.run_with_iobinding(binding, options)
        return outputs


def resolve_models_dir(explicit=None) -> tuple[Path, str]:
    """The folder models are read from and why: (path, origin).

    Order: `explicit` (the `--models` option), else the `USDMAT_MODELS` environment variable, else the package's
    own `usdmat/models/`. Only the first that is set is used, so a user never runs a model they did not choose.
    """
    if explicit is not None:
        return Path(explicit).expanduser().resolve(), "--models / models_dir"
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser().resolve(), f"${ENV_VAR}"
    return (Path(__file__).resolve().parent.parent / "models"), "the usdmat package"


def find_model(kind: str, directory=None) -> Path:
    """Path of the `kind` model file; `ModelError` naming the folder looked in when it is absent."""
    if kind not in KINDS:
        raise ModelError(f"unknown model kind {kind!r}; expected one of {sorted(KINDS)}")
    folder, origin = resolve_models_dir(directory)
    path = folder / KINDS[kind]
    if not path.is_file():
        hint = ("the shipped models are missing from this installation (reinstall usdmat)"
                if origin == "the usdmat package" else f"put {KINDS[kind]} there or point {ENV_VAR}/--models elsewhere")
        raise ModelError(f"no {kind} model: looked for {path} (models folder from {origin}); {hint}")
    return path


def _json_vector(meta: dict, key: str, path: Path, positive: bool = False, n: int = 3, hint: str = "") -> tuple:
    raw = meta[key]
    try:
        values = json.loads(raw)
        vec = tuple(float(v) for v in values)
    except (ValueError, TypeError) as exc:
        raise ModelError(f"{path}: metadata {_PREFIX}{key} must be a JSON list of {n} numbers, got {raw!r}") from exc
    if len(vec) != n or not all(math.isfinite(v) for v in vec):
        extra = f"; {hint}" if hint and len(vec) == 3 else ""
        raise ModelError(f"{path}: metadata {_PREFIX}{key} must hold {n} finite numbers, got {raw!r}{extra}")
    if positive and min(vec) <= 0:
        raise ModelError(f"{path}: metadata {_PREFIX}{key} must be positive (it divides the input), got {raw!r}")
    return vec


def _positive_int(meta: dict, key: str, path: Path) -> int:
    raw = meta[key]
    try:
        value = int(str(raw).strip())
    except ValueError as exc:
        raise ModelError(f"{path}: metadata {_PREFIX}{key} must be a positive integer, got {raw!r}") from exc
    if value < 1:
        raise ModelError(f"{path}: metadata {_PREFIX}{key} must be a positive integer, got {raw!r}")
    return value


def _check_metadata(kind: str, custom: dict, path: Path) -> dict:
    meta = {k[len(_PREFIX):]: v for k, v in custom.items() if k.startswith(_PREFIX)}
    required = _REQUIRED + (_REQUIRED_DELIGHT if kind == "delight" else ())
    missing = [f"{_PREFIX}{k}" for k in required if k not in meta]
    if missing:
        raise ModelError(f"{path}: metadata_props lacks {missing} (see docs/contracts.md); re-export the model "
                         "with its training metadata")
    if meta["model"] != kind:
        raise ModelError(f"{path}: metadata says this is a {meta['model']!r} model but it was loaded as {kind!r}")
    if meta["input_encoding"] != "srgb":
        raise ModelError(f"{path}: input encoding {meta['input_encoding']!r} is not supported (expected 'srgb')")
    try:
        ppi = [float(v) for v in json.loads(meta["ppi_range"])]
        outputs = json.loads(meta["outputs"])
        trained = json.loads(meta["trained"]) if "trained" in meta else {}
    except (ValueError, TypeError) as exc:
        raise ModelError(f"{path}: metadata ppi_range / outputs / trained must be JSON ({exc})") from exc
    if len(ppi) != 2 or not (0 < ppi[0] <= ppi[1]) or not all(math.isfinite(v) for v in ppi):
        raise ModelError(f"{path}: metadata {_PREFIX}ppi_range must be [lo, hi] with 0 < lo <= hi, "
                         f"got {meta['ppi_range']!r}")
    expected = list(OUTPUT_CHANNELS[kind])
    if not isinstance(outputs, list) or sorted(outputs) != sorted(expected):
        raise ModelError(f"{path}: metadata {_PREFIX}outputs is {outputs!r}; a {kind} model must declare {expected}")
    if not isinstance(trained, dict):
        raise ModelError(f"{path}: metadata {_PREFIX}trained must be a JSON object, got {meta['trained']!r}")
    n_in = INPUT_CHANNELS[kind]
    hint = _OLD_SVBSDF if kind == "svbsdf" else ""
    out = {
        "version": str(meta["version"]),
        "input_encoding": "srgb",
        "input_mean": _json_vector(meta, "input_mean", path, n=n_in, hint=hint),
        "input_std": _json_vector(meta, "input_std", path, positive=True, n=n_in, hint=hint),
        "output_mean": _json_vector(meta, "output_mean", path) if kind == "delight" else None,
        "output_std": _json_vector(meta, "output_std", path, positive=True) if kind == "delight" else None,
        "ppi_range": (ppi[0], ppi[1]),
        "size_multiple": _positive_int(meta, "size_multiple", path),
        "receptive_field": _positive_int(meta, "receptive_field", path),
        "outputs": tuple(expected),
        "trained": trained,
        "tile_halo": _positive_int(meta, "tile_halo", path) if "tile_halo" in meta else None,
    }
    if out["tile_halo"] is not None and out["tile_halo"] > -(-out["receptive_field"] // 2):
        raise ModelError(f"{path}: metadata {_PREFIX}tile_halo {out['tile_halo']} exceeds half the receptive field "
                         f"({out['receptive_field']} px): it can only be smaller")
    return out


def _dynamic(dim) -> bool:
    # onnxruntime reports symbolic dimensions as strings and unknown ones as None
    return dim is None or isinstance(dim, str)


def _check_graph(kind: str, session, path: Path) -> None:
    n_in = INPUT_CHANNELS[kind]
    inputs = session.get_inputs()
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
        found = [(i.name, i.shape) for i in inputs]
        raise ModelError(f"{path}: a {kind} model takes one input named {INPUT_NAME!r} (N, {n_in}, H, W); "
                         f"it has {found}")
    inp = inputs[0]
    if inp.type != "tensor(float)":
        raise ModelError(f"{path}: input {INPUT_NAME!r} must be float32, it is {inp.type}")
    shape = list(inp.shape)
    if len(shape) != 4 or (not _dynamic(shape[1]) and shape[1] != n_in):
        old = f"; {_OLD_SVBSDF}" if kind == "svbsdf" and len(shape) == 4 and shape[1] == 3 else ""
        raise ModelError(f"{path}: input {INPUT_NAME!r} must be (N, {n_in}, H, W), it is {shape}{old}")
    if not (_dynamic(shape[2]) and _dynamic(shape[3])):
        raise ModelError(f"{path}: input height and width must be dynamic for tiled inference, they are fixed "
                         f"at {shape[2]}x{shape[3]}; re-export with dynamic H and W")
    outs = {o.name: o for o in session.get_outputs()}
    for name, channels in OUTPUT_CHANNELS[kind].items():
        if name not in outs:
            raise ModelError(f"{path}: a {kind} model must have an output {name!r}; it has {sorted(outs)}")
        o = outs[name]
        oshape = list(o.shape)
        if o.type != "tensor(float)" or len(oshape) != 4 or (not _dynamic(oshape[1]) and oshape[1] != channels):
            raise ModelError(f"{path}: output {name!r} must be float32 (N, {channels}, H, W), it is {o.type} {oshape}")


def read_info(kind: str, path, session) -> ModelInfo:
    """Check a loaded session against the contract of `kind` and return its `ModelInfo` (`ModelError` if not)."""
    path = Path(path).resolve()
    custom = dict(session.get_modelmeta().custom_metadata_map)
    fields = _check_metadata(kind, custom, path)
    _check_graph(kind, session, path)
    return ModelInfo(kind=kind, path=str(path), sha256=file_sha256(path), **fields)


def load_model(kind: str, *, models_dir=None, path=None, threads: int | None = None, providers=None) -> Model:
    """Find, load and check the `kind` model.

    Parameters
    ----------
    kind : {"delight", "svbsdf"}
    models_dir : folder to look in (see :func:`resolve_models_dir`); ignored when `path` is given
    path : an explicit model file
    threads, providers : see `usdmat.inference.session.get_session`

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Missing file (the message says where it looked), a file onnxruntime cannot read, or a contract mismatch.
    """
    from usdmat.inference.session import get_session

    if kind not in KINDS:
        raise ModelError(f"unknown model kind {kind!r}; expected one of {sorted(KINDS)}")
    file = Path(path).resolve() if path is not None else find_model(kind, models_dir)
    session = get_session(file, threads=threads, providers=providers)
    return Model(read_info(kind, file, session), session)
