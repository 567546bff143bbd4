"""3D scene meshes: a site extruded to buildings with heights on a ground plane; mesh I/O.

:func:`extrude_site` turns a :class:`~planner.site.model.Site` into a :class:`SceneMesh`: every
building footprint (holes included) becomes a prism from the ground (z = 0) to its
``building_heights_m``, every obstacle a prism to its ``obstacle_heights_m``, and a flat
ground rectangle covers the boundary and all buildings, grown by ``ground_margin_m``. Building
bottoms are left out (they lie on the ground and no ray can reach them).

Coordinates. A mesh keeps its vertices relative to a **local origin** (``vertices`` =
site-CRS coordinates minus ``origin``, metres), so that UTM-sized numbers (5.6e6 m) never go
through float32 (about 0.5 m resolution there) in ray casting, GPU display or GLB files.
``vertices_crs`` gives the CRS coordinates back in float64. The default origin is the centre of
the site boundary's bounding box rounded to whole metres, with z = 0.

Every triangle carries a *kind* (:data:`KIND_NAMES`: ground, wall, roof, obstacle, closure,
other) and a *part* (the index of the building or obstacle it belongs to, -1 for the ground);
the scanner simulation uses the kind for its incidence cut-offs and writes both per point.

Files. :func:`export_mesh` writes PLY (binary, float64 CRS coordinates, per-face kind and
colour, ``comment crs`` / ``comment origin`` header lines) or GLB (glTF 2.0, local coordinates
turned to glTF's y-up convention, the CRS and origin stored in the scene's ``extras``), and
OBJ/STL/OFF through trimesh (local coordinates). :func:`load_mesh` reads them back.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon, box

from planner.errors import InputFileError, InputNotFoundError, ParameterError, SiteGeometryError

KIND_GROUND = 0
KIND_WALL = 1
KIND_ROOF = 2
KIND_OBSTACLE = 3
KIND_CLOSURE = 4
KIND_OTHER = 5
#: Names of the face kinds, indexed by kind code.
KIND_NAMES: tuple[str, ...] = ("ground", "wall", "roof", "obstacle", "closure", "other")
#: RGB (0-255) per kind, used for PLY/GLB face colours.
KIND_COLOURS: NDArray[np.uint8] = np.array(
    [
        [150, 150, 140],
        [225, 215, 195],
        [180, 80, 60],
        [90, 90, 100],
        [200, 200, 230],
        [160, 160, 160],
    ],
    dtype=np.uint8,
)
#: Rotation taking z-up (planner) to y-up (glTF) coordinates: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP: NDArray[np.float64] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True, slots=True, eq=False)
class SceneMesh:
    """A triangle mesh with per-face kinds and parts, in a CRS with a local origin.

    Attributes
    ----------
    vertices : ndarray, shape (n, 3), float64
        Vertex coordinates relative to ``origin``, metres.
    faces : ndarray, shape (m, 3), int64
        Vertex indices of each triangle (counter-clockwise seen from outside).
    face_kind : ndarray, shape (m,), int8
        Kind code per triangle (index into :data:`KIND_NAMES`).
    face_part : ndarray, shape (m,), int64
        Index into ``part_names`` per triangle (-1: ground / no part).
    part_names : tuple of str
        Names of the buildings/obstacles (parts).
    origin : ndarray, shape (3,), float64
        CRS coordinates of the local origin, metres.
    crs : str or None
        Horizontal CRS of ``vertices + origin`` (e.g. ``"EPSG:32632"``), None if unknown.
    vertical_crs : str or None
        Height reference when known (e.g. ``"EPSG:7837"``, DHHN2016), else None.
    name : str
        Short human name.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    face_kind: NDArray[np.int8]
    face_part: NDArray[np.int64]
    part_names: tuple[str, ...]
    origin: NDArray[np.float64]
    crs: str | None
    vertical_crs: str | None = None
    name: str = "scene"

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ParameterError(f"Mesh vertices must have shape (n, 3), got {v.shape}.")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ParameterError(f"Mesh faces must have shape (m, 3), got {f.shape}.")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ParameterError("Mesh faces refer to vertices that do not exist.")
        kind = np.ascontiguousarray(self.face_kind, dtype=np.int8)
        part = np.ascontiguousarray(self.face_part, dtype=np.int64)
        if kind.shape != (len(f),) or part.shape != (len(f),):
            raise ParameterError("face_kind and face_part need one value per face.")
        origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "face_kind", kind)
        object.__setattr__(self, "face_part", part)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "part_names", tuple(self.part_names))

    @property
    def vertices_crs(self) -> NDArray[np.float64]:
        """Vertex coordinates in the CRS (``vertices + origin``), shape (n, 3), float64."""
        return self.vertices + self.origin

    @property
    def face_normals(self) -> NDArray[np.float64]:
        """Unit normal per triangle, shape (m, 3) (zero for degenerate triangles)."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1)
        return n / np.where(norm > 0, norm, 1.0)[:, None]

    @property
    def face_areas(self) -> NDArray[np.float64]:
        """Area per triangle, shape (m,), square metres."""
        tri = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def area_by_kind(self) -> dict[str, float]:
        """Total triangle area per kind name, square metres (kinds with no face are omitted)."""
        areas = np.bincount(self.face_kind, weights=self.face_areas, minlength=len(KIND_NAMES))
        return {KIND_NAMES[k]: float(a) for k, a in enumerate(areas) if np.any(self.face_kind == k)}

    def bounds_crs(self) -> NDArray[np.float64]:
        """Axis-aligned bounds in the CRS, shape (2, 3): ``[min xyz, max xyz]``."""
        if len(self.vertices) == 0:
            return np.zeros((2, 3))
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)]) + self.origin

    def select(self, kinds: Sequence[int]) -> SceneMesh:
        """The faces of the given kind codes only (vertices are kept, unused ones included)."""
        keep = np.isin(self.face_kind, np.asarray(kinds, dtype=np.int8))
        return SceneMesh(
            self.vertices,
            self.faces[keep],
            self.face_kind[keep],
            self.face_part[keep],
            self.part_names,
            self.origin,
            self.crs,
            self.vertical_crs,
            self.name,
        )

    def with_origin(self, origin: NDArray[np.float64]) -> SceneMesh:
        """The same mesh expressed relative to another origin (CRS coordinates, metres)."""
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        return SceneMesh(
            self.vertices + (self.origin - origin),
            self.faces,
            self.face_kind,
            self.face_part,
            self.part_names,
            origin,
            self.crs,
            self.vertical_crs,
            self.name,
        )

    def to_crs(self, crs: str) -> SceneMesh:
        """Reproject the vertices horizontally to ``crs`` (heights unchanged).

        Raises
        ------
        CRSError
            This mesh has no CRS, or ``crs`` is unknown.
        """
        import pyproj

        from planner.errors import CRSError

        if self.crs is None:
            raise CRSError(
                "The mesh has no CRS, so it cannot be reprojected; give its CRS explicitly."
            )
        if _same_crs(self.crs, crs):
            return self
        try:
            tr = pyproj.Transformer.from_crs(self.crs, crs, always_xy=True)
        except pyproj.exceptions.CRSError as exc:
            raise CRSError(f"Cannot transform from {self.crs!r} to {crs!r}: {exc}.") from None
        v = self.vertices_crs
        x, y = tr.transform(v[:, 0], v[:, 1])
        xyz = np.stack([x, y, v[:, 2]], axis=1)
        origin = _round_origin(xyz)
        return SceneMesh(
            xyz - origin,
            self.faces,
            self.face_kind,
            self.face_part,
            self.part_names,
            origin,
            crs,
            self.vertical_crs,
            self.name,
        )

    def to_trimesh(self, *, local: bool = True) -> Any:
        """A ``trimesh.Trimesh`` (local coordinates unless ``local=False``), face-coloured."""
        import trimesh

        verts = self.vertices if local else self.vertices_crs
        rgb = KIND_COLOURS[np.clip(self.face_kind, 0, len(KIND_NAMES) - 1)]
        rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(vertices=verts, faces=self.faces, face_colors=rgba, process=False)


def _same_crs(a: str, b: str) -> bool:
    return a.strip().upper() == b.strip().upper()


def _round_origin(xyz: NDArray[np.float64]) -> NDArray[np.float64]:
    if len(xyz) == 0:
        return np.zeros(3)
    centre = 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))
    return np.array([np.round(centre[0]), np.round(centre[1]), 0.0])


def concatenate_meshes(meshes: Sequence[SceneMesh]) -> SceneMesh:
    """Join meshes that share a CRS into one (the first one's origin; parts renumbered)."""
    if not meshes:
        raise ParameterError("Nothing to concatenate: give at least one mesh.")
    first = meshes[0]
    verts: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []
    kinds: list[NDArray[np.int8]] = []
    parts: list[NDArray[np.int64]] = []
    names: list[str] = []
    nv = 0
    for m in meshes:
        if (m.crs or "") != (first.crs or ""):
            raise ParameterError(
                f"Cannot join meshes in different CRS ({first.crs!r} and {m.crs!r}); reproject "
                "one with SceneMesh.to_crs first."
            )
        verts.append(m.vertices + (m.origin - first.origin))
        faces.append(m.faces + nv)
        kinds.append(m.face_kind)
        parts.append(np.where(m.face_part >= 0, m.face_part + len(names), -1))
        names.extend(m.part_names)
        nv += len(m.vertices)
    return SceneMesh(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(kinds),
        np.concatenate(parts),
        tuple(names),
        first.origin,
        first.crs,
        first.vertical_crs,
        first.name,
    )


def _prism(
    poly: Polygon, height: float, side_kind: int, top_kind: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int8]]:
    """Vertices, faces and face kinds of one extruded footprint (bottom faces dropped)."""
    import trimesh

    mesh = trimesh.creation.extrude_polygon(poly, float(height))
    normals = mesh.face_normals
    keep = normals[:, 2] > -0.5  # drop the bottom (it lies on the ground)
    kind = np.where(normals[keep, 2] > 0.5, top_kind, side_kind).astype(np.int8)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces[keep]), kind


def extrude_site(
    site: Any,
    *,
    ground: bool = True,
    ground_margin_m: float = 50.0,
    origin: Sequence[float] | NDArray[np.float64] | None = None,
) -> SceneMesh:
    """Extrude a site's buildings and obstacles to their heights on a flat ground plane.

    Parameters
    ----------
    site : planner.site.model.Site
        Buildings (``buildings``, ``building_heights_m``) and obstacles (``obstacles``,
        ``obstacle_heights_m``) in the site's metric CRS.
    ground : bool
        Add the ground rectangle at z = 0 (kind ``ground``).
    ground_margin_m : float
        How far the ground extends beyond the boundary and every building, metres (>= 0).
        The default reaches the paper's 50 m scanner range from the boundary.
    origin : (x, y) or (x, y, z), optional
        Local origin in site-CRS metres; default the boundary's bounding-box centre rounded
        to whole metres, z = 0.

    Returns
    -------
    SceneMesh
        Faces of kind wall/roof (buildings), obstacle (obstacle sides and tops) and ground;
        ``face_part`` indexes ``part_names`` = building names then obstacle names.

    Raises
    ------
    ParameterError
        ``ground_margin_m`` negative, or an ``origin`` of the wrong length.
    SiteGeometryError
        A building or obstacle height is not a positive number.
    """
    if not np.isfinite(ground_margin_m) or ground_margin_m < 0:
        raise ParameterError(f"ground_margin_m must be >= 0 m, got {ground_margin_m}.")
    if origin is None:
        minx, miny, maxx, maxy = site.boundary.bounds
        o = np.array([np.round(0.5 * (minx + maxx)), np.round(0.5 * (miny + maxy)), 0.0])
    else:
        o = np.asarray(origin, dtype=np.float64).ravel()
        if o.shape not in ((2,), (3,)):
            raise ParameterError(f"origin must be (x, y) or (x, y, z), got {o.shape[0]} values.")
        o = np.concatenate([o, [0.0]])[:3] if o.shape == (2,) else o
    shift = o[:2]

    def local(poly: Polygon) -> Polygon:
        return shapely.transform(poly, lambda c: c - shift)

    verts: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []
    kinds: list[NDArray[np.int8]] = []
    parts: list[NDArray[np.int64]] = []
    names: list[str] = []
    nv = 0
    groups = (
        (site.buildings, site.building_heights_m, KIND_WALL, KIND_ROOF, "building"),
        (site.obstacles, site.obstacle_heights_m, KIND_OBSTACLE, KIND_OBSTACLE, "obstacle"),
    )
    for polys, heights, side_kind, top_kind, label in groups:
        heights = np.asarray(heights, dtype=np.float64)
        bad = ~(np.isfinite(heights) & (heights > 0))
        if bad.any():
            raise SiteGeometryError(
                f"{int(bad.sum())} {label} height(s) are not positive numbers (e.g. "
                f"{heights[bad][0]}); give every {label} a height_m > 0."
            )
        for poly, h in zip(polys, heights, strict=True):
            v, f, k = _prism(local(poly), h, side_kind, top_kind)
            part = len(names)
            names.append(f"{label} {part if label == 'building' else part - len(site.buildings)}")
            verts.append(v)
            faces.append(f + nv)
            kinds.append(k)
            parts.append(np.full(len(f), part, dtype=np.int64))
            nv += len(v)
    if ground:
        geoms = [site.boundary, *site.buildings, *site.obstacles]
        minx, miny, maxx, maxy = shapely.total_bounds(np.array(geoms, dtype=object))
        g = box(minx, miny, maxx, maxy).buffer(ground_margin_m, join_style="mitre")
        gx0, gy0, gx1, gy1 = np.asarray(g.bounds) - np.concatenate([shift, shift])
        verts.append(np.array([[gx0, gy0, 0.0], [gx1, gy0, 0.0], [gx1, gy1, 0.0], [gx0, gy1, 0.0]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64) + nv)
        kinds.append(np.full(2, KIND_GROUND, dtype=np.int8))
        parts.append(np.full(2, -1, dtype=np.int64))
        nv += 4
    if not faces:
        raise SiteGeometryError("The site has nothing to extrude (no building, no ground).")
    return SceneMesh(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(kinds),
        np.concatenate(parts),
        tuple(names),
        o,
        site.crs,
        None,
        getattr(site, "name", "site"),
    )


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------

#: Suffixes :func:`export_mesh` writes and :func:`load_mesh` reads.
MESH_SUFFIXES = (".ply", ".glb", ".gltf", ".obj", ".stl", ".off")


def export_mesh(mesh: SceneMesh, path: str | Path) -> Path:
    """Write a mesh: PLY (CRS coordinates, float64) or GLB (local, y-up); OBJ/STL/OFF (local).

    Returns
    -------
    Path
        The file written.
    """
    from planner._files import write_bytes, write_with
    from planner.rehearsal.ply import write_ply

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES or suffix == ".gltf":
        raise InputFileError(
            f"Cannot write mesh {str(path)!r}: use .ply, .glb, .obj, .stl or .off."
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".ply":
        v = mesh.vertices_crs
        rgb = KIND_COLOURS[np.clip(mesh.face_kind, 0, len(KIND_NAMES) - 1)]
        comments = ["generated by planner (scan-planning workbench)"]
        if mesh.crs:
            comments.append(f"crs {mesh.crs}")
        if mesh.vertical_crs:
            comments.append(f"vertical_crs {mesh.vertical_crs}")
        comments.append("origin {:.3f} {:.3f} {:.3f}".format(*mesh.origin))
        comments.append("kinds " + " ".join(KIND_NAMES))
        write_ply(
            path,
            {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]},
            faces=mesh.faces,
            face_fields={
                "kind": mesh.face_kind.astype(np.uint8),
                "part": mesh.face_part.astype(np.int32),
                "red": rgb[:, 0],
                "green": rgb[:, 1],
                "blue": rgb[:, 2],
            },
            comments=tuple(comments),
        )
        return path
    import trimesh

    tm = mesh.to_trimesh(local=True)
    if suffix == ".glb":
        tm.vertices = (Z_UP_TO_Y_UP @ np.asarray(tm.vertices).T).T
        scene = trimesh.Scene(tm)
        scene.metadata["scanplan"] = {
            "crs": mesh.crs,
            "vertical_crs": mesh.vertical_crs,
            "origin": [float(c) for c in mesh.origin],
            "up": "y (glTF); planner coordinates are (x, -z, y) of the file's (x, y, z)",
            "face_kind": mesh.face_kind.tolist(),
            "face_part": mesh.face_part.tolist(),
            "part_names": list(mesh.part_names),
        }
        return write_bytes(path, trimesh.exchange.gltf.export_glb(scene), what="GLB file")
    # Atomic (planner._files): trimesh picks the format from the temporary file's suffix.
    return write_with(path, lambda tmp: tm.export(str(tmp)), what="mesh file")


def load_mesh(path: str | Path, *, crs: str | None = None) -> SceneMesh:
    """Read a triangle mesh (PLY, GLB/glTF, OBJ, STL, OFF).

    PLY and GLB written by :func:`export_mesh` come back with their CRS, origin, kinds and
    parts. Other files are taken as they are: coordinates in ``crs`` (if given), every face of
    kind ``other``; GLB/glTF without planner metadata are turned from y-up to z-up.

    Raises
    ------
    InputNotFoundError, InputFileError
    """
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"Mesh file {str(path)!r} does not exist. Check the path.")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputFileError(
            f"Cannot read mesh {str(path)!r}: use one of {', '.join(MESH_SUFFIXES)}."
        )
    if suffix == ".ply":
        return _load_ply_mesh(path, crs)
    return _load_trimesh(path, suffix, crs)


def _load_ply_mesh(path: Path, crs: str | None) -> SceneMesh:
    """A PLY mesh; the CRS, vertical CRS, kinds and parts of :func:`export_mesh` come back."""
    from planner.rehearsal.ply import read_ply

    elements, comments = read_ply(path)
    face = elements.get("face", {})
    idx = face.get("vertex_indices", face.get("vertex_index"))
    if idx is None or len(idx) == 0:
        raise InputFileError(f"{str(path)!r} has no faces: it is a point cloud, not a mesh.")
    idx = _triangulate_faces(idx)
    v = elements["vertex"]
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    meta = _ply_meta(comments)
    n = len(idx)
    kind = face.get("kind")
    part = face.get("part")
    if kind is None or len(kind) != n:
        kind = np.full(n, KIND_OTHER, dtype=np.int8)
    if part is None or len(part) != n:
        part = np.full(n, -1, dtype=np.int64)
    origin = _round_origin(xyz)
    nparts = int(part.max()) + 1 if len(part) else 0
    return SceneMesh(
        xyz - origin,
        idx,
        kind,
        part,
        tuple(f"part {i}" for i in range(nparts)),
        origin,
        meta.get("crs", crs),
        meta.get("vertical_crs"),
        path.stem,
    )


def _load_trimesh(path: Path, suffix: str, crs: str | None) -> SceneMesh:
    """GLB/glTF (with the planner's metadata when :func:`export_mesh` wrote it), OBJ, STL, OFF."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:
        raise InputFileError(f"trimesh cannot read {str(path)!r}: {exc}.") from None
    glb_meta: dict[str, Any] | None = (
        (loaded.metadata or {}).get("scanplan") if hasattr(loaded, "metadata") else None
    )
    geoms = loaded.dump(concatenate=False) if hasattr(loaded, "dump") else [loaded]
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh)]
    if not meshes:
        raise InputFileError(f"{str(path)!r} holds no triangle mesh.")
    # trimesh annotates concatenate() as any Geometry; joining Trimesh objects gives a Trimesh
    tm = cast("trimesh.Trimesh", trimesh.util.concatenate(meshes)) if len(meshes) > 1 else meshes[0]
    verts = np.asarray(tm.vertices, dtype=np.float64)
    faces = np.asarray(tm.faces, dtype=np.int64)
    if suffix in (".glb", ".gltf"):
        verts = verts @ Z_UP_TO_Y_UP  # inverse of the export rotation (orthonormal)
    if glb_meta:
        # GLB export splits vertices per face colour; faces keep their order.
        kinds = np.asarray(glb_meta.get("face_kind", []), dtype=np.int8)
        parts = np.asarray(glb_meta.get("face_part", []), dtype=np.int64)
        if len(kinds) != len(faces):
            kinds = np.full(len(faces), KIND_OTHER, dtype=np.int8)
            parts = np.full(len(faces), -1, dtype=np.int64)
        return SceneMesh(
            verts,
            faces,
            kinds,
            parts,
            tuple(glb_meta.get("part_names", ())),
            np.asarray(glb_meta.get("origin", [0, 0, 0]), dtype=np.float64),
            glb_meta.get("crs") or crs,
            glb_meta.get("vertical_crs"),
            path.stem,
        )
    return SceneMesh(
        verts,
        faces,
        np.full(len(faces), KIND_OTHER, np.int8),
        np.full(len(faces), -1),
        (),
        np.zeros(3),
        crs,
        None,
        path.stem,
    )


def _triangulate_faces(idx: NDArray[Any]) -> NDArray[np.int64]:
    """Triangle fans for polygon faces (object arrays of varying length) or (m, k) arrays."""
    if idx.dtype != object:
        idx = np.asarray(idx, dtype=np.int64)
        if idx.shape[1] == 3:
            return idx
        k = idx.shape[1]
        fans = [np.stack([idx[:, 0], idx[:, i], idx[:, i + 1]], axis=1) for i in range(1, k - 1)]
        return np.concatenate(fans)
    tris = [
        np.stack([np.full(len(f) - 2, f[0]), f[1:-1], f[2:]], axis=1) for f in idx if len(f) >= 3
    ]
    return np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)


def _ply_meta(comments: list[str]) -> dict[str, str]:
    meta = {}
    for c in comments:
        m = re.match(r"^\s*(crs|vertical_crs)\s+(\S+)\s*$", c)
        if m:
            meta[m.group(1)] = m.group(2)
    return meta
