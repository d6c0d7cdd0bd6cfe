"""Import usdmat assets (.usdz, .glb) into Blender and render a small Cycles frame of each; print a JSON report.

Runs under a Python that has Blender's `bpy` module, not usdmat's environment: PyPI `bpy` 5.0.1 (the newest for
Python 3.11) needs numpy < 2, which usdmat's numpy pin excludes, so it lives in a venv of its own:

    python3.11 -m venv .venv-blender && .venv-blender/bin/pip install bpy==5.0.1
    .venv-blender/bin/python tools/blender_import.py out/a/a.usdz out/a/a.glb --render-dir /tmp/renders

For each file the report has the objects, and per material the Principled BSDF inputs with a link (and which
node feeds them), the image textures, the blend mode, and the mean and spread of the rendered frame.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


def _material_record(material) -> dict:
    nodes = material.node_tree.nodes if material.node_tree else []
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    links = {}
    if bsdf is not None:
        for socket in bsdf.inputs:
            if socket.is_linked:
                links[socket.name] = socket.links[0].from_node.type
    images = sorted(n.image.name for n in nodes if n.type == "TEX_IMAGE" and n.image is not None)
    return {"links": links, "images": images, "surface_render_method": getattr(material, "surface_render_method", "")}


def _render(bpy, path: Path, size: int, samples: int) -> dict:
    """A camera framing every mesh from the front, a sun and a dim world; Cycles on the CPU."""
    from mathutils import Vector

    scene = bpy.context.scene
    corners = [obj.matrix_world @ Vector(c) for obj in scene.objects if obj.type == "MESH" for c in obj.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    centre, radius = (lo + hi) / 2, max((hi - lo).length / 2, 1e-4)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    # Blender is Z-up and both importers convert from Y-up: the front of the asset looks along -Y
    direction = Vector((0.3, -1.0, 0.35)).normalized()
    camera.data.angle = math.radians(35)
    camera.data.clip_start, camera.data.clip_end = radius * 0.01, radius * 100  # a scan is centimetres across
    camera.location = centre + direction * (radius / math.sin(math.radians(17.5)) * 1.1)
    camera.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", type="SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(50), 0.0, math.radians(30))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("world")
    world.color = (0.1, 0.1, 0.1)
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    pixels = list(image.pixels)
    values = [v for i, v in enumerate(pixels) if i % 4 != 3]
    mean = sum(values) / len(values)
    spread = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    return {"file": str(path), "seconds": time.perf_counter() - start, "mean": mean, "std": spread}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+")
    parser.add_argument("--render-dir", help="render a frame of each file into this folder")
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--samples", type=int, default=8)
    args = parser.parse_args(argv)
    import bpy

    report = {"blender": bpy.app.version_string, "files": {}}
    for name in args.files:
        path = Path(name).resolve()
        bpy.ops.wm.read_factory_settings(use_empty=True)
        start = time.perf_counter()
        if path.suffix == ".glb":
            result = bpy.ops.import_scene.gltf(filepath=str(path))
        else:
            result = bpy.ops.wm.usd_import(filepath=str(path))
        record = {"result": sorted(result), "seconds": time.perf_counter() - start,
                  "meshes": sorted(o.name for o in bpy.data.objects if o.type == "MESH"),
                  "materials": {m.name: _material_record(m) for m in bpy.data.materials if m.users}}
        if args.render_dir:
            Path(args.render_dir).mkdir(parents=True, exist_ok=True)
            target = Path(args.render_dir) / f"{path.stem}{path.suffix.replace('.', '_')}.png"
            record["render"] = _render(bpy, target, args.size, args.samples)
        report["files"][str(path)] = record
    print("BLENDER-REPORT " + json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
