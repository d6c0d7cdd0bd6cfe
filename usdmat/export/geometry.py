"""Preview geometry for a scanned material: a plane at the scan's physical size, a UV sphere, a draped cloth, a roll.

trimesh's primitives carry no UV coordinates, so every shape is built here as a UV grid with `process=False`
(vertices on UV seams must stay duplicated) and handed to trimesh for normals and sanity checks. Units are metres,
+Y is up (the stage's upAxis), and every shape stands on the ground plane y = 0.

Each shape also reports how many metres of surface one unit of u and of v spans (`uv_extent`), so the exporter can
scale `st` with a UsdTransform2d and keep one texel at its real-world size on every shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError
from usdmat.options import GEOMETRIES

__all__ = ["SHAPES", "PreviewMesh", "build_preview", "draped_cloth", "fabric_roll", "plane", "st_scale", "uv_sphere"]

#: Shapes in the order of the `preview` variant set; the first is the default.
SHAPES = GEOMETRIES  # the choices of ConvertOptions.geometry

# Sizes of the larger preview shapes, chosen to read well at arm's length in AR: a 10 cm ball,
# a 50 x 60 cm hanging drape and a 40 cm wide bolt of fabric.
SPHERE_RADIUS = 0.10
CLOTH_SIZE = (0.50, 0.60)
ROLL_WIDTH = 0.40


@dataclass(frozen=True, eq=False)
class PreviewMesh:
    """A triangle mesh with per-vertex UVs and normals.

    Parameters
    ----------
    name : str
        Shape name, one of :data:`SHAPES`.
    vertices : (V, 3) float64, metres, +Y up
    faces : (F, 3) int64, counter-clockwise seen from the front (the side the normals point to)
    uv : (V, 2) float64, `st` with a bottom-left origin; u follows the texture's +X, v its +Y
    normals : (V, 3) float64, unit vectors
    uv_extent : (float, float)
        Metres of surface spanned by u in [0, 1] and by v in [0, 1].
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    normals: np.ndarray
    uv_extent: tuple[float, float]

    @property
    def extent(self) -> np.ndarray:
        """(2, 3) float64: the bounding box [min, max] in metres."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two counter-clockwise triangles per cell of a (rows, cols) vertex grid indexed row-major (row = v)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    b, d = a + 1, a + cols
    e = d + 1
    return np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, d], 1)]).astype(np.int64)


def _finish(name, vertices, faces, uv, uv_extent, normals=None) -> PreviewMesh:
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv))
    if normals is None:
        # Angle-weighted face normals averaged per vertex: smooth over the folds and spiral turns.
        normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if not mesh.is_winding_consistent:  # a construction bug, not a user error
        raise AssertionError(f"preview mesh {name!r} has inconsistent winding")
    return PreviewMesh(name, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                       np.asarray(uv, np.float64), normals, (float(uv_extent[0]), float(uv_extent[1])))


def plane(width: float, height: float) -> PreviewMesh:
    """An upright rectangle of `width` x `height` metres facing +Z, bottom edge on the ground, UVs 1:1.

    Tangent space matches the maps: +X image right = +u = world +X, +Y image up = +v = world +Y, normal +Z.
    """
    if not (width > 0 and height > 0):
        raise InputError(f"plane size must be positive, got {width} x {height} m")
    u, v = np.meshgrid([0.0, 1.0], [0.0, 1.0])
    uv = np.stack([u.ravel(), v.ravel()], 1)
    vertices = np.stack([(uv[:, 0] - 0.5) * width, uv[:, 1] * height, np.zeros(4)], 1)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    return _finish("plane", vertices, _grid_faces(2, 2), uv, (width, height), normals)


def uv_sphere(radius: float = SPHERE_RADIUS, segments: int = 64, rings: int = 32) -> PreviewMesh:
    """A latitude/longitude sphere resting on the ground; u runs once around the equator, v pole to pole.

    The seam column and the pole rows are duplicated vertices so the UVs stay continuous everywhere else.
    """
    u = np.linspace(0.0, 1.0, segments + 1)
    v = np.linspace(0.0, 1.0, rings + 1)
    uu, vv = np.meshgrid(u, v)
    phi = 2.0 * np.pi * uu  # longitude; u grows counter-clockwise seen from above
    theta = np.pi * (1.0 - vv)  # colatitude: v = 0 at the south pole
    n = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], -1).reshape(-1, 3)
    vertices = n * radius + [0.0, radius, 0.0]
    faces = _grid_faces(rings + 1, segments + 1)
    # Drop the zero-area halves of the cells that touch a pole.
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    faces = faces[np.linalg.norm(np.cross(b - a, c - a), axis=1) > 1e-12]
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    return _finish("sphere", vertices, faces, uv, (2.0 * np.pi * radius, np.pi * radius), n)


def _arc_length(points: np.ndarray, axis: int) -> np.ndarray:
    """Cumulative distance between consecutive points along `axis` of a (rows, cols, 3) grid."""
    step = np.linalg.norm(np.diff(points, axis=axis), axis=-1)
    zeros = np.zeros_like(np.take(step, [0], axis=axis))
    return np.cumsum(np.concatenate([zeros, step], axis=axis), axis=axis)


def draped_cloth(size: tuple[float, float] = CLOTH_SIZE, cols: int = 97, rows: int = 61) -> PreviewMesh:
    """A sheet hanging from a straight top edge, its folds deepening toward the hem like a curtain.

    u is the arc length across the folds (so the texture is not stretched over them), v the height.
    """
    width, height = size
    x = np.linspace(-width / 2, width / 2, cols)
    y = np.linspace(0.0, height, rows)[:, None] + 0.05  # hem 5 cm above the ground
    droop = ((height + 0.05 - y) / height) ** 1.5  # 0 at the rod, 1 at the hem
    amplitude = 0.005 + 0.035 * droop
    wavelength = 0.11
    z = amplitude * np.sin(2 * np.pi * x / wavelength + 1.3 * droop)
    points = np.stack(np.broadcast_arrays(x[None, :], y, z), -1)
    s = _arc_length(points, axis=1)  # metres across each row
    span = float(s[:, -1].max())
    uv = np.stack([(s / span).ravel(), np.broadcast_to((y - y[0]) / height, s.shape).ravel()], 1)
    return _finish("cloth", points.reshape(-1, 3), _grid_faces(rows, cols), uv, (span, height))


def fabric_roll(width: float = ROLL_WIDTH, core_radius: float = 0.03, turns: float = 3.0,
                thickness: float = 0.004, tail: float = 0.30, segments_per_turn: int = 48,
                across: int = 17) -> PreviewMesh:
    """A bolt of fabric on a rack: a spiral wound around the X axis whose outer end hangs down toward the viewer.

    The loose end leaves the roll at its front (+Z) so the outer face of the roll and of the hanging length both
    face the camera (viewers that ignore doubleSided, such as three.js, still show them). v follows the fabric's
    length (arc length, so a texel keeps its size on every turn), u its width.
    """
    count = int(turns * segments_per_turn) + 1
    t = np.linspace(0.0, turns * 2 * np.pi, count)
    radius = core_radius + thickness * t / (2 * np.pi)
    psi = t - turns * 2 * np.pi + np.pi / 2  # angle from +Y; the outer end sits at the front (+Z)
    centre_y = tail + float(radius[-1]) + 0.02  # the hem hangs 2 cm above the ground
    spiral = np.stack([centre_y + radius * np.cos(psi), radius * np.sin(psi)], 1)  # (y, z)
    step = 2 * np.pi * float(radius[-1]) / segments_per_turn
    steps = max(2, int(np.ceil(tail / step)))
    hang = np.stack([spiral[-1, 0] - np.linspace(0.0, tail, steps + 1)[1:], np.full(steps, spiral[-1, 1])], 1)
    path = np.concatenate([spiral, hang])  # (P, 2) in (y, z), from the core outward
    xs = np.linspace(-width / 2, width / 2, across)
    points = np.empty((across, len(path), 3))
    points[..., 0] = xs[:, None]
    points[..., 1] = path[None, :, 0]
    points[..., 2] = path[None, :, 1]
    s = _arc_length(points, axis=1)
    length = float(s[0, -1])
    # u across the width (+X), v from the hem up into the roll: on the hanging length the texture's +X is world +X
    # and its +Y world +Y, the same tangent frame as the plane.
    u = np.broadcast_to(((xs + width / 2) / width)[:, None], s.shape)
    v = 1.0 - s / length
    uv = np.stack([u.ravel(), v.ravel()], 1)
    return _finish("roll", points.reshape(-1, 3), _grid_faces(across, len(path)), uv, (width, length))


def build_preview(shape: str, physical_size: tuple[float, float]) -> PreviewMesh:
    """The preview mesh named `shape` for a material of `physical_size` = (width, height) metres."""
    if shape == "plane":
        return plane(*physical_size)
    if shape == "sphere":
        return uv_sphere()
    if shape == "cloth":
        return draped_cloth()
    if shape == "roll":
        return fabric_roll()
    raise InputError(f"unknown preview geometry {shape!r}; choose one of {', '.join(SHAPES)}")


def st_scale(mesh: PreviewMesh, physical_size: tuple[float, float]) -> tuple[float, float]:
    """UsdTransform2d scale so one texel covers its real size: metres per UV unit over the texture's size in metres.

    1:1 on the plane (its UVs already span the scan); larger on shapes bigger than the scan, where the texture repeats.
    """
    return mesh.uv_extent[0] / physical_size[0], mesh.uv_extent[1] / physical_size[1]
