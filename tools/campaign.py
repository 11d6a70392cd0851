"""The campaign engine of ``hil sweep``: one subprocess per mission, on this machine or on a Dask cluster.

``--engine local`` runs ``--jobs`` missions at once from threads; ``--engine dask`` submits them to a Dask
scheduler (``--address``, else ``DASK_SCHEDULER_ADDRESS``, else a LocalCluster on 127.0.0.1 with ``--jobs``
single-threaded workers). Either way a mission is ``hil run SCENARIO --seed N --quiet --no-iq`` in its own
process with a clean environment (``OMP_NUM_THREADS=1``, Dask's ``MALLOC_TRIM_THRESHOLD_`` removed, the engine's
own code first on ``sys.path``), flown into ``OUT/.seedN.part-*`` and renamed to ``OUT/seedN`` when it wrote its
summary, so a killed attempt never leaves a half run where a finished one belongs. A failed attempt is retried
(``--retries``); on Dask a worker lost mid-mission makes the scheduler run it elsewhere (the mission dies with
its worker: ``PR_SET_PDEATHSIG``). Every finished mission appends one JSON line to ``OUT/campaign.jsonl`` (see
docs/sweep.md); ``--resume`` skips the seeds recorded done there for the same scenario digest and code version.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.metadata
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The root the ``tools`` package is imported from: missions import the same code as the engine that starts them.
CODE_ROOT = Path(__file__).resolve().parent.parent
#: Topic of the Dask event log where each attempt announces itself (how attempts are counted on a cluster).
EVENT_TOPIC = "lawnhil-campaign"
RECORDS = "campaign.jsonl"

# Run inside the mission's interpreter before `hil run`: die with the parent (Linux), import the engine's code.
_BOOT = """\
import os, sys, runpy
root, parent = sys.argv[1], int(sys.argv[2])
if sys.platform.startswith("linux"):
    import ctypes, signal
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        sys.exit(70)
sys.path[0:1] = [root]
sys.argv = ["hil", *sys.argv[3:]]
runpy.run_module("tools.cli", run_name="__main__")
"""


class MissionError(RuntimeError):
    """A mission attempt that wrote no summary.json."""


@dataclass(frozen=True)
class Mission:
    """One seed of a campaign: ``scenario`` as ``hil run`` takes it, ``out`` the absolute run directory."""

    scenario: str
    seed: int
    out: str
    iq: bool = False


def code_version(root: Path = CODE_ROOT) -> str:
    """``git describe --always --dirty`` of the code root, else ``lawn-hil VERSION`` of the installed package."""
    try:
        r = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
                           capture_output=True, text=True, timeout=10, check=False)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        return f"lawn-hil {importlib.metadata.version('lawn-hil')}"
    except importlib.metadata.PackageNotFoundError:
        return "lawn-hil unknown"


def scenario_digest(scenario: str) -> str:
    """SHA-256 (16 hex digits) of the scenario's merged content (``extends`` resolved), wherever its file lives."""
    from tools import scenario as scenario_mod

    path = scenario_mod.resolve(scenario)
    data = scenario_mod._load_raw(path, (path.resolve(),))[0]
    text = json.dumps(data, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def mission_scenario_arg(scenario: str) -> str:
    """What the mission is given: a shipped name as is (each worker resolves its own), a file as an absolute path."""
    from tools import scenario as scenario_mod

    path = scenario_mod.resolve(scenario).resolve()
    return path.stem if path == (scenario_mod.SCENARIO_DIR / f"{path.stem}.toml").resolve() else str(path)


def mission_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The mission's environment: ``base`` (default ``os.environ``) with one-thread BLAS/OpenMP, no Dask malloc
    tuning (``MALLOC_TRIM_THRESHOLD_`` tripled the missions' page faults), the code root first on PYTHONPATH."""
    env = dict(os.environ if base is None else base)
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", JSBSIM_DEBUG="0")
    env["PYTHONPATH"] = os.pathsep.join([str(CODE_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def fly(m: Mission) -> dict[str, Any]:
    """Fly one mission in a subprocess; → ``{"summary", "host", "wall_s", "code"}``; raises MissionError."""
    final = Path(m.out)
    part = final.parent / f".{final.name}.part-{uuid.uuid4().hex[:8]}"
    cmd = [sys.executable, "-c", _BOOT, str(CODE_ROOT), str(os.getpid()), "run", m.scenario,
           "--seed", str(m.seed), "--out", str(part), "--quiet"]
    if not m.iq:
        cmd.append("--no-iq")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=mission_env(), check=False)
    wall = time.perf_counter() - t0
    summary_path = part / "summary.json"
    if not summary_path.is_file():
        shutil.rmtree(part, ignore_errors=True)
        tail = r.stderr.decode(errors="replace").strip().splitlines()[-3:]
        raise MissionError(f"seed {m.seed}: the run wrote no summary.json (exit {r.returncode})"
                           + (": " + " | ".join(tail) if tail else ""))
    summary = json.loads(summary_path.read_text())
    summary["out_dir"] = str(final)
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    if final.exists():
        shutil.rmtree(final)
    os.replace(part, final)
    return {"summary": summary, "host": socket.gethostname(), "wall_s": round(wall, 3), "code": code_version()}


# --------------------------------------------------------------------------------------------------------------
# the record


class Records:
    """``OUT/campaign.jsonl``: one JSON object per finished mission, appended (and flushed) as it arrives."""

    def __init__(self, out: Path, scenario: str, digest: str, code: str):
        self.path = Path(out) / RECORDS
        self.scenario, self.digest, self.code = scenario, digest, code

    def done(self, out: Path) -> dict[int, dict]:
        """Seeds recorded done for this scenario digest and code version whose summary.json is still there."""
        done: dict[int, dict] = {}
        if not self.path.is_file():
            return done
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a crash
            if (rec.get("status") == "done" and rec.get("scenario_digest") == self.digest
                    and rec.get("code") == self.code and (Path(out) / f"seed{rec['seed']}" / "summary.json").is_file()):
                done[int(rec["seed"])] = rec
        return done

    def append(self, seed: int, outcome: dict[str, Any], engine: str) -> dict:
        rec = {"seed": seed, "status": outcome["status"], "attempts": outcome["attempts"],
               "host": outcome.get("host"), "worker": outcome.get("worker"), "wall_s": outcome.get("wall_s"),
               "engine": engine, "scenario": self.scenario, "scenario_digest": self.digest, "code": self.code,
               "worker_code": outcome.get("code"), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if outcome.get("error"):
            rec["error"] = outcome["error"]
        with self.path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        return rec


# --------------------------------------------------------------------------------------------------------------
# engines: each calls on_result(mission, outcome) in the calling thread, in order of completion

OnResult = Callable[[Mission, dict[str, Any]], None]


def run_local(missions: Iterable[Mission], jobs: int, retries: int, on_result: OnResult) -> None:
    """``jobs`` missions at once from threads, each attempted up to ``1 + retries`` times."""

    def attempt_all(m: Mission) -> dict[str, Any]:
        err = ""
        for attempt in range(1, retries + 2):
            try:
                res = fly(m)
                return {"status": "done", "attempts": attempt, "worker": threading.current_thread().name, **res}
            except MissionError as exc:
                err = str(exc)
        return {"status": "failed", "attempts": retries + 1, "host": socket.gethostname(), "error": err}

    with ThreadPoolExecutor(jobs, thread_name_prefix="local") as pool:
        pending = {pool.submit(attempt_all, m): m for m in missions}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(finished, key=lambda f: pending[f].seed):
                on_result(pending.pop(fut), fut.result())


def _dask_task(m: Mission, tag: str) -> dict[str, Any]:
    """A mission on a Dask worker: announce the attempt on the scheduler's event log, then fly it."""
    from distributed import get_worker

    worker = get_worker()
    worker.log_event(EVENT_TOPIC, {"tag": tag, "seed": m.seed, "worker": worker.address})
    return {**fly(m), "worker": worker.address}


def dask_address(address: str | None) -> str | None:
    """``--address``, else ``DASK_SCHEDULER_ADDRESS`` (also Dask's ``scheduler-address`` setting), else None."""
    if address:
        return address
    env = os.environ.get("DASK_SCHEDULER_ADDRESS")
    if env:
        return env
    import dask

    return dask.config.get("scheduler-address", None) or None


@contextlib.contextmanager
def dask_client(address: str | None, jobs: int, log: Callable[[str], None] = print):
    """A ``distributed.Client`` of the scheduler at ``address`` (``DASK_SCHEDULER_ADDRESS`` when None), or of a
    LocalCluster on 127.0.0.1 with ``jobs`` single-threaded worker processes, closed on exit."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SystemExit("--engine dask needs Dask distributed: pip install 'lawn-hil[dask]'") from None
    address = dask_address(address)
    cluster = None
    if address is None:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, scheduler_port=0, silence_logs=logging.CRITICAL)
        address = cluster.scheduler_address
        log(f"dask: LocalCluster at {address} with {jobs} single-threaded workers")
    try:
        with Client(address, timeout=30) as client:
            if cluster is None:
                log(f"dask: scheduler {address} with {len(client.scheduler_info()['workers'])} workers")
            yield client
    finally:
        if cluster is not None:
            cluster.close()


def run_dask(missions: Iterable[Mission], jobs: int, retries: int, on_result: OnResult,
             address: str | None = None, log: Callable[[str], None] = print) -> None:
    """Submit the missions to the scheduler at ``address`` (or a LocalCluster of ``jobs`` 1-thread workers)."""
    missions = list(missions)
    with dask_client(address, jobs, log) as client:  # it says when distributed is missing
        from distributed import as_completed

        run_id = uuid.uuid4().hex[:8]
        futures = {}
        for m in missions:
            tag = f"mission-{run_id}-seed{m.seed}"
            fut = client.submit(_dask_task, m, tag, key=tag, pure=False, retries=retries)
            futures[fut] = (m, tag)
        for fut in as_completed(futures):
            m, tag = futures[fut]
            attempts = sum(1 for _, ev in client.get_events(EVENT_TOPIC) if ev.get("tag") == tag)
            if fut.status == "finished":
                on_result(m, {"status": "done", "attempts": max(attempts, 1), **fut.result()})
            else:
                exc = fut.exception()
                on_result(m, {"status": "failed", "attempts": max(attempts, 1), "host": None,
                              "error": f"{type(exc).__name__}: {exc}"})
            fut.release()


# --------------------------------------------------------------------------------------------------------------
# the campaign


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The engine's options of ``hil sweep``."""
    parser.add_argument("--engine", choices=("local", "dask"), default="local",
                        help="where missions run: local threads (default) or a Dask cluster")
    parser.add_argument("--address", default=None, metavar="tcp://HOST:8786",
                        help="Dask scheduler (default DASK_SCHEDULER_ADDRESS, else a LocalCluster of --jobs workers)")
    parser.add_argument("--retries", type=int, default=2, help="extra attempts of a failed mission (default 2)")
    parser.add_argument("--resume", action="store_true",
                        help="skip seeds campaign.jsonl records done for the same scenario and code version")


def run(scenario: str, seeds: list[int], out: Path, *, engine: str = "local", jobs: int = 1, retries: int = 2,
        address: str | None = None, resume: bool = False, iq: bool = False,
        report: Callable[[str], None] = print) -> tuple[dict[int, dict], dict[int, dict]]:
    """Fly ``seeds`` of ``scenario`` into ``out``; → (summaries of the seeds done, records of the failed)."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    digest, code = scenario_digest(scenario), code_version()
    records = Records(out, scenario, digest, code)
    summaries: dict[int, dict] = {}
    if resume:
        for seed in sorted(set(seeds) & set(records.done(out))):
            summaries[seed] = json.loads((out / f"seed{seed}" / "summary.json").read_text())
        report(f"resume: {len(summaries)} of {len(seeds)} seeds already done ({code}, scenario {digest}), "
               f"flying {len(seeds) - len(summaries)}")
    arg = mission_scenario_arg(scenario)
    todo = [Mission(arg, s, str(out / f"seed{s}"), iq) for s in seeds if s not in summaries]
    failed: dict[int, dict] = {}
    t0, n_done, total = time.monotonic(), 0, len(todo)

    def on_result(m: Mission, outcome: dict[str, Any]) -> None:
        nonlocal n_done
        n_done += 1
        rec = records.append(m.seed, outcome, engine)
        elapsed = time.monotonic() - t0
        eta = elapsed / n_done * (total - n_done)
        where = f"attempt {rec['attempts']}, {rec['host'] or '?'}"
        if rec["worker_code"] and rec["worker_code"] != code:
            where += f", worker code {rec['worker_code']} ≠ {code}!"
        if outcome["status"] == "done":
            s = summaries[m.seed] = outcome["summary"]
            path = out / f"seed{m.seed}" / "summary.json"
            if not path.is_file():  # flown on a host that does not share OUT: keep its summary here
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(s, indent=2) + "\n")
            ms, pl = s["mean_error_m"]["mean_shift"]["all"], s["mean_error_m"]["path_loss"]["all"]
            line = (f"seed {m.seed}: {s['phase']}, found {s['n_found']}/{s['n_ues']}, mean error mean-shift "
                    f"{'-' if ms is None else f'{ms:.1f} m'}, path-loss {'-' if pl is None else f'{pl:.1f} m'} "
                    f"({where}, {rec['wall_s']:.0f} s)")
        else:
            failed[m.seed] = rec
            line = f"seed {m.seed}: FAILED after {rec['attempts']} attempts: {rec.get('error')}"
        report(f"[{n_done}/{total}] {line}; {elapsed:.0f} s elapsed, ~{eta:.0f} s left")

    if todo:
        if engine == "dask":
            run_dask(todo, jobs, retries, on_result, address=address, log=report)
        else:
            run_local(todo, jobs, retries, on_result)
    for seed in summaries:  # what killed attempts left behind
        for stale in out.glob(f".seed{seed}.part-*"):
            shutil.rmtree(stale, ignore_errors=True)
    return summaries, failed


# --------------------------------------------------------------------------------------------------------------
# the second task type: chunks of link-level trials (hil figure), a function applied to picklable tasks


def _task_env() -> None:
    """One BLAS/OpenMP thread in a local worker process (each worker is one core's worth of trials)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    from threadpoolctl import threadpool_limits  # a forked worker inherits a BLAS started with its threads:

    threadpool_limits(1)  # the variables alone do not reach it


def run_tasks(fn: Callable[[Any], Any], tasks: list[Any], on_result: Callable[[Any, Any], None], *,
              engine: str = "local", jobs: int = 1, retries: int = 2, address: str | None = None,
              log: Callable[[str], None] = print) -> None:
    """Apply ``fn`` to every task and call ``on_result(task, result)`` in the calling thread as results arrive.

    ``fn`` and the tasks must be picklable (a module-level function, frozen dataclasses): the link-level trials of
    ``hil figure`` are ``tools.linklevel.run_chunk`` over ``Chunk``s. Local engine: in this process when ``jobs``
    is 1, else a pool of ``jobs`` worker processes; dask: one task per item on the scheduler at ``address`` (as
    :func:`dask_address`) or a LocalCluster of ``jobs`` single-threaded workers, ``retries`` extra attempts (a
    worker lost mid-task makes the scheduler run it elsewhere). A task that still fails raises its exception.
    """
    if engine == "local":
        if jobs <= 1:
            for t in tasks:
                on_result(t, fn(t))
            return
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs, initializer=_task_env) as pool:
            pending = {pool.submit(fn, t): t for t in tasks}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    on_result(pending.pop(fut), fut.result())
        return
    if engine != "dask":
        raise ValueError(f"engine {engine!r}: not 'local' or 'dask'")
    with dask_client(address, jobs, log) as client:
        from distributed import as_completed

        run_id = uuid.uuid4().hex[:8]
        futures = {client.submit(fn, t, key=f"task-{run_id}-{i}", pure=False, retries=retries): t
                   for i, t in enumerate(tasks)}
        for fut in as_completed(futures):
            on_result(futures[fut], fut.result())
            fut.release()
