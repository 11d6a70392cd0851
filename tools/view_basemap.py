"""``--basemap FILE``: an MBTiles file of the site under the page's map, served by the page's own server (docs/view.md).

MBTiles 1.3 (an SQLite file: ``tiles(zoom_level, tile_column, tile_row, tile_data)``, ``metadata(name, value)``):
Web Mercator tiles (EPSG:3857), rows in TMS order (row 0 south) as the spec says, or XYZ (row 0 north) when the
metadata says ``scheme = xyz`` (some tools write it so). Tile images are PNG, JPEG or WebP (``format``; else sniffed
from the first tile's bytes). Nothing is fetched: the page asks its own server for ``tiles/Z/X/Y``.

:meth:`Basemap.layer` picks the deepest zoom level whose tiles over the scene's extent number at most
:data:`MAX_TILES` and places each tile in the page's ENU frame (its corners converted with pymap3d by the caller's
``to_enu``; Web Mercator's meridians are straight north, so a tile is an axis-aligned rectangle to within the
meridian convergence across a site, < 0.01° per km).
"""

from __future__ import annotations

import math
import sqlite3
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

MAX_TILES = 64
MARGIN = 0.5  # of the scene's span, each side
TYPES = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp"}


class BasemapError(ValueError):
    """An MBTiles file that cannot be used: names the file and why."""


def tile_xy(lat: float, lon: float, z: int) -> tuple[float, float]:
    """Web Mercator tile coordinates (XYZ, fractional; y from the north) of a point at zoom ``z``."""
    n = 2 ** z
    lat = max(min(lat, 85.05112878), -85.05112878)
    return (lon + 180.0) / 360.0 * n, (1.0 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2.0 * n


def tile_corner(x: int, y: int, z: int) -> tuple[float, float]:
    """(lat, lon) degrees of an XYZ tile's north-west corner."""
    n = 2 ** z
    return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * y / n)))), x / n * 360.0 - 180.0


def _sniff(data: bytes) -> str | None:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


class Basemap:
    """An open MBTiles file (read-only; one connection, a lock: the server's threads share it)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise BasemapError(f"{self.path}: no such file")
        try:
            self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, check_same_thread=False)
            meta = dict(self.db.execute("SELECT name, value FROM metadata").fetchall())
            zooms = [r[0] for r in self.db.execute("SELECT DISTINCT zoom_level FROM tiles ORDER BY zoom_level")]
            first = self.db.execute("SELECT tile_data FROM tiles LIMIT 1").fetchone()
        except sqlite3.DatabaseError as exc:
            raise BasemapError(f"{self.path}: not an MBTiles file ({exc})") from None
        if not zooms or first is None:
            raise BasemapError(f"{self.path}: tiles: the table is empty")
        self.meta = meta
        self.zooms = [int(z) for z in zooms]
        fmt = str(meta.get("format", "")).lower() or _sniff(bytes(first[0]))
        if fmt not in TYPES:
            raise BasemapError(f"{self.path}: metadata format {meta.get('format')!r}: not png, jpg or webp "
                               "(vector tiles are not drawn)")
        self.format = fmt
        scheme = str(meta.get("scheme", "tms")).lower()
        if scheme not in ("tms", "xyz"):
            raise BasemapError(f"{self.path}: metadata scheme {scheme!r}: tms or xyz")
        self.scheme = scheme
        self._lock = threading.Lock()

    @property
    def content_type(self) -> str:
        return TYPES[self.format]

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        """The image of XYZ tile (z, x, y), or None when the file has none."""
        row = (2 ** z - 1 - y) if self.scheme == "tms" else y
        with self._lock:
            r = self.db.execute("SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                                (z, x, row)).fetchone()
        return None if r is None else bytes(r[0])

    def _present(self, z: int, x0: int, x1: int, y0: int, y1: int) -> list[tuple[int, int]]:
        r0, r1 = ((2 ** z - 1 - y1, 2 ** z - 1 - y0) if self.scheme == "tms" else (y0, y1))
        with self._lock:
            rows = self.db.execute("SELECT tile_column, tile_row FROM tiles WHERE zoom_level=? AND tile_column "
                                   "BETWEEN ? AND ? AND tile_row BETWEEN ? AND ?", (z, x0, x1, r0, r1)).fetchall()
        return sorted((int(c), (2 ** z - 1 - int(r)) if self.scheme == "tms" else int(r)) for c, r in rows)

    def layer(self, points_enu: Sequence[Sequence[float]], to_geo: Callable[[float, float], tuple[float, float]],
              to_enu: Callable[[float, float], tuple[float, float]]) -> dict[str, Any]:
        """The page's basemap: the tiles over the extent of ``points_enu`` (plus :data:`MARGIN`), each with its
        ENU rectangle ``x`` (west edge, m east), ``y`` (−north edge: SVG y), ``w``, ``h`` (m) and ``href``.
        ``to_geo(e, n)`` → (lat, lon) and ``to_enu(lat, lon)`` → (e, n) convert with the page's frame."""
        es = [float(p[0]) for p in points_enu]
        ns = [float(p[1]) for p in points_enu]
        span = max(max(es) - min(es), max(ns) - min(ns), 20.0)
        lat_s, lon_w = to_geo(min(es) - MARGIN * span, min(ns) - MARGIN * span)
        lat_n, lon_e = to_geo(max(es) + MARGIN * span, max(ns) + MARGIN * span)
        chosen = None
        for z in sorted(self.zooms, reverse=True):
            xa, ya = tile_xy(lat_n, lon_w, z)
            xb, yb = tile_xy(lat_s, lon_e, z)
            x0, x1, y0, y1 = int(xa), int(xb), int(ya), int(yb)
            if (x1 - x0 + 1) * (y1 - y0 + 1) > MAX_TILES:
                continue
            present = self._present(z, x0, x1, y0, y1)
            if present:
                chosen = (z, present)
                break
        out = {"name": str(self.meta.get("name") or self.path.stem), "file": self.path.name,
               "attribution": self.meta.get("attribution"), "zoom": None, "tiles": []}
        if chosen is None:
            return out
        z, present = chosen
        out["zoom"] = z
        for x, y in present:
            e0, n0 = to_enu(*tile_corner(x, y, z))
            e1, n1 = to_enu(*tile_corner(x + 1, y + 1, z))
            out["tiles"].append({"z": z, "x_tile": x, "y_tile": y, "href": f"tiles/{z}/{x}/{y}",
                                 "x": round(e0, 3), "y": round(-n0, 3), "w": round(e1 - e0, 3),
                                 "h": round(n0 - n1, 3)})
        return out


def scene_points(scene: dict) -> list[list[float]]:
    """The scene's points that the page frames (area, obstacles, home, UEs, planned path)."""
    pts = [*(scene.get("area") or []), *(p for o in scene.get("obstacles") or [] for p in o["polygon"]),
           *(scene.get("planned") or []), *(u["position"] for u in scene.get("ues") or [])]
    if scene.get("home"):
        pts.append(scene["home"])
    return pts


def enu_frame(lat0: float, lon0: float, alt0: float):
    """``to_geo(e, n)`` → (lat, lon) and ``to_enu(lat, lon)`` → (e, n) of the ENU frame about (lat0 °, lon0 °,
    alt0 m), by pymap3d (as tools.world and onboard.mission_config convert)."""
    import pymap3d

    def to_geo(e, n):
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, lat0, lon0, alt0)
        return float(lat), float(lon)

    def to_enu(lat, lon):
        e, n, _ = pymap3d.geodetic2enu(lat, lon, alt0, lat0, lon0, alt0)
        return float(e), float(n)

    return to_geo, to_enu


def scenario_frame(scenario):
    """:func:`enu_frame` of a scenario's origin (its ENU frame: world.mcap's)."""
    o = scenario.origin
    return enu_frame(o.lat_deg, o.lon_deg, o.alt_m)


def add_to_scene(scene: dict, path: str | Path, origin: Sequence[float]) -> Basemap:
    """Open ``path`` and put its layer into ``scene["basemap"]`` (the page's frame about ``origin`` =
    (lat °, lon °, alt m)); returns the Basemap (the server serves its tiles)."""
    bm = Basemap(path)
    scene["basemap"] = bm.layer(scene_points(scene), *enu_frame(*origin))
    return bm


def inline_tiles(scene: dict, bm: Basemap) -> None:
    """Replace each tile's ``href`` by a data: URI of its image (a debrief file carries its basemap)."""
    import base64

    for t in (scene.get("basemap") or {}).get("tiles", []):
        data = bm.tile(t["z"], t["x_tile"], t["y_tile"]) or b""
        t["href"] = f"data:{bm.content_type};base64,{base64.b64encode(data).decode()}"
