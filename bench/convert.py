"""Benchmark of `usdmat convert` on a full-resolution scan: a 10 x 10 cm sample at 1200 PPI (4724 x 4724, 16-bit).

It prints figures and never fails on a time (exit 0 unless the conversion itself breaks):

- wall time per stage and the whole conversion, peak RSS of the converting process, megapixels per second;
- the networks' FLOP count for this image: 2 x the Conv MACs of one tile (ONNX shape inference on the tile shape)
  x the number of tiles of every pass (fine delight, coarse delight, svbsdf), so tile overlap and padding count;
- a FLOP floor: those FLOPs divided by the GEMM throughput of onnxruntime measured in the same run (a large MatMul
  on the same threads, before and after the conversion; the higher figure, so a machine that slows down mid-run
  gives a stricter floor, not a kinder one), and the ratio of the measured inference time to that floor;
- onnxruntime against PyTorch eager on the same network and tile: the torch model is built from the ONNX graph's
  own initializers by a small interpreter (Conv/Relu/MaxPool/Resize/Concat/Split/activations), so both run the
  identical network; their outputs are compared too.

Models: the shipped `usdmat/models/*.onnx` when both exist, else fixture U-Nets of representative size
(tests/onnx_fixtures.py: 3 levels, 16-128 channels, ~0.47 M parameters). The scan is generated in a temporary
folder and deleted afterwards. The conversion runs in a child process so that its peak RSS is its own.

The shipped calibration (`usdmat/models/calibration.json`) decides which maps are estimated, and it may skip M_BSDF
altogether (only the heads of maps that ship run). `--force-svbsdf` copies the models into the temporary folder
beside an identity calibration (every map at full weight, `usdmat.inference.confidence.Calibration.identity`), so
both networks and all five M_BSDF heads run whatever the gates say: the cost of a release whose M_BSDF earns all its
gates. `--force-svbsdf roughness,specular` trusts only those M_BSDF maps (the others at weight 0, the albedo at 1).
The shipped folder is never written.

    python bench/convert.py [--size 4724] [--threads 2] [--tile N] [--timeout 900] [--force-svbsdf [MAPS]]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGETS = {"peak_rss_gb": 2.5, "floor_ratio": 3.0, "ort_vs_torch": 1.5, "total_s": 180.0}


# --------------------------------------------------------------------------- inputs


def make_scan(path: Path, size: int, ppi: float) -> None:
    """A seeded synthetic directional scan: twill-like weave, a wrinkle, a lamp fall-off, sensor noise."""
    from usdmat import imageio
    from usdmat.color import linear_to_srgb

    rng = np.random.default_rng(2026)
    img = np.empty((size, size, 3), np.float32)
    x = np.arange(size, dtype=np.float32)
    base = np.array([0.18, 0.25, 0.45], np.float32)
    for r0 in range(0, size, 512):
        y = np.arange(r0, min(r0 + 512, size), dtype=np.float32)[:, None]
        weave = 0.75 + 0.25 * np.sin((x[None, :] + y) * 0.35) * np.sin((x[None, :] - 2 * y) * 0.12)
        wrinkle = 1.0 - 0.3 * np.exp(-(((x[None, :] - 0.6 * y - size * 0.2) / (size * 0.03)) ** 2))
        falloff = 0.8 + 0.2 * (x[None, :] / size)
        shade = (weave * wrinkle * falloff)[..., None]
        noise = rng.normal(0, 0.01, (*shade.shape[:2], 3)).astype(np.float32)
        img[r0:r0 + 512] = np.clip(linear_to_srgb(base * shade) + noise, 0, 1)
    imageio.write_tiff(path, img, bits=16, ppi=ppi)


def models_dir(tmp: Path) -> tuple[Path, str]:
    shipped = ROOT / "usdmat" / "models"
    if (shipped / "delight.onnx").is_file() and (shipped / "svbsdf.onnx").is_file():
        return shipped, f"shipped models ({shipped})"
    sys.path.insert(0, str(ROOT / "tests"))
    from onnx_fixtures import delight_model, svbsdf_model

    folder = tmp / "models"
    kwargs = {"base": 16, "depth": 3, "convs": 2}
    delight_model(folder, seed=1, **kwargs)
    svbsdf_model(folder, seed=2, **kwargs)
    return folder, "fixture U-Nets (tests/onnx_fixtures.py, base 16, depth 3, 2 convs/level; no shipped models)"


def force_maps(folder: Path, tmp: Path, maps: str = "all") -> Path:
    """A copy of the models in `folder` under `tmp` beside an identity calibration for exactly those files.

    `maps`: "all", or comma-separated M_BSDF map names that keep weight 1 (the other M_BSDF maps get 0).

    A calibration is looked for beside the (resolved) svbsdf model and only applies to the files whose sha256 it
    records, so the models are copied rather than linked, and the calibration names the copies' hashes.
    """
    import shutil

    from usdmat.hashing import file_sha256
    from usdmat.inference.confidence import CALIBRATION_FILE, MAP_NAMES, Calibration
    from usdmat.inference.registry import KINDS

    forced = tmp / "models-forced"
    forced.mkdir()
    hashes = {}
    for kind, file_name in KINDS.items():
        shutil.copyfile(folder / file_name, forced / file_name)
        hashes[kind] = file_sha256(forced / file_name)
    calibration = Calibration.identity("bench/convert.py --force-svbsdf: every network runs")
    doc = calibration.to_json()
    doc["models"] = hashes
    if maps != "all":
        trusted = {m.strip() for m in maps.split(",") if m.strip()}
        unknown = sorted(trusted - set(MAP_NAMES))
        if unknown:
            raise SystemExit(f"--force-svbsdf: unknown map(s) {unknown}; choose from {list(MAP_NAMES)}")
        for name in MAP_NAMES:
            if name != "albedo" and name not in trusted:
                doc["maps"][name]["weight"] = 0.0
    (forced / CALIBRATION_FILE).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return forced


# --------------------------------------------------------------------------- child: the conversion


def child(args) -> None:
    import resource
    import threading

    import psutil

    from usdmat.pipeline import convert

    proc = psutil.Process()
    peak = [proc.memory_info().rss]
    tiles = {}
    current = ["models"]
    stage_peaks: dict[str, int] = {}

    def progress(stage, done, total):
        peak[0] = max(peak[0], proc.memory_info().rss)  # sampled per tile, ru_maxrss below is the true peak
        tiles[stage] = total
        current[0] = stage

    stop = threading.Event()

    def sample():
        # which stage the memory peaks in (sampled every 50 ms, so it can miss a short spike that ru_maxrss sees)
        while not stop.wait(0.05):
            rss = proc.memory_info().rss
            stage_peaks[current[0]] = max(stage_peaks.get(current[0], 0), rss)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    report = convert(args.scan, args.out, threads=args.threads, models_dir=args.models, tile=args.tile,
                     progress=progress)
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join()
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kB on Linux
    print(json.dumps({"wall": wall, "timings": report.timings, "peak_rss": max(ru, peak[0]), "tiles": tiles,
                      "stage_peaks": stage_peaks, "ok": report.ok, "extra": report.to_json()["extra"]}))


# --------------------------------------------------------------------------- FLOPs and the floor


def conv_macs(model_path: Path, tile_shape, outputs=None) -> int:
    """Multiply-accumulates of every Conv for one (1, C, th, tw) input, from ONNX shape inference.

    `outputs`: count only the nodes these graph outputs need (the heads that ran), as the runtime prunes them.
    """
    import onnx
    from onnx import numpy_helper, shape_inference

    from usdmat.inference.session import pruned_model_bytes

    model = (onnx.load(str(model_path)) if outputs is None
             else onnx.load_from_string(pruned_model_bytes(model_path, outputs)))
    dims = model.graph.input[0].type.tensor_type.shape.dim
    dims[0].dim_value, dims[2].dim_value, dims[3].dim_value = 1, int(tile_shape[0]), int(tile_shape[1])
    model = shape_inference.infer_shapes(model)
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in list(model.graph.value_info) + list(model.graph.output)}
    weights = {i.name: numpy_helper.to_array(i).shape for i in model.graph.initializer}
    macs = 0
    for node in model.graph.node:
        if node.op_type not in ("Conv", "ConvTranspose"):
            continue
        w = weights[node.input[1]]  # (Cout, Cin/group, kh, kw)
        out = shapes[node.output[0]]
        if node.op_type == "Conv":
            macs += int(np.prod(out)) * int(np.prod(w[1:]))
        else:  # each input pixel scatters Cin x Cout/g x kh x kw
            macs += int(np.prod(shapes[node.input[0]])) * int(np.prod(w[1:]))
    return macs


def gemm_gflops(threads: int, n: int = 2048, repeats: int = 5) -> float:
    """onnxruntime MatMul throughput (GFLOP/s), best of `repeats`, on `threads` intra-op threads."""
    import onnxruntime as ort
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("MatMul", ["a", "b"], ["c"])], "gemm",
                              [helper.make_tensor_value_info("a", TensorProto.FLOAT, [n, n]),
                               helper.make_tensor_value_info("b", TensorProto.FLOAT, [n, n])],
                              [helper.make_tensor_value_info("c", TensorProto.FLOAT, [n, n])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    a, b = rng.random((n, n), np.float32), rng.random((n, n), np.float32)
    sess.run(None, {"a": a, "b": b})
    best = min(_timed(lambda: sess.run(None, {"a": a, "b": b})) for _ in range(repeats))
    return 2.0 * n**3 / best / 1e9


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


# --------------------------------------------------------------------------- torch eager from the ONNX graph


def torch_from_onnx(model_path: Path):
    """A callable running the ONNX graph with torch eager ops and the graph's own weights."""
    import onnx
    import torch
    import torch.nn.functional as F
    from onnx import numpy_helper

    model = onnx.load(str(model_path))
    inits = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in model.graph.initializer}
    supported = {"Conv", "Relu", "LeakyRelu", "MaxPool", "AveragePool", "ReduceMean", "ReduceMax", "Resize",
                 "Concat", "Split", "Sigmoid", "Tanh", "Identity", "Add", "Mul"}
    unknown = sorted({n.op_type for n in model.graph.node} - supported)
    if unknown:
        raise NotImplementedError(f"no torch equivalent here for ONNX op(s) {unknown}")
    nodes = list(model.graph.node)
    outputs = [o.name for o in model.graph.output]

    def attrs(node):
        return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}

    def run(x):
        env = dict(inits)
        env[model.graph.input[0].name] = x
        for node in nodes:
            a = attrs(node)
            ins = [env[i] if i else None for i in node.input]
            op = node.op_type
            if op == "Conv":
                pads = a.get("pads", [0, 0, 0, 0])
                if pads[0] != pads[2] or pads[1] != pads[3]:
                    raise NotImplementedError("asymmetric Conv padding")
                y = F.conv2d(ins[0], ins[1], ins[2] if len(ins) > 2 else None, stride=a.get("strides", 1),
                             padding=(pads[0], pads[1]), dilation=a.get("dilations", 1), groups=a.get("group", 1))
            elif op == "Relu":
                y = F.relu(ins[0])
            elif op == "LeakyRelu":
                y = F.leaky_relu(ins[0], a.get("alpha", 0.01))
            elif op == "MaxPool":
                y = F.max_pool2d(ins[0], a["kernel_shape"], a.get("strides", a["kernel_shape"]))
            elif op == "AveragePool":
                pads = a.get("pads", [0, 0, 0, 0])
                if pads[0] != pads[2] or pads[1] != pads[3]:
                    raise NotImplementedError("asymmetric AveragePool padding")
                y = F.avg_pool2d(ins[0], a["kernel_shape"], a.get("strides", a["kernel_shape"]),
                                 padding=(pads[0], pads[1]), count_include_pad=bool(a.get("count_include_pad", 0)))
            elif op in ("ReduceMean", "ReduceMax"):
                axes = ins[1].tolist() if len(ins) > 1 and ins[1] is not None else a["axes"]
                keep = bool(a.get("keepdims", 1))
                y = (ins[0].mean(dim=axes, keepdim=keep) if op == "ReduceMean"
                     else ins[0].amax(dim=axes, keepdim=keep))
            elif op == "Resize":
                scales = ins[2].tolist()
                mode = a.get("mode", b"nearest").decode()
                transform = a.get("coordinate_transformation_mode", b"half_pixel").decode()
                if mode == "linear" and transform == "half_pixel":
                    y = F.interpolate(ins[0], scale_factor=scales[2:], mode="bilinear", align_corners=False)
                elif mode == "nearest":
                    y = F.interpolate(ins[0], scale_factor=scales[2:], mode="nearest")
                else:
                    raise NotImplementedError(f"Resize mode {mode!r} with {transform!r}")
            elif op == "Concat":
                y = torch.cat(ins, dim=a["axis"])
            elif op == "Split":
                ys = torch.split(ins[0], ins[1].tolist(), dim=a.get("axis", 0))
                env.update(zip(node.output, ys))
                continue
            elif op in ("Sigmoid", "Tanh"):
                y = torch.sigmoid(ins[0]) if op == "Sigmoid" else torch.tanh(ins[0])
            elif op == "Identity":
                y = ins[0]
            elif op == "Add":
                y = ins[0] + ins[1]
            else:  # Mul
                y = ins[0] * ins[1]
            env[node.output[0]] = y
        return [env[o] for o in outputs]

    return run


def ort_vs_torch(model_path: Path, tile_shape, threads: int, repeats: int = 3) -> dict:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    sess = ort.InferenceSession(str(model_path), opts, providers=["CPUExecutionProvider"])
    channels = sess.get_inputs()[0].shape[1]  # 3 for delight, 6 for svbsdf (delit image + directional scan)
    channels = channels if isinstance(channels, int) else 3
    x = np.random.default_rng(1).normal(size=(1, channels, *tile_shape)).astype(np.float32)
    sess.run(None, {"image": x})
    t_ort = min(_timed(lambda: sess.run(None, {"image": x})) for _ in range(repeats))
    ref = sess.run(None, {"image": x})
    try:
        import torch

        torch.set_num_threads(threads)
        net = torch_from_onnx(model_path)
        xt = torch.from_numpy(x)
        with torch.inference_mode():
            net(xt)
            t_torch = min(_timed(lambda: net(xt)) for _ in range(repeats))
            got = net(xt)
        diff = max(float(np.abs(g.numpy() - r).max()) for g, r in zip(got, ref))
    except (ImportError, NotImplementedError) as exc:
        return {"ort_s": t_ort, "torch": f"unavailable: {exc}"}
    return {"ort_s": t_ort, "torch_s": t_torch, "ratio": t_torch / t_ort, "max_abs_diff": diff,
            "torch_version": torch.__version__}


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=4724, help="scan edge in pixels (default 4724 = 10 cm)")
    parser.add_argument("--ppi", type=float, default=1200.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tile", type=int, default=None, help="inference tile edge (default: the library's)")
    parser.add_argument("--timeout", type=float, default=900.0, help="time box of the conversion, seconds")
    parser.add_argument("--force-svbsdf", nargs="?", const="all", default=None, metavar="MAPS",
                        help="run every network and map whatever the shipped calibration gates (an identity "
                             "calibration beside a temporary copy of the models); with MAPS (comma-separated, "
                             "e.g. roughness,specular) only those M_BSDF maps are trusted")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--scan", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--models", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args)
        return 0

    from usdmat.inference.delight import coarse_factor_for
    from usdmat.inference.registry import load_model
    from usdmat.inference.tiling import plan_for_model

    with tempfile.TemporaryDirectory(prefix="usdmat-bench-") as tmp_name:
        tmp = Path(tmp_name)
        folder, which = models_dir(tmp)
        if args.force_svbsdf:
            folder = force_maps(folder, tmp, args.force_svbsdf)
            which += (f"; forced calibration (--force-svbsdf {args.force_svbsdf}: the albedo and "
                      f"{'every M_BSDF map' if args.force_svbsdf == 'all' else args.force_svbsdf} at weight 1)")
        print(f"models: {which}")
        print(f"machine: {os.cpu_count()} CPUs, load average {_load()} (1/5/15 min) before the conversion")
        scan = tmp / "scan_1200ppi.tif"
        t0 = time.perf_counter()
        make_scan(scan, args.size, args.ppi)
        mp = args.size * args.size / 1e6
        print(f"scan: {args.size}x{args.size} 16-bit TIFF, {mp:.1f} MP at {args.ppi:.0f} PPI "
              f"({scan.stat().st_size / 1e6:.0f} MB, generated in {time.perf_counter() - t0:.1f} s)")

        gflops_before = gemm_gflops(args.threads)
        cmd = [sys.executable, __file__, "--child", "--scan", str(scan), "--out", str(tmp / "out"),
               "--models", str(folder), "--threads", str(args.threads)]
        if args.tile:
            cmd += ["--tile", str(args.tile)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, check=False,
                                  env=dict(os.environ, PYTHONPATH=str(ROOT)))
        except subprocess.TimeoutExpired:
            print(f"conversion did not finish within the time box of {args.timeout:.0f} s")
            return 0
        if proc.returncode != 0:
            print(proc.stderr[-4000:])
            print(f"conversion failed (exit {proc.returncode})")
            return 1
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        t = res["timings"]
        print(f"\nconversion on {args.threads} threads: {res['wall']:.1f} s wall, asset valid: {res['ok']}; "
              f"load average {_load()} after it (other work on this machine slows every stage)")
        for key in ("models", "read", "delight.encode", "delight.fine", "delight.coarse", "delight.decode",
                    "delight", "opacity", "svbsdf.stack", "svbsdf.encode", "svbsdf.network", "svbsdf.decode", "svbsdf", "export"):
            if key in t:
                print(f"  {key:<16} {t[key]:8.2f} s")
        export_steps = {k: v for k, v in t.items() if k.startswith("export.")}
        print("  export steps     " + ", ".join(f"{k[7:]} {v:.1f} s" for k, v in export_steps.items()))
        print(f"  tiles            {res['tiles']}")
        peak_gb = res["peak_rss"] / 1e9
        print(f"peak RSS: {peak_gb:.2f} GB; throughput {mp / res['wall']:.3f} MP/s end to end")
        print("  sampled peak per stage: " + ", ".join(f"{k} {v / 1e9:.2f} GB" for k, v in res["stage_peaks"].items()))

        # FLOPs per pass, with the same tile plans the conversion used
        shape = (args.size, args.size)
        total_flops, passes = 0.0, []
        for kind in ("delight", "svbsdf"):
            if f"{kind}.fine" not in t and f"{kind}.network" not in t:
                # the calibration gates (usdmat.inference.confidence) can make a network's run pointless
                print(f"  {kind}: not run (its maps ship as their defaults: see report.json extra.maps)")
                continue
            info = load_model(kind, models_dir=folder, threads=args.threads).info
            plans = [("fine", shape)]
            if kind == "delight":
                factor, _ = coarse_factor_for(args.ppi, info.ppi_range, shape, info.receptive_field)
                if factor > 1:
                    plans.append((f"coarse 1/{factor}", (-(-shape[0] // factor), -(-shape[1] // factor))))
            heads = None
            if kind == "svbsdf":
                from usdmat.inference.svbsdf import MAP_OUTPUTS

                ran = res["extra"]["svbsdf"].get("svbsdf_maps", list(MAP_OUTPUTS))
                heads = [MAP_OUTPUTS[m] for m in MAP_OUTPUTS if m in ran]
                print(f"  svbsdf heads run: {', '.join(heads)}")
            for label, pshape in plans:
                plan = plan_for_model(pshape, info, tile=args.tile)  # the layout `infer` uses
                flops = 2.0 * conv_macs(Path(info.path), plan.tile_shape, heads) * plan.count
                total_flops += flops
                passes.append((kind, label, plan, flops))
                halo = plan.rows.halo
                print(f"  {kind} {label}: {plan.count} tiles of {plan.tile_shape[0]}x{plan.tile_shape[1]}, halo {halo} px "
                      f"(overhead x{plan.processed_pixels / (pshape[0] * pshape[1]):.2f}), {flops / 1e12:.3f} TFLOP")
        gflops_after = gemm_gflops(args.threads)
        gflops = max(gflops_before, gflops_after)
        floor = total_flops / (gflops * 1e9)
        inference = t.get("delight.fine", 0) + t.get("delight.coarse", 0) + t.get("svbsdf.network", 0)
        print(f"network FLOPs for this image: {total_flops / 1e12:.3f} TFLOP "
              f"({total_flops / (shape[0] * shape[1]) / 1e3:.1f} kFLOP per scan pixel, overlap included)")
        print(f"GEMM throughput (onnxruntime MatMul 2048^3, {args.threads} threads): {gflops:.1f} GFLOP/s "
              f"(before the conversion {gflops_before:.1f}, after it {gflops_after:.1f}; the higher one is used)")
        print(f"FLOP floor {floor:.1f} s; measured inference {inference:.1f} s; ratio {inference / floor:.2f}")

        if not passes:
            print("no network ran: nothing to compare with PyTorch")
            return 0
        kind, _, plan, _ = passes[0]
        cmp = ort_vs_torch(Path(load_model(kind, models_dir=folder).info.path), plan.tile_shape, args.threads)
        if "ratio" in cmp:
            print(f"onnxruntime vs PyTorch {cmp['torch_version']} eager ({kind} network, one "
                  f"{plan.tile_shape[0]}x{plan.tile_shape[1]} tile, torch built from the ONNX initializers): "
                  f"ort {cmp['ort_s']:.2f} s, torch {cmp['torch_s']:.2f} s, ort is {cmp['ratio']:.2f}x faster; "
                  f"outputs differ by {cmp['max_abs_diff']:.1e}")
        else:
            print(f"onnxruntime {cmp['ort_s']:.2f} s per tile; torch comparison {cmp['torch']}")

        print("\ntargets:")
        rows = [("peak RSS < 2.5 GB", peak_gb < TARGETS["peak_rss_gb"], f"{peak_gb:.2f} GB"),
                ("inference within 3x of the FLOP floor", inference / floor <= TARGETS["floor_ratio"],
                 f"{inference / floor:.2f}x"),
                ("whole conversion < 3 min", res["wall"] < TARGETS["total_s"], f"{res['wall']:.0f} s")]
        if "ratio" in cmp:
            rows.append(("onnxruntime >= 1.5x torch eager", cmp["ratio"] >= TARGETS["ort_vs_torch"],
                         f"{cmp['ratio']:.2f}x"))
        for text, met, value in rows:
            print(f"  [{'met' if met else 'MISSED'}] {text}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
