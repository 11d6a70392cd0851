"""Property: a mutated scenario or mission file either loads or fails with the loader's own error naming the file
and a key — never another exception (issue #16, part 2).

Valid tables (``ci_smoke`` merged into one file, and its mission) are mutated by hypothesis: keys deleted, values
replaced by ones of the wrong type or out of range (``inf`` and ``nan`` too), unknown keys added, and bytes that
are not UTF-8 spliced into the file. Bounded (max_examples, no deadline per example) to run in a few seconds.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.mission_config import MissionConfigError, load_mission
from tools import scenario as sc

#: A key as the loaders print it: ``a.b[2].c`` (names of the schema, and the unknown keys added below).
KEY = r"[A-Za-z_][\w-]*(\[\d+\])?(\.[A-Za-z_][\w-]*(\[\d+\])?)*"
FILE_LEVEL = ("not valid TOML", "not UTF-8")
INF, NAN = "__inf__", "__nan__"  # written as TOML's bare inf / nan


def _base_scenario() -> dict:
    path = sc.resolve("ci_smoke")
    data, _, _ = sc._load_raw(path, (path.resolve(),))
    return data


BASE_SCENARIO = _base_scenario()
BASE_MISSION = sc.load("ci_smoke").mission_dict()


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


def _copy(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _copy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_copy(v) for v in obj]
    return obj


BAD_VALUES = st.one_of(
    st.sampled_from(["", "x", "continuous", "UE1", True, False, 0, -1, 1, 2**40, -(2**40), 0.0, -0.5, 1e308,
                     -1e308, 1e-300, INF, NAN, [], [1], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0, 5.0], ["a", "b"], {},
                     {"zz": 1}, [{"id": "x"}]]),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=8),
)


@st.composite
def mutated(draw, base: dict) -> dict:
    data = _copy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for p in path[:-1]:
            parent = parent[p]
        last = path[-1]
        op = draw(st.sampled_from(["delete", "replace", "scale", "unknown"]))
        if op == "delete" and isinstance(parent, dict):
            del parent[last]
        elif op == "scale" and isinstance(parent[last], int | float) and not isinstance(parent[last], bool):
            parent[last] = parent[last] * draw(st.sampled_from([-1, 10, 1000, 1e6])) + draw(st.sampled_from([0, 1]))
        elif op == "unknown" and isinstance(parent[last], dict):
            parent[last][draw(st.sampled_from(["typo_key", "speed_m_S", "extra"]))] = _copy(draw(BAD_VALUES))
        else:  # a copy: sampled_from hands out the same list objects, which a later mutation must not alter
            parent[last] = _copy(draw(BAD_VALUES))
    return data


def _text(data: dict) -> str:
    return sc.dump_toml(data).replace(f'"{INF}"', "inf").replace(f'"{NAN}"', "nan")


@st.composite
def file_bytes(draw, base: dict) -> bytes:
    raw = _text(draw(mutated(base))).encode("utf-8")
    if draw(st.booleans()):  # splice bytes that are not UTF-8 somewhere: in a value, a key, a comment
        at = draw(st.integers(0, len(raw)))
        raw = raw[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xe9t\xe9", b"\xed\xa0\x80"])) + raw[at:]
    return raw


def _check_message(msg: str, path: Path) -> None:
    assert msg.startswith(f"{path}: "), msg
    rest = msg[len(str(path)) + 2:]
    if rest.removeprefix("(top level): ").startswith(FILE_LEVEL):
        assert "line" in rest, msg  # no key to name: the line is
        return
    assert re.match(KEY + ": ", rest), msg


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)


@FUZZ
@given(file_bytes(BASE_SCENARIO))
def test_mutated_scenario_loads_or_names_file_and_key(raw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.toml"
        path.write_bytes(raw)
        try:
            sc.load(path)
        except sc.ScenarioError as exc:
            assert exc.source == str(path), str(exc)
            _check_message(str(exc), path)


@FUZZ
@given(file_bytes(BASE_MISSION))
def test_mutated_mission_loads_or_names_file_and_key(raw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "mission.toml"
        path.write_bytes(raw)
        try:
            load_mission(path)
        except MissionConfigError as exc:
            _check_message(str(exc), path)
