"""The campaign engine (tools.campaign): records, resume, clean environment, retries, and real Dask clusters.

The slow tests start a real ``dask scheduler`` and two ``dask worker`` processes on free 127.0.0.1 ports, fly
ci_smoke seeds 1–2 on them and on the local engine and compare, kill a worker while it flies a mission, and resume
a campaign; every process they start is stopped by its PID and checked gone.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tools import campaign, runner, sweep

psutil = pytest.importorskip("psutil")
distributed = pytest.importorskip("distributed")


def _strip(d: dict, keys=runner.WALL_KEYS) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


def test_mission_env_is_clean_and_imports_the_engines_code():
    env = campaign.mission_env({"MALLOC_TRIM_THRESHOLD_": "65536", "OMP_NUM_THREADS": "8", "PYTHONPATH": "/x"})
    assert "MALLOC_TRIM_THRESHOLD_" not in env and env["OMP_NUM_THREADS"] == "1"
    assert env["PYTHONPATH"].split(os.pathsep) == [str(campaign.CODE_ROOT), "/x"]


def test_scenario_digest_follows_content_not_location(tmp_path):
    d = campaign.scenario_digest("ci_smoke")
    assert d == campaign.scenario_digest(str(campaign.CODE_ROOT / "scenarios" / "ci_smoke.toml"))
    same = tmp_path / "same.toml"
    same.write_text('extends = "helifly_6ue"\n' + (campaign.CODE_ROOT / "scenarios" / "ci_smoke.toml")
                    .read_text().split('extends = "helifly_6ue"\n', 1)[1])
    assert campaign.scenario_digest(str(same)) == d
    other = tmp_path / "other.toml"
    other.write_text('extends = "ci_smoke"\ntime_limit_s = 30.0\n')
    assert campaign.scenario_digest(str(other)) != d
    assert campaign.mission_scenario_arg("ci_smoke") == "ci_smoke"
    assert campaign.mission_scenario_arg(str(other)) == str(other.resolve())


def test_records_done_needs_same_digest_code_and_summary(tmp_path):
    rec = campaign.Records(tmp_path, "ci_smoke", "d1", "v1")
    for seed in (1, 2, 3, 4):
        (tmp_path / f"seed{seed}").mkdir()
        (tmp_path / f"seed{seed}" / "summary.json").write_text("{}")
    rec.append(1, {"status": "done", "attempts": 1, "host": "h", "wall_s": 1.0}, "local")
    rec.append(2, {"status": "failed", "attempts": 3, "host": "h", "error": "x"}, "local")
    campaign.Records(tmp_path, "ci_smoke", "d2", "v1").append(3, {"status": "done", "attempts": 1}, "local")
    campaign.Records(tmp_path, "ci_smoke", "d1", "v2").append(4, {"status": "done", "attempts": 1}, "local")
    rec.append(5, {"status": "done", "attempts": 2, "host": "h"}, "dask")  # its run directory is gone
    with rec.path.open("a") as f:
        f.write('{"seed": 6, "status": "do')  # cut short by a crash
    assert sorted(rec.done(tmp_path)) == [1]
    lines = [json.loads(x) for x in rec.path.read_text().splitlines()[:5]]
    assert [x["seed"] for x in lines] == [1, 2, 3, 4, 5] and lines[1]["error"] == "x"
    assert set(lines[0]) >= {"seed", "status", "attempts", "host", "wall_s", "engine", "scenario_digest", "code"}


def test_dask_address_honours_the_environment(monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:1")
    assert campaign.dask_address(None) == "tcp://127.0.0.1:1"
    assert campaign.dask_address("tcp://127.0.0.1:2") == "tcp://127.0.0.1:2"
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS")
    assert campaign.dask_address(None) is None


def test_a_mission_dies_with_its_parent(tmp_path):
    """The boot code sets PR_SET_PDEATHSIG: a parent that exits takes its mission with it."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    parent = ("import subprocess, sys, time; from tools import campaign\n"
              "p = subprocess.Popen([sys.executable, '-c', campaign._BOOT, str(campaign.CODE_ROOT), str(__import__("
              "'os').getpid()), 'run', 'ci_smoke', '--quiet', '--no-iq', '--out', sys.argv[1]])\n"
              "print(p.pid, flush=True); time.sleep(3)\n")
    r = subprocess.run([sys.executable, "-c", parent, str(tmp_path / "run")], capture_output=True, text=True,
                       cwd=campaign.CODE_ROOT, timeout=60, check=True)
    child = int(r.stdout.split()[0])
    deadline = time.monotonic() + 10
    while psutil.pid_exists(child) and psutil.Process(child).status() != psutil.STATUS_ZOMBIE:
        assert time.monotonic() < deadline, "the mission outlived its parent"
        time.sleep(0.1)


def test_local_engine_retries_then_records_the_failure(tmp_path):
    outcomes = []
    m = campaign.Mission("no_such_scenario", 1, str(tmp_path / "seed1"))
    campaign.run_local([m], jobs=1, retries=1, on_result=lambda mm, o: outcomes.append((mm, o)))
    [(mm, o)] = outcomes
    assert mm == m and o["status"] == "failed" and o["attempts"] == 2
    assert "no summary.json" in o["error"] and "no_such_scenario" in o["error"]
    assert not list(tmp_path.iterdir())  # the failed attempts' part directories are gone


@pytest.mark.slow
def test_dask_local_cluster_counts_attempts_and_leaves_no_process(tmp_path):
    """``--engine dask`` without an address: a LocalCluster of 1-thread workers; a mission failing every time is
    attempted 1 + retries times (counted from the scheduler's event log), then recorded failed."""
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    outcomes = []
    lines = []
    campaign.run_dask([campaign.Mission("no_such_scenario", 7, str(tmp_path / "seed7"))], jobs=1, retries=1,
                      on_result=lambda m, o: outcomes.append((m.seed, o)), log=lines.append)
    [(seed, o)] = outcomes
    assert seed == 7 and o["status"] == "failed" and o["attempts"] == 2 and "MissionError" in o["error"]
    assert lines and "LocalCluster at tcp://127.0.0.1:" in lines[0] and "1 single-threaded" in lines[0]
    time.sleep(0.5)
    left = {p.pid for p in psutil.Process().children(recursive=True)
            if "multiprocessing.resource_tracker" not in " ".join(p.cmdline())} - before  # the interpreter's own
    assert not left, f"LocalCluster left processes {left}"


# ----------------------------------------------------------------------------------------------------------------
# a real scheduler and two workers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe), *args] if exe.is_file() else [sys.executable, "-m", "dask", *args]


class Cluster:
    """``dask scheduler`` and ``dask worker`` subprocesses, each the leader of its own process group."""

    def __init__(self, tmp: Path, n_workers: int = 2):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(campaign.CODE_ROOT)}
        self.logs = tmp
        opts = dict(cwd=tmp, env=env, start_new_session=True, stdin=subprocess.DEVNULL)
        self.scheduler = subprocess.Popen(_dask("scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                                "--no-dashboard"), stdout=(tmp / "scheduler.log").open("w"),
                                          stderr=subprocess.STDOUT, **opts)
        self.workers = [subprocess.Popen(_dask("worker", self.address, "--host", "127.0.0.1", "--nthreads", "1",
                                               "--no-dashboard", "--name", f"w{i}"),
                                         stdout=(tmp / f"worker{i}.log").open("w"), stderr=subprocess.STDOUT, **opts)
                        for i in range(n_workers)]
        self.seen: set[int] = set()
        with distributed.Client(self.address, timeout=60) as c:
            c.wait_for_workers(n_workers, timeout=90)
        self.remember()

    def remember(self) -> None:
        for p in [self.scheduler, *self.workers]:
            try:
                self.seen |= {p.pid} | {c.pid for c in psutil.Process(p.pid).children(recursive=True)}
            except psutil.NoSuchProcess:
                pass

    def mission_of(self, worker: subprocess.Popen) -> psutil.Process | None:
        try:
            kids = psutil.Process(worker.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return None
        return next((k for k in kids if "--seed" in k.cmdline()), None)

    def stop(self) -> None:
        self.remember()
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in [*self.workers, self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        deadline = time.monotonic() + 10
        while (left := [pid for pid in self.seen if psutil.pid_exists(pid)
                        and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not left, f"processes left: {left}"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.stop()


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sw"
    assert sweep.main(["ci_smoke", "--seeds", "1-2", "--out", str(out), "--jobs", "2"]) == 0
    return out


def _same_results(a: Path, b: Path) -> None:
    sa, sb = (json.loads((d / "sweep.json").read_text()) for d in (a, b))
    assert _strip(sa, ("realtime_factor_mean",)) == _strip(sb, ("realtime_factor_mean",))
    for seed in sa["seeds"]:
        ra, rb = (json.loads((d / f"seed{seed}" / "summary.json").read_text()) for d in (a, b))
        assert _strip(ra) == _strip(rb)


def _records(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "campaign.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_dask_cluster_flies_what_the_local_engine_flies(local_sweep, cluster, tmp_path, capsys):
    out = tmp_path / "dk"
    assert sweep.main(["ci_smoke", "--seeds", "1-2", "--out", str(out), "--engine", "dask",
                       "--address", cluster.address]) == 0
    _same_results(local_sweep, out)
    recs = _records(out)
    assert sorted(r["seed"] for r in recs) == [1, 2]
    assert all(r["engine"] == "dask" and r["status"] == "done" and r["attempts"] == 1 and r["wall_s"] > 1
               and r["host"] == socket.gethostname() and r["worker_code"] == r["code"] for r in recs)
    assert len({r["worker"] for r in recs}) == 2  # one mission on each worker
    text = capsys.readouterr().out
    assert "[2/2] seed" in text and "scheduler " + cluster.address in text


@pytest.mark.slow
def test_resume_flies_only_the_missing_seed_through_a_killed_worker(local_sweep, cluster, tmp_path):
    """Seed 1 is recorded done (the local sweep's), seed 2 is not: ``--resume`` flies only seed 2; its worker is
    killed (the whole process group, as a host that dies) while the mission runs, the other worker flies it."""
    out = tmp_path / "res"
    shutil.copytree(local_sweep, out)
    recs = _records(out)
    (out / "campaign.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs if r["seed"] == 1))
    shutil.rmtree(out / "seed2")
    seed1_mtime = (out / "seed1" / "summary.json").stat().st_mtime_ns
    rc: list[int] = []
    t = threading.Thread(target=lambda: rc.append(sweep.main(
        ["ci_smoke", "--seeds", "1-2", "--out", str(out), "--engine", "dask", "--address", cluster.address,
         "--resume"])))
    t.start()
    victim, deadline = None, time.monotonic() + 60
    while victim is None:
        assert time.monotonic() < deadline and t.is_alive(), "no mission started on the workers"
        victim = next((w for w in cluster.workers if cluster.mission_of(w) is not None), None)
        time.sleep(0.2)
    time.sleep(2.0)  # well into the mission
    mission = cluster.mission_of(victim)
    assert mission is not None and "--seed" in mission.cmdline() and "2" in mission.cmdline()
    cluster.remember()
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait(timeout=10)
    t.join(timeout=240)
    assert not t.is_alive() and rc == [0]
    new = _records(out)[1:]
    assert len(new) == 1 and new[0]["seed"] == 2 and new[0]["status"] == "done"
    assert new[0]["attempts"] == 2  # the killed attempt and the one that finished
    assert (out / "seed1" / "summary.json").stat().st_mtime_ns == seed1_mtime  # not flown again
    assert not list(out.glob(".seed*.part-*"))
    _same_results(local_sweep, out)
    assert not mission.is_running() or mission.status() == psutil.STATUS_ZOMBIE
