"""Author the sample sites (run: ``python sample_sites/make_samples.py``).

The shipped ``.geojson`` files are the product of this script; it is kept so that anyone can see
(and change) exactly how they were drawn. Geometry is drawn in local metres, then placed at a
UTM origin and written as WGS84 (RFC 7946) with 7 decimals (about 1 cm).
"""

from __future__ import annotations

import json
from pathlib import Path

import pyproj
import shapely
from shapely.geometry import Polygon, box, mapping

HERE = Path(__file__).resolve().parent


def _write(name: str, title: str, epsg: int, origin: tuple[float, float], feats: list) -> None:
    tr = pyproj.Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    out = []
    for kind, geom, props in feats:
        g = shapely.transform(
            geom,
            lambda c: __import__("numpy").stack(
                tr.transform(c[:, 0] + origin[0], c[:, 1] + origin[1]), axis=1
            ),
        )
        g = shapely.set_precision(g, 1e-7)
        out.append(
            {"type": "Feature", "properties": {"kind": kind, **props}, "geometry": mapping(g)}
        )
    fc = {"type": "FeatureCollection", "name": title, "features": out}
    (HERE / f"{name}.geojson").write_text(json.dumps(fc, indent=1) + "\n")


def campus() -> None:
    """Two buildings (one an L of two touching wings) around a semi-open courtyard."""
    north = box(-10, 40, 80, 55).union(box(28, 36, 36, 40)).difference(box(50, 40, 66, 43))
    east = box(70, -10, 85, 40).union(box(66, 10, 70, 18))
    west = box(-15, -5, 0, 30).difference(box(-3, 8, 0, 22))
    pillars_n = [box(x, 40.0, x + 0.6, 40.6) for x in (53.2, 57.7, 62.2)]
    pillars_w = [box(-0.6, y, 0.0, y + 0.6) for y in (11.7, 17.7)]
    boundary = box(-5, 0, 75, 45)  # reaches into the buildings so the facades lie inside
    feats = [
        ("building", north, {"name": "north wing (portico, stair tower)", "height_m": 18.0}),
        ("building", east, {"name": "east wing (bay)", "height_m": 15.0}),
        ("building", west, {"name": "west building (portico)", "height_m": 12.0}),
        *[
            ("obstacle", p, {"name": f"pillar {i}", "height_m": 4.0})
            for i, p in enumerate(pillars_n + pillars_w)
        ],
        ("boundary", boundary, {"name": "courtyard"}),
    ]
    _write(
        "campus",
        "Campus courtyard (modelled on the paper's scene)",
        32632,
        (365200.0, 5621000.0),
        feats,
    )


def square() -> None:
    """One 20 m x 20 m building in open space (the teaching case)."""
    feats = [("building", box(-10, -10, 10, 10), {"name": "square", "height_m": 10.0})]
    _write("square", "One square building", 32632, (366000.0, 5622000.0), feats)


def block() -> None:
    """A town block of 14 buildings: streets, a closed courtyard, touching houses."""
    feats = []
    k = 0
    for i in range(4):
        for j in range(3):
            x0, y0 = i * 37.0, j * 30.0
            if (i, j) == (1, 1):
                ring = box(x0, y0, x0 + 25, y0 + 18).difference(
                    box(x0 + 7, y0 + 5, x0 + 18, y0 + 13)
                )
                feats.append(("building", ring, {"name": "courtyard house", "height_m": 16.0}))
            elif (i, j) == (2, 0):
                feats.append(
                    (
                        "building",
                        box(x0, y0, x0 + 12, y0 + 18),
                        {"name": "terrace A", "height_m": 9.0},
                    )
                )
                feats.append(
                    (
                        "building",
                        box(x0 + 12, y0, x0 + 25, y0 + 18),
                        {"name": "terrace B", "height_m": 12.0},
                    )
                )
                k += 1
            elif (i, j) == (3, 2):
                poly = Polygon(
                    [(x0, y0), (x0 + 25, y0), (x0 + 25, y0 + 18), (x0 + 10, y0 + 18), (x0, y0 + 8)]
                )
                feats.append(("building", poly, {"name": "corner house", "height_m": 14.0}))
            else:
                feats.append(
                    (
                        "building",
                        box(x0, y0, x0 + 25, y0 + 18),
                        {"name": f"house {k}", "height_m": 8.0 + 2 * (k % 4)},
                    )
                )
            k += 1
    feats.append(("obstacle", box(60, 22, 63, 25), {"name": "kiosk", "height_m": 3.0}))
    feats.append(("restricted", box(100, 20, 108, 28), {"name": "construction site"}))
    feats.append(("boundary", box(-12, -12, 148, 100), {"name": "block"}))
    _write("block", "Town block", 32632, (356000.0, 5645000.0), feats)


if __name__ == "__main__":
    campus()
    square()
    block()
