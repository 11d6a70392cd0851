"""tools.worldlog: world.mcap is valid MCAP with JSON Schema channels, reads back, and is byte-stable."""

from __future__ import annotations

import json

from mcap.reader import make_reader

from tools import scenario as sc
from tools import worldlog


def _write(path, scenario):
    with worldlog.WorldLog(path) as wl:
        wl.metadata("scenario", {"name": scenario.name, "seed": str(scenario.seed), "scenario": scenario.to_dict()})
        ues = [(u.id, u.position, u.placement) for u in scenario.ues]
        area = [(-60, -40), (60, -40), (60, 40), (-60, 40)]
        wl.write("/map", worldlog.map_scene(area, scenario.environment.obstacles, scenario.gnb.position, ues), 0.0)
        for k in range(5):
            t = 0.1 * k
            wl.fix("/uav/truth", "uav", 45.0 + 1e-6 * k, 9.0, 200.0, t)
            wl.write("/links", {"t": t, "links": [{"ue_id": "UE1", "antenna": 0, "path_loss_db": 80.5 + k,
                                                   "los": True, "delay_s": 1e-7, "snr_db": float("nan")}]}, t)
        wl.mavlink(True, 0.3, "HEARTBEAT", {"type": 18}, b"\xfd\x09\x00")
        wl.log("done", 0.5)


def test_world_log_reads_back_with_schemas(tmp_path):
    s = sc.load("urban_4ue")
    p = tmp_path / "world.mcap"
    _write(p, s)
    with open(p, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {sch.name: sch for sch in summary.schemas.values()}
        channels = {ch.topic: ch for ch in summary.channels.values()}
        assert summary.chunk_indexes and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    assert schemas["foxglove.LocationFix"].encoding == "jsonschema"
    assert json.loads(schemas["foxglove.SceneUpdate"].data)["title"] == "foxglove.SceneUpdate"
    assert channels["/links"].message_encoding == "json"
    fixes = list(worldlog.iter_topic(p, "/uav/truth"))
    assert len(fixes) == 5 and fixes[2][1] == 200_000_000
    assert fixes[0][2]["frame_id"] == "uav" and fixes[0][2]["timestamp"] == {"sec": 0, "nsec": 0}
    links = [m for _, _, m in worldlog.iter_topic(p, "/links")]
    assert links[0]["links"][0]["snr_db"] is None  # NaN becomes null: the JSON stays valid
    (_, _, scene), = worldlog.iter_topic(p, "/map")
    ids = {e["id"] for e in scene["entities"]}
    assert {"area", "gnb", "ue/UE1", "ue/UE4"} <= ids
    assert sum(i.startswith("obstacle/") for i in ids) == len(s.environment.obstacles)
    (_, _, mav), = worldlog.iter_topic(p, "/mavlink/to_vehicle")
    assert bytes.fromhex(mav["raw"]) == b"\xfd\x09\x00"
    meta = worldlog.metadata(p)["scenario"]
    assert meta["name"] == "urban_4ue" and json.loads(meta["scenario"])["seed"] == s.seed


def test_identical_writes_identical_digest(tmp_path):
    s = sc.load("ci_smoke")
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write(a, s)
    _write(b, s)
    assert worldlog.payload_digest(a) == worldlog.payload_digest(b)
    _write(b, s.with_seed(99))  # the metadata differs but payload digest covers messages only
    assert worldlog.payload_digest(a) == worldlog.payload_digest(b)
    c = tmp_path / "c.mcap"
    with worldlog.WorldLog(c) as wl:
        wl.log("other", 0.5)
    assert worldlog.payload_digest(a) != worldlog.payload_digest(c)


def test_background_writer_keeps_every_record_in_order(tmp_path):
    """The real-time world log writes on its own thread: everything written from two threads, deferred jobs
    included, is in the finished file, each topic in the order it was written."""
    import threading

    path = tmp_path / "bg.mcap"
    log = worldlog.WorldLog(path, chunk_size=4096, background=True)

    def producer(topic, n):
        for i in range(n):
            log.write(topic, {"i": i}, i * 0.01)

    threads = [threading.Thread(target=producer, args=(f"/t{k}", 2000)) for k in range(2)]
    for th in threads:
        th.start()
    for i in range(500):
        log.defer(lambda i=i: log.write("/deferred", {"i": i}, i * 0.01))
    for th in threads:
        th.join()
    log.close()
    got: dict[str, list[int]] = {}
    for topic, _t, msg in worldlog.iter_topic(path):
        got.setdefault(topic, []).append(msg["i"])
    assert got == {"/t0": list(range(2000)), "/t1": list(range(2000)), "/deferred": list(range(500))}
