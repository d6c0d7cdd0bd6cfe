"""onnxruntime sessions: created once per (model file, threads, providers) and reused.

Creating a session parses the graph and runs the optimiser (tens to hundreds of milliseconds for a U-Net), so a
batch of scans must not pay it per scan. Execution providers are chosen from what this onnxruntime build offers,
accelerators first; the CPU provider is always last so that an accelerator can hand unsupported nodes back.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from usdmat.errors import InputError, ModelError

__all__ = ["PREFERRED_PROVIDERS", "cache_size", "choose_providers", "clear_cache", "default_threads", "get_session",
           "pruned_model_bytes"]

#: accelerators in order of preference; only those onnxruntime reports as available are used
PREFERRED_PROVIDERS = ("CUDAExecutionProvider", "DmlExecutionProvider", "CoreMLExecutionProvider")
_CPU = "CPUExecutionProvider"

_lock = threading.Lock()
_cache: dict[tuple, object] = {}


def choose_providers(requested=None) -> list[str]:
    """The execution providers to use, best first.

    Parameters
    ----------
    requested : sequence of str or None
        Explicit provider names. None picks every available provider of :data:`PREFERRED_PROVIDERS`, then the CPU.
        Provider-specific options are not taken here; the defaults of each provider are used.

    Returns
    -------
    list of str, always ending with "CPUExecutionProvider"

    Raises
    ------
    InputError
        When a requested provider is not available in this onnxruntime build.
    """
    import onnxruntime as ort

    available = list(ort.get_available_providers())
    if requested is None:
        chosen = [p for p in PREFERRED_PROVIDERS if p in available]
    else:
        missing = [p for p in requested if p not in available]
        if missing:
            raise InputError(f"execution provider(s) {missing} are not available; this onnxruntime offers {available}")
        chosen = [p for p in requested if p != _CPU]
    return chosen + [_CPU]


def default_threads() -> int:
    """Intra-op threads when none are asked for: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _key(path: Path, threads: int, providers: tuple[str, ...], outputs: tuple | None = None) -> tuple:
    # size and mtime are part of the key so a model file replaced on disk (a new training run) is not served stale
    st = path.stat()
    return (str(path), st.st_size, st.st_mtime_ns, threads, providers, outputs)


def pruned_model_bytes(path, outputs) -> bytes:
    """The serialised ONNX model at `path` keeping only the graph outputs `outputs` and the nodes they depend on.

    onnxruntime runs every node of a graph whatever outputs a call asks for, so a head whose map is not wanted
    must leave the graph to cost nothing (`onnx.utils.Extractor` cuts the graph between its input and those outputs).

    Raises
    ------
    ModelError
        When the file cannot be parsed, or names an output it does not have.
    """
    try:
        import onnx
    except ImportError as exc:
        raise ModelError("running part of a network needs the onnx package: pip install onnx==1.23.2") from exc
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # protobuf's DecodeError and friends
        raise ModelError(f"{path}: cannot parse the model to drop unused heads ({exc})") from exc
    from onnx.utils import Extractor

    graph = model.graph
    missing = sorted(set(outputs) - {o.name for o in graph.output})
    if missing:
        raise ModelError(f"{path}: the graph has no output(s) {missing}")
    part = Extractor(model).extract_model([i.name for i in graph.input], list(outputs))
    part.metadata_props.extend(model.metadata_props)  # the contract's keys, as the whole model has them
    return part.SerializeToString()


def get_session(path, *, threads: int | None = None, providers=None, outputs=None):
    """An `onnxruntime.InferenceSession` for the model at `path`, cached.

    Parameters
    ----------
    path : str or Path
        An existing `.onnx` file.
    threads : int or None
        Intra-op thread count (None: :func:`default_threads`). Inter-op parallelism is off: the networks are
        chains of convolutions and tiles run one at a time, so a second pool would only compete for cores.
    providers : sequence of str or None
        See :func:`choose_providers`.
    outputs : sequence of str or None
        Graph outputs to keep (None: all); the session runs only the nodes they need (:func:`pruned_model_bytes`).

    Returns
    -------
    onnxruntime.InferenceSession

    Raises
    ------
    ModelError
        When the file is missing or onnxruntime cannot load it (corrupt bytes, unsupported opset, invalid graph).
    """
    import onnxruntime as ort

    path = Path(path).resolve()
    if threads is None:
        threads = default_threads()
    if int(threads) < 1:
        raise InputError(f"threads must be >= 1, got {threads}")
    threads = int(threads)
    chosen = tuple(choose_providers(providers))
    if not path.is_file():
        raise ModelError(f"model file not found: {path}")
    outputs = None if outputs is None else tuple(outputs)
    key = _key(path, threads, chosen, outputs)
    with _lock:
        session = _cache.get(key)
        if session is not None:
            return session
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # A CPU arena: without one every tile's activations (hundreds of MB) are mmapped and page-faulted afresh,
        # which cost 15-25 % more CPU time per tile (system time) on this machine. An arena keeps its high-water mark,
        # so `Model.run(..., release_memory=True)` (the last tile of every tiled pass) shrinks it back: between
        # passes a session holds next to nothing, and two models never hold their peaks at the same time.
        opts.enable_cpu_mem_arena = True
        # ...allocating tensor by tensor from it: the memory pattern (one planned block per run) grows the arena by
        # powers of two, 0.81 GB instead of 0.59 GB for a 928² tile (no-arena peak 0.50 GB), at the same speed.
        opts.enable_mem_pattern = False
        # Intra-op threads sleep instead of spinning between operators: on a machine shared with other work
        # spinning burns the cores the other threads need (measured on 2 busy cores, 928² tiles: median wall time
        # -30 %, CPU time -15 %); the networks' operators are milliseconds long, so the wake-up latency is noise.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3  # onnxruntime's warnings about unused providers are noise for a user
        source = str(path) if outputs is None else pruned_model_bytes(path, outputs)
        try:
            session = ort.InferenceSession(source, sess_options=opts, providers=list(chosen))
        except Exception as exc:  # onnxruntime raises its own pybind classes (InvalidProtobuf, Fail, ...)
            raise ModelError(
                f"{path}: onnxruntime cannot load this model ({type(exc).__name__}: {str(exc).strip()[:300]}); "
                "the file is corrupt or not an ONNX model — restore it from the package or re-export it"
            ) from exc
        # a replaced file gets a new key; drop the sessions of its older versions so they do not pile up
        for old in [k for k in _cache if k[0] == key[0] and k[1:3] != key[1:3]]:
            del _cache[old]
        _cache[key] = session
        return session


def clear_cache() -> None:
    """Forget every cached session (frees their memory once no caller holds them)."""
    with _lock:
        _cache.clear()


def cache_size() -> int:
    """Number of cached sessions."""
    with _lock:
        return len(_cache)
