"""--basemap: MBTiles tiles placed in the page's ENU frame and served by the page's own server (tools.view_basemap)."""

from __future__ import annotations

import io
import json
import sqlite3
import urllib.error
import urllib.request

import pytest

from tools.view_basemap import Basemap, BasemapError, add_to_scene, inline_tiles, tile_corner, tile_xy


def png(colour) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (256, 256), colour).save(buf, format="PNG")
    return buf.getvalue()


def make_mbtiles(path, lat, lon, zooms=(16, 17, 18), scheme=None, radius=2, fmt="png"):
    """An MBTiles file with tiles around (lat, lon): each tile's colour encodes (x % 256, y % 256, z) in XYZ."""
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    meta = {"name": "site", "format": fmt, "bounds": f"{lon - .01},{lat - .01},{lon + .01},{lat + .01}"}
    if scheme:
        meta["scheme"] = scheme
    db.executemany("INSERT INTO metadata VALUES (?, ?)", list(meta.items()))
    for z in zooms:
        cx, cy = (int(v) for v in tile_xy(lat, lon, z))
        for x in range(cx - radius, cx + radius + 1):
            for y in range(cy - radius, cy + radius + 1):
                row = y if scheme == "xyz" else 2 ** z - 1 - y
                db.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (z, x, row, png((x % 256, y % 256, z))))
    db.commit()
    db.close()
    return path


def _colour(data: bytes):
    from PIL import Image

    return Image.open(io.BytesIO(data)).getpixel((0, 0))


@pytest.mark.parametrize("scheme", [None, "xyz"])
def test_tiles_placed_in_enu_and_rows_flipped(tmp_path, scheme):
    from tools import scenario

    sc = scenario.load("ci_smoke")
    o = sc.origin
    bm = Basemap(make_mbtiles(tmp_path / "site.mbtiles", o.lat_deg, o.lon_deg, scheme=scheme))
    scene = {"area": [[-50, -50], [50, -50], [50, 50], [-50, 50]], "home": [0, 0, 0]}
    add_to_scene(scene, bm.path, (o.lat_deg, o.lon_deg, o.alt_m))
    layer = scene["basemap"]
    assert layer["zoom"] in (16, 17, 18) and 0 < len(layer["tiles"]) <= 64
    # the deepest level whose tiles over the extent (area ± 50 % of its span) are few enough
    x, y = (int(v) for v in tile_xy(o.lat_deg, o.lon_deg, layer["zoom"]))
    t = next(t for t in layer["tiles"] if (t["x_tile"], t["y_tile"]) == (x, y))
    assert t["x"] <= 0 <= t["x"] + t["w"] and t["y"] <= 0 <= t["y"] + t["h"]  # the origin's tile covers (0, 0)
    assert t["w"] == pytest.approx(t["h"], rel=5e-3)  # square on the ground but for Web Mercator's e²·sin²φ
    lat, lon = tile_corner(x, y, layer["zoom"])
    assert tile_xy(lat, lon, layer["zoom"]) == (pytest.approx(x), pytest.approx(y))
    # the image served for XYZ (z, x, y) is the one stored under that tile, TMS rows flipped
    assert _colour(bm.tile(layer["zoom"], x, y)) == (x % 256, y % 256, layer["zoom"])
    assert bm.tile(layer["zoom"], x + 50, y) is None
    inline_tiles(scene, bm)
    assert scene["basemap"]["tiles"][0]["href"].startswith("data:image/png;base64,")


def test_bad_files_name_the_file_and_why(tmp_path):
    with pytest.raises(BasemapError, match="no such file"):
        Basemap(tmp_path / "none.mbtiles")
    (tmp_path / "junk.mbtiles").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(BasemapError, match="junk.mbtiles: not an MBTiles file"):
        Basemap(tmp_path / "junk.mbtiles")
    with pytest.raises(BasemapError, match="format 'pbf'"):
        Basemap(make_mbtiles(tmp_path / "vec.mbtiles", 50.0, 8.0, zooms=(10,), fmt="pbf"))
    db = sqlite3.connect(tmp_path / "empty.mbtiles")
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    db.commit()
    db.close()
    with pytest.raises(BasemapError, match="empty"):
        Basemap(tmp_path / "empty.mbtiles")


def test_server_serves_tiles_and_refuses_bad_paths(tmp_path):
    from tools.view_server import ViewServer

    bm = Basemap(make_mbtiles(tmp_path / "site.mbtiles", 50.0, 8.0, zooms=(12,), radius=0))
    x, y = (int(v) for v in tile_xy(50.0, 8.0, 12))
    srv = ViewServer({"name": "t"}, recording={"scene": {}}, basemap=bm).start()
    try:
        with urllib.request.urlopen(f"{srv.url}tiles/12/{x}/{y}", timeout=5) as r:
            assert r.headers["Content-Type"] == "image/png" and _colour(r.read()) == (x % 256, y % 256, 12)
        for path, code in ((f"tiles/12/{x + 1}/{y}", 404), ("tiles/12/a/b", 400), ("tiles/12/1", 400),
                           (f"tiles/3/{x}/{y}", 400)):
            with pytest.raises(urllib.error.HTTPError) as exc:
                urllib.request.urlopen(srv.url + path, timeout=5)
            assert exc.value.code == code and not json.loads(exc.value.read())["ok"]
    finally:
        srv.stop()


def test_run_refuses_a_bad_basemap_before_flying(tmp_path, capsys):
    from tools import runner

    (tmp_path / "junk.mbtiles").write_bytes(b"x" * 1000)
    assert runner.main(["ci_smoke", "--view", "--basemap", str(tmp_path / "junk.mbtiles"),
                        "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "--basemap" in capsys.readouterr().err and not (tmp_path / "run").exists()
    with pytest.raises(SystemExit):
        runner.main(["ci_smoke", "--basemap", str(tmp_path / "junk.mbtiles"), "--out", str(tmp_path / "run")])
    assert "give --view" in capsys.readouterr().err
