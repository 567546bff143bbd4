"""City models: CityGML (1.0/2.0/3.0) and CityJSON buildings to a triangle mesh, with CRS.

:func:`load_city_model` reads every building (``bldg:Building`` and its ``BuildingPart``\\ s;
CityJSON ``Building`` / ``BuildingPart`` objects) at one level of detail (default LoD2) and
returns a :class:`planner.rehearsal.mesh3d.SceneMesh`: triangles of kind wall, roof, ground,
closure or
other (the thematic surface each polygon belongs to), ``face_part`` indexing the buildings
(``part_names`` are their ids), vertices relative to a rounded local origin, and the CRS.

CityGML. Polygons are taken from ``gml:Polygon`` elements under an element whose name starts
with ``lod<N>`` (``lod2MultiSurface``, ``lod2Solid``, ...), each polygon once (a solid that
refers to the thematic surfaces' polygons by ``xlink:href`` adds nothing). Rings are
``gml:posList`` or ``gml:pos`` lists, with holes (``gml:interior``). Each planar polygon is
projected on its dominant plane and triangulated with earcut; triangles are wound so that their
normal agrees with the ring's orientation (outward for valid CityGML).

CRS. Read from the first ``srsName`` in the file: ``EPSG:25833``, OGC URNs and URLs (also
compound ones, e.g. ``urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::7837``) and the German AdV URNs
(``urn:adv:crs:ETRS89_UTM32*DE_DHHN2016_NH`` -> EPSG:25832 with heights in EPSG:7837). A
compound CRS is split into its horizontal and vertical parts. CityJSON: the metadata's
``referenceSystem``. ``crs=`` supplies it when the file has none (the cjio test files).
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import CRSError, SiteFileError, SiteNotFoundError
from planner.rehearsal.mesh3d import (
    KIND_CLOSURE,
    KIND_GROUND,
    KIND_OTHER,
    KIND_ROOF,
    KIND_WALL,
    SceneMesh,
)

#: Thematic surface names -> face kind.
SURFACE_KINDS = {
    "WallSurface": KIND_WALL,
    "OuterWallSurface": KIND_WALL,
    "RoofSurface": KIND_ROOF,
    "OuterCeilingSurface": KIND_ROOF,
    "GroundSurface": KIND_GROUND,
    "OuterFloorSurface": KIND_GROUND,
    "ClosureSurface": KIND_CLOSURE,
}
#: AdV (German surveying authorities) horizontal CRS names -> EPSG.
ADV_HORIZONTAL = {
    "ETRS89_UTM32": "EPSG:25832",
    "ETRS89_UTM33": "EPSG:25833",
    "DE_DHDN_3GK2": "EPSG:31466",
    "DE_DHDN_3GK3": "EPSG:31467",
    "DE_DHDN_3GK4": "EPSG:31468",
    "DE_DHDN_3GK5": "EPSG:31469",
}
#: AdV height systems -> EPSG.
ADV_VERTICAL = {"DE_DHHN2016_NH": "EPSG:7837", "DE_DHHN92_NH": "EPSG:5783"}
_BUILDING_TYPES = ("Building", "BuildingPart")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def parse_crs(srs_name: str | None) -> tuple[str | None, str | None]:
    """Horizontal and vertical CRS (``"EPSG:n"`` strings) of a CityGML/CityJSON CRS name.

    Returns ``(None, None)`` for an empty name; raises :class:`CRSError` for a name that is
    given but not understood.
    """
    if not srs_name:
        return None, None
    text = srs_name.strip()
    m = re.match(r"^urn:adv:crs:([A-Za-z0-9_]+)(?:\*([A-Za-z0-9_]+))?", text)
    if m:
        hor = ADV_HORIZONTAL.get(m.group(1))
        if hor is None:
            raise CRSError(
                f"Unknown AdV CRS {m.group(1)!r} in srsName {text!r}; pass crs='EPSG:...'."
            )
        return hor, ADV_VERTICAL.get(m.group(2) or "")
    codes = re.findall(r"EPSG(?:/\d+(?:\.\d+)?/|:+|::)(\d+)", text, flags=re.IGNORECASE)
    if not codes:
        raise CRSError(f"Cannot read the CRS name {text!r}; pass crs='EPSG:...' explicitly.")
    import pyproj

    hor = f"EPSG:{codes[0]}"
    ver = f"EPSG:{codes[1]}" if len(codes) > 1 else None
    try:
        c = pyproj.CRS.from_user_input(hor)
    except pyproj.exceptions.CRSError:
        raise CRSError(f"Unknown CRS {hor!r} (from {text!r}).") from None
    if c.is_compound and c.sub_crs_list:
        subs = c.sub_crs_list
        h = subs[0].to_epsg()
        v = subs[1].to_epsg() if len(subs) > 1 else None
        return (f"EPSG:{h}" if h else hor), (f"EPSG:{v}" if v else ver)
    return hor, ver


def triangulate_polygon(rings: list[NDArray[np.float64]]) -> NDArray[np.int64]:
    """Triangles of one planar 3D polygon with holes.

    Parameters
    ----------
    rings : list of ndarray, each shape (n_i, 3)
        Exterior ring first, then holes; no repeated closing vertex.

    Returns
    -------
    ndarray, shape (t, 3), int64
        Indices into the concatenated ring vertices, wound like the exterior ring (normal by
        Newell's method). Empty for degenerate polygons.
    """
    import mapbox_earcut

    pts = np.concatenate(rings)
    ext = rings[0]
    if len(ext) < 3:
        return np.zeros((0, 3), np.int64)
    nxt = np.roll(ext, -1, axis=0)
    normal = np.array(
        [
            np.sum((ext[:, 1] - nxt[:, 1]) * (ext[:, 2] + nxt[:, 2])),
            np.sum((ext[:, 2] - nxt[:, 2]) * (ext[:, 0] + nxt[:, 0])),
            np.sum((ext[:, 0] - nxt[:, 0]) * (ext[:, 1] + nxt[:, 1])),
        ]
    )
    norm = float(np.linalg.norm(normal))
    if norm < 1e-12:
        return np.zeros((0, 3), np.int64)
    normal /= norm
    drop = int(np.argmax(np.abs(normal)))
    keep = [i for i in range(3) if i != drop]
    uv = pts[:, keep] - pts[:, keep].mean(axis=0)
    ends = np.cumsum([len(r) for r in rings]).astype(np.uint32)
    tri = np.asarray(mapbox_earcut.triangulate_float64(uv, ends), dtype=np.int64).reshape(-1, 3)
    if len(tri) == 0:
        return tri
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    flip = np.cross(b - a, c - a) @ normal < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri


class _MeshBuilder:
    """Accumulates triangulated polygons (vertices in CRS coordinates, float64)."""

    def __init__(self) -> None:
        self.verts: list[NDArray[np.float64]] = []
        self.faces: list[NDArray[np.int64]] = []
        self.kinds: list[NDArray[np.int8]] = []
        self.parts: list[NDArray[np.int64]] = []
        self.nv = 0

    def add(self, rings: list[NDArray[np.float64]], kind: int, part: int) -> None:
        tri = triangulate_polygon(rings)
        if len(tri) == 0:
            return
        pts = np.concatenate(rings)
        self.verts.append(pts)
        self.faces.append(tri + self.nv)
        self.kinds.append(np.full(len(tri), kind, np.int8))
        self.parts.append(np.full(len(tri), part, np.int64))
        self.nv += len(pts)

    def mesh(self, names: list[str], crs: str | None, vcrs: str | None, name: str) -> SceneMesh:
        if not self.faces:
            raise SiteFileError(f"{name!r}: no building polygon at the requested level of detail.")
        v = np.concatenate(self.verts)
        lo, hi = v.min(axis=0), v.max(axis=0)
        origin = np.array([np.round(0.5 * (lo[0] + hi[0])), np.round(0.5 * (lo[1] + hi[1])), 0.0])
        return SceneMesh(
            v - origin,
            np.concatenate(self.faces),
            np.concatenate(self.kinds),
            np.concatenate(self.parts),
            tuple(names),
            origin,
            crs,
            vcrs,
            name,
        )


def load_city_model(path: str | Path, *, lod: int = 2, crs: str | None = None) -> SceneMesh:
    """Read the buildings of a CityGML (``.gml``, ``.xml``) or CityJSON (``.json``) file.

    Parameters
    ----------
    path : str or Path
    lod : int
        Level of detail to read (0-4; CityJSON ``"2.2"`` counts as 2).
    crs : str, optional
        CRS to assume when the file states none, or to override it.

    Returns
    -------
    SceneMesh

    Raises
    ------
    SiteNotFoundError, SiteFileError, CRSError
    """
    path = Path(path)
    if not path.is_file():
        raise SiteNotFoundError(f"City model {str(path)!r} does not exist. Check the path.")
    head = path.open("rb").read(512).lstrip()
    if head.startswith(b"{"):
        return _load_cityjson(path, lod, crs)
    if head.startswith(b"<"):
        return _load_citygml(path, lod, crs)
    raise SiteFileError(f"{str(path)!r} is neither CityGML (XML) nor CityJSON.")


# --------------------------------------------------------------------------------------------
# CityGML
# --------------------------------------------------------------------------------------------


def _ring_coords(ring: ET.Element, dim: int) -> NDArray[np.float64]:
    pos_list = [e for e in ring.iter() if _local(e.tag) == "posList"]
    if pos_list:
        d = int(pos_list[0].get("srsDimension") or pos_list[0].get("dimension") or dim)
        vals = np.array((pos_list[0].text or "").split(), dtype=np.float64)
    else:
        pos = [e for e in ring.iter() if _local(e.tag) == "pos"]
        d = 3
        vals = np.array(" ".join(e.text or "" for e in pos).split(), dtype=np.float64)
    if d != 3 or len(vals) % 3:
        raise SiteFileError(f"A CityGML ring has {d}-D coordinates; 3-D are needed.")
    pts = vals.reshape(-1, 3)
    if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    return pts


def _polygon_rings(poly: ET.Element) -> list[NDArray[np.float64]]:
    rings = []
    for child in poly:
        name = _local(child.tag)
        if name in ("exterior", "interior", "outerBoundaryIs", "innerBoundaryIs"):
            for ring in child:
                if _local(ring.tag) == "LinearRing":
                    rings.append((name, _ring_coords(ring, 3)))
    ext = [r for n, r in rings if n in ("exterior", "outerBoundaryIs")]
    holes = [r for n, r in rings if n in ("interior", "innerBoundaryIs") and len(r) >= 3]
    return [ext[0], *holes] if ext and len(ext[0]) >= 3 else []


def _walk(
    elem: ET.Element, kind: int, in_lod: bool, lod_prefix: str
) -> Iterator[tuple[ET.Element, int, bool]]:
    """Polygons under ``elem`` with their thematic kind and whether they are at the LoD."""
    for child in elem:
        name = _local(child.tag)
        if name in _BUILDING_TYPES:
            continue  # parts are walked separately (their own part index)
        k = SURFACE_KINDS.get(name, kind)
        lod_here = in_lod or name.startswith(lod_prefix)
        if name == "Polygon":
            yield child, k, lod_here
            continue
        yield from _walk(child, k, lod_here, lod_prefix)


_XLINK_HREF = "{http://www.w3.org/1999/xlink}href"
_GML_IDS = ("{http://www.opengis.net/gml}id", "{http://www.opengis.net/gml/3.2}id")


def _gml_id(e: ET.Element) -> str | None:
    return e.get(_GML_IDS[0]) or e.get(_GML_IDS[1])


def _buildings(e: ET.Element) -> Iterator[ET.Element]:
    """Every bldg:Building / BuildingPart below ``e`` (parts after their building)."""
    for child in e:
        if _local(child.tag) in _BUILDING_TYPES:
            yield child
        yield from _buildings(child)


def _href_kinds(bld: ET.Element) -> dict[str, int]:
    """Thematic kinds of polygons referred to by xlink from a thematic surface."""
    href_kind: dict[str, int] = {}
    for surf in bld.iter():
        k = SURFACE_KINDS.get(_local(surf.tag))
        if k is None:
            continue
        for ref in surf.iter():
            h = ref.get(_XLINK_HREF)
            if h:
                href_kind[h.lstrip("#")] = k
    return href_kind


def _add_building(
    bld: ET.Element, part: int, builder: _MeshBuilder, seen: set[str], lod_prefix: str
) -> int:
    """Triangulate the building's polygons at the LoD into ``builder`` (each gml:id once).

    Returns the number of polygons at other LoDs (skipped).
    """
    href_kind = _href_kinds(bld)
    n_lod_other = 0
    for poly, kind, at_lod in _walk(bld, KIND_OTHER, False, lod_prefix):
        if not at_lod:
            n_lod_other += 1
            continue
        pid = _gml_id(poly)
        if pid is not None:
            if pid in seen:
                continue
            seen.add(pid)
            if kind == KIND_OTHER:
                kind = href_kind.get(pid, KIND_OTHER)
        rings = _polygon_rings(poly)
        if rings:
            builder.add(rings, kind, part)
    return n_lod_other


def _load_citygml(path: Path, lod: int, crs: str | None) -> SceneMesh:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SiteFileError(f"{str(path)!r} is not well-formed XML: {exc}.") from None
    srs = next((e.get("srsName") for e in root.iter() if e.get("srsName")), None)
    hor, ver = parse_crs(srs) if crs is None else (crs, None)
    builder = _MeshBuilder()
    names: list[str] = []
    seen: set[str] = set()
    n_lod_other = 0
    for bld in _buildings(root):
        part = len(names)
        names.append(_gml_id(bld) or f"building {part}")
        n_lod_other += _add_building(bld, part, builder, seen, f"lod{lod}")
    if not names:
        raise SiteFileError(f"{str(path)!r} holds no bldg:Building.")
    if not builder.faces and n_lod_other:
        raise SiteFileError(
            f"{str(path)!r} has building polygons, but none at LoD{lod}; try another lod."
        )
    return builder.mesh(names, hor, ver, path.stem)


# --------------------------------------------------------------------------------------------
# CityJSON
# --------------------------------------------------------------------------------------------


def _surfaces(boundaries: Any, gtype: str) -> Iterator[tuple[Any, tuple[int, ...]]]:
    """(surface, index path) pairs of a CityJSON geometry; a surface is a list of rings."""
    depth = {
        "MultiSurface": 0,
        "CompositeSurface": 0,
        "Solid": 1,
        "MultiSolid": 2,
        "CompositeSolid": 2,
    }.get(gtype)
    if depth is None:
        return

    def rec(node: Any, d: int, idx: tuple[int, ...]) -> Iterator[tuple[Any, tuple[int, ...]]]:
        for i, child in enumerate(node):
            if d == 0:
                yield child, (*idx, i)
            else:
                yield from rec(child, d - 1, (*idx, i))

    yield from rec(boundaries, depth, ())


def _semantic_kind(values: Any, types: list[int], idx: tuple[int, ...]) -> int:
    """The surface kind the CityJSON ``semantics.values`` array gives the surface at ``idx``."""
    if values is None or not types:
        return KIND_OTHER
    v: Any = values
    for i in idx:
        v = v[i] if isinstance(v, list) and i < len(v) else None
    return types[v] if isinstance(v, int) and 0 <= v < len(types) else KIND_OTHER


def _add_geometry(
    geom: dict[str, Any], verts: NDArray[np.float64], part: int, builder: _MeshBuilder
) -> None:
    """Triangulate one CityJSON geometry object into ``builder``, with its semantic kinds."""
    sem = geom.get("semantics") or {}
    types = [SURFACE_KINDS.get(s.get("type", ""), KIND_OTHER) for s in sem.get("surfaces", [])]
    values = sem.get("values")
    for surface, idx in _surfaces(geom.get("boundaries", []), geom.get("type", "")):
        rings = [verts[np.asarray(r, dtype=np.int64)] for r in surface if len(r) >= 3]
        if rings:
            builder.add(rings, _semantic_kind(values, types, idx), part)


def _load_cityjson(path: Path, lod: int, crs: str | None) -> SceneMesh:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SiteFileError(f"Cannot read CityJSON {str(path)!r}: {exc}.") from None
    if not isinstance(doc, dict) or doc.get("type") != "CityJSON":
        raise SiteFileError(f"{str(path)!r} is JSON but not CityJSON (type must be 'CityJSON').")
    verts = np.asarray(doc.get("vertices", []), dtype=np.float64).reshape(-1, 3)
    tr = doc.get("transform")
    if tr:
        verts = verts * np.asarray(tr["scale"], dtype=np.float64) + np.asarray(
            tr["translate"], dtype=np.float64
        )
    ref = (doc.get("metadata") or {}).get("referenceSystem")
    hor, ver = parse_crs(ref) if crs is None else (crs, None)
    builder = _MeshBuilder()
    names: list[str] = []
    lods_seen: set[str] = set()
    for oid, obj in (doc.get("CityObjects") or {}).items():
        if obj.get("type") not in _BUILDING_TYPES:
            continue
        part = len(names)
        names.append(str(oid))
        for geom in obj.get("geometry") or []:
            glod = str(geom.get("lod", ""))
            lods_seen.add(glod)
            if glod.split(".")[0] == str(lod):
                _add_geometry(geom, verts, part, builder)
    if not names:
        raise SiteFileError(f"{str(path)!r} holds no Building or BuildingPart.")
    if not builder.faces:
        raise SiteFileError(
            f"{str(path)!r} has no LoD{lod} building geometry (it has LoD "
            f"{', '.join(sorted(lods_seen)) or 'none'})."
        )
    return builder.mesh(names, hor, ver, path.stem)
