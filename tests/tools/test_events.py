"""The run's event stream: order, history for late subscribers, unsubscribe, a slow subscriber never blocks the
publisher, the world log's /events and /log, and the summary timeline merged with onboard's."""

from __future__ import annotations

import threading
import time

import pytest

from tools import worldlog
from tools.events import Event, EventBus, TimelineCollector, log_to_world, onboard_entry


def test_events_reach_subscribers_in_order_with_indices():
    bus = EventBus()
    got, inline = [], []
    sub = bus.subscribe(got.append)
    bus.subscribe(inline.append, inline=True)
    for i in range(50):
        bus.emit(float(i), "log", f"e{i}", "harness", i=i)
    assert sub.flush()
    assert [e.name for e in got] == [f"e{i}" for i in range(50)] == [e.name for e in inline]
    assert [e.index for e in got] == list(range(50))
    assert got[3].detail == {"i": 3} and bus.count == 50


def test_history_serves_late_subscribers_and_is_bounded():
    bus = EventBus(history=10)
    for i in range(25):
        bus.emit(i, "phase", f"p{i}", "onboard")
    assert [e.index for e in bus.since(0)] == list(range(15, 25))
    assert [e.name for e in bus.since(20)] == ["p20", "p21", "p22", "p23", "p24"]
    late = []
    bus.subscribe(late.append, inline=True, replay=True)
    bus.emit(25, "phase", "p25", "onboard")
    assert [e.index for e in late] == list(range(15, 26))


def test_unsubscribe_stops_delivery():
    bus = EventBus()
    got = []
    sub = bus.subscribe(got.append, inline=True)
    bus.emit(0, "log", "a", "harness")
    sub()  # the handle unsubscribes when called
    bus.emit(1, "log", "b", "harness")
    assert [e.name for e in got] == ["a"]
    sub.unsubscribe()  # twice is harmless


def test_a_slow_subscriber_does_not_block_the_publisher_and_loses_the_oldest():
    bus = EventBus()
    release = threading.Event()
    seen = []

    def slow(ev):
        release.wait(5)
        seen.append(ev.index)

    sub = bus.subscribe(slow, maxlen=20)
    fast = []
    bus.subscribe(fast.append, inline=True)
    t0 = time.perf_counter()
    for i in range(500):
        bus.emit(i, "log", "x", "harness")
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.5, elapsed  # the stuck subscriber did not hold the publisher
    assert len(fast) == 500
    release.set()
    assert sub.flush(5)
    assert sub.dropped >= 500 - 20 - 1
    assert seen[-1] == 499 and seen == sorted(seen)  # what it got is the newest, in order


def test_a_failing_subscriber_is_counted_not_fatal():
    bus = EventBus()

    def boom(ev):
        raise RuntimeError("subscriber bug")

    bad = bus.subscribe(boom, inline=True)
    good = []
    bus.subscribe(good.append, inline=True)
    bus.emit(0, "log", "a", "harness")
    assert bad.errors == 1 and len(good) == 1


def test_publish_from_many_threads_keeps_unique_ordered_indices():
    bus = EventBus()
    got = []
    bus.subscribe(got.append, inline=True)

    def pub(k):
        for i in range(200):
            bus.emit(i, "log", f"{k}", "harness")

    threads = [threading.Thread(target=pub, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [e.index for e in got] == list(range(800))


def test_event_kind_is_checked():
    with pytest.raises(ValueError, match="kind"):
        Event(0.0, "explosion", "x", "harness")


def test_world_log_gets_events_and_log_lines(tmp_path):
    bus = EventBus()
    log = worldlog.WorldLog(tmp_path / "w.mcap")
    log_to_world(bus, log)
    bus.emit(12.5, "fault_start", "gnss_loss", "scenario", params={}, duration_s=30.0)
    bus.emit(42.5, "fault_end", "gnss_loss", "scenario")
    log.close()
    ev = [m for _, _, m in worldlog.iter_topic(tmp_path / "w.mcap", "/events")]
    assert [(e["t"], e["kind"], e["name"], e["source"]) for e in ev] == [
        (12.5, "fault_start", "gnss_loss", "scenario"), (42.5, "fault_end", "gnss_loss", "scenario")]
    assert ev[0]["detail"]["duration_s"] == 30.0
    lines = [m for _, _, m in worldlog.iter_topic(tmp_path / "w.mcap", "/log")]
    assert lines[0]["level"] == 3 and "gnss_loss" in lines[0]["message"]
    times = [t for _, t, _ in worldlog.iter_topic(tmp_path / "w.mcap", "/events")]
    assert times == [12_500_000_000, 42_500_000_000]


def test_timeline_merges_onboard_in_time_order():
    bus = EventBus()
    col = TimelineCollector(bus)
    bus.emit(10.0, "fault_start", "ue_silent", "scenario", params={"ue": "UE2"})
    bus.emit(30.0, "fault_end", "ue_silent", "scenario")
    onboard = [{"t": 5.0, "kind": "phase", "name": "SEARCH"}, {"t": 20.0, "kind": "operator", "action": "pause",
                                                               "mode": "LOITER"},
               {"t": 30.0, "kind": "resume_request"}, {"no": "time"}]
    tl = col.timeline(onboard)
    assert [(r["t"], r["kind"], r["source"]) for r in tl] == [
        (5.0, "phase", "onboard"), (10.0, "fault_start", "scenario"), (20.0, "operator", "onboard"),
        (30.0, "fault_end", "scenario"), (30.0, "log", "onboard")]
    assert tl[2]["detail"] == {"action": "pause", "mode": "LOITER"} and tl[2]["name"] == "pause"
    assert tl[4]["detail"]["onboard_kind"] == "resume_request"
    assert onboard_entry({"t": True}) is None


def test_onboard_flight_result_timeline_and_operator_actions():
    """The shapes of onboard's FlightResult.to_dict(): timeline {t, event, phase, detail} and operator_actions
    {t, action, mode, by, detail}."""
    from tools.events import onboard_record

    result = {"timeline": [{"t": 3.0, "event": "phase", "phase": "TAKEOFF", "detail": ""},
                           {"t": 40.0, "event": "pause", "phase": "SEARCH", "detail": "mode LOITER by sysid 255"},
                           {"t": 90.0, "event": "phase", "phase": "DONE", "detail": "complete"}],
              "operator_actions": [{"t": 39.9, "action": "mode", "mode": "LOITER", "by": 255, "detail": ""}]}
    bus = EventBus()
    col = TimelineCollector(bus)
    bus.emit(20.0, "fault_start", "gnss_loss", "inject")
    tl = col.timeline(onboard_record(result))
    assert [(r["t"], r["kind"], r["name"]) for r in tl] == [
        (3.0, "phase", "TAKEOFF"), (20.0, "fault_start", "gnss_loss"), (39.9, "operator", "mode"),
        (40.0, "operator", "pause"), (90.0, "phase", "DONE")]
    assert tl[2]["detail"] == {"mode": "LOITER", "by": 255}
    assert tl[3]["detail"] == {"detail": "mode LOITER by sysid 255", "phase": "SEARCH"}
    assert tl[4]["detail"] == {"detail": "complete"}
