"""`hil sitl --autopilot ardupilot`: argument handling, and a run with the stand-in arducopter."""

from __future__ import annotations

import pytest

from tests.sitl.test_ardupilot_launcher import _free_instance, stand_in  # noqa: F401 - fixture
from tools import cmd_sitl
from tools.cmd_sitl_ardupilot import split_autopilot


def test_autopilot_choice_is_taken_out_of_the_arguments():
    assert split_autopilot(["--home", "1,2,3"]) == ("builtin", ["--home", "1,2,3"])
    assert split_autopilot(["--autopilot", "ardupilot", "--home", "1,2,3"]) == ("ardupilot", ["--home", "1,2,3"])
    assert split_autopilot(["--home", "1,2,3", "--autopilot=builtin"]) == ("builtin", ["--home", "1,2,3"])
    for bad in (["--autopilot", "px4"], ["--autopilot"]):
        with pytest.raises(SystemExit) as exc:
            split_autopilot(bad)
        assert exc.value.code == 2


def test_without_a_binary_it_says_how_to_give_one(monkeypatch, capsys):
    monkeypatch.delenv("ARDUCOPTER", raising=False)
    assert cmd_sitl.main(["--autopilot", "ardupilot", "--home", "52.2,21.0,110"]) == 2
    assert "--arducopter PATH or set ARDUCOPTER" in capsys.readouterr().err


@pytest.mark.slow
def test_hil_sitl_flies_the_stand_in_and_prints_where_it_listens(stand_in, monkeypatch, capsys):  # noqa: F811
    instance = _free_instance()
    monkeypatch.setenv("ARDUCOPTER", str(stand_in))
    code = cmd_sitl.main(["--autopilot", "ardupilot", "--home", "52.2,21.0,110,90", "--instance", str(instance),
                          "--speedup", "100", "--duration", "0.5"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"pymavlink tcp:127.0.0.1:{5760 + 10 * instance}" in out
    assert f"UDP 127.0.0.1:{9002 + 10 * instance}" in out
    assert "isolation: " in out
