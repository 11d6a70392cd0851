"""A bounded fuzz of the iiod server over the virtual Pluto: ~10⁴ random, garbage, truncated and over-long requests,
then a clean libiio client is served as if nothing had happened."""

from __future__ import annotations

import shutil
import socket
import subprocess
import time

import numpy as np
import pytest

from rf_emulator.iiod import IiodServer

from .test_iiod_clients import make_pluto

N_CONNECTIONS = 400
REQUESTS_PER_CONNECTION = 25
DEVICES = ["ad9361-phy", "cf-ad9361-lpc", "cf-ad9361-dds-core-lpc", "iio:device0", "iio:device3", "nodev", ""]
NUMBERS = ["0", "1", "-1", "4096", "8", "2147483648", "99999999999999999999", "-2147483649", "abc", "0x10", "1e9",
           "4294967295", "18446744073709551616"]
ATTRS = ["", "sampling_frequency", "frequency", "hardwaregain", "gain_control_mode", "rf_bandwidth", "nosuch",
         "x" * 300]
CHANNELS = ["INPUT voltage0", "OUTPUT altvoltage0", "INPUT voltage9", "OUTPUT", "DEBUG", "BUFFER", "input voltage1"]
KEYWORDS = ["VERSION", "PRINT", "ZPRINT", "HELP", "TIMEOUT", "OPEN", "CLOSE", "READ", "WRITE", "READBUF", "WRITEBUF",
            "GETTRIG", "SETTRIG", "SET", "EXIT", "version", "open", "Open", "READBUFF", "NOP", "\tREAD"]


def _request(rng: np.random.Generator) -> tuple[bytes, bool]:
    """One random request (bytes with its line end) and whether it may end the connection (EXIT, binary, huge)."""
    pick = lambda seq: seq[int(rng.integers(len(seq)))]  # noqa: E731
    kind = rng.random()
    if kind < 0.55:  # well-formed words, random arguments
        kw = pick(KEYWORDS)
        if kw in ("PRINT", "ZPRINT", "HELP") and rng.random() < 0.9:
            kw = "VERSION"  # the context XML is large: keep its share small
        words = [kw]
        if kw.upper().strip() in ("OPEN",):
            words += [pick(DEVICES), pick(NUMBERS + ["1024", "512"]), pick(["0000000f", "00000003", "ffffffff", "0",
                                                                            "zz", "000000010"])]
            if rng.random() < 0.2:
                words.append("CYCLIC")
        elif kw.upper().strip() in ("READ", "WRITE"):
            words += [pick(DEVICES), pick(CHANNELS), pick(ATTRS)]
            if kw.upper() == "WRITE":
                words.append(pick(["0", "4", "16", "-3", "2000000", "abc"]))
        elif kw.upper() in ("READBUF", "WRITEBUF"):
            words += [pick(DEVICES), pick(["0", "8", "4096", "-8", "abc", "7"])]
        elif kw.upper() in ("TIMEOUT", "CLOSE", "GETTRIG", "SETTRIG"):
            words += [pick(NUMBERS + DEVICES)]
        elif kw.upper() == "SET":
            words += [pick(DEVICES), pick(["BUFFERS_COUNT", "buffers_count", "X"]), pick(NUMBERS)]
        n_drop = int(rng.integers(0, 2)) if len(words) > 1 and rng.random() < 0.2 else 0
        words = words[: len(words) - n_drop] if n_drop else words  # truncated argument lists
        line = " ".join(words).encode()
        ending = pick([b"\r\n", b"\n"])
        if kw.upper().startswith("WRITE") and words[-1].isdigit() and 0 < int(words[-1]) <= 64:
            ending += bytes(rng.integers(32, 127, int(words[-1]), dtype=np.uint8))  # the payload it announced
        ends = kw.upper() == "EXIT" or (kw.upper().startswith("WRITE") and words[-1] in ("2000000", "-3"))
        return line + ending, ends
    if kind < 0.75:  # unknown words and printable junk
        n = int(rng.integers(1, 60))
        return bytes(rng.integers(32, 127, n, dtype=np.uint8)) + b"\r\n", False
    if kind < 0.85:  # binary garbage and control characters
        n = int(rng.integers(1, 200))
        return bytes(rng.integers(0, 256, n, dtype=np.uint8)) + b"\n", True
    if kind < 0.92:  # over-long lines
        return b"READ " + b"A" * int(rng.integers(1000, 5000)) + b"\r\n", True
    if kind < 0.97:  # blank lines and lone separators
        return pick([b"\r\n", b"\n", b"   \r\n", b"\t\n"]), False
    return b"READBUF cf-ad9361-lpc 99999999999999", False  # truncated: no line end before the connection ends


def _drain(s: socket.socket, deadline: float) -> int:
    got = 0
    while time.monotonic() < deadline:
        try:
            chunk = s.recv(1 << 16)
        except TimeoutError:
            continue
        except OSError:
            break
        if not chunk:
            break
        got += len(chunk)
    return got


@pytest.mark.slow
def test_ten_thousand_fuzzed_requests_then_a_clean_libiio_client():
    readdev, attr = shutil.which("iio_readdev"), shutil.which("iio_attr")
    if readdev is None or attr is None:
        pytest.skip("iio_readdev / iio_attr (libiio-utils) not installed")
    rng = np.random.default_rng(2026)
    srv = IiodServer(make_pluto(), port=0, stall_timeout_s=0.5).start()
    try:
        t0 = time.monotonic()
        sent = ended_early = 0
        for _ in range(N_CONNECTIONS):
            batch = []
            while len(batch) < REQUESTS_PER_CONNECTION:  # what ends a connection comes last, if at all
                req, ends = _request(rng)
                if ends and len(batch) < REQUESTS_PER_CONNECTION - 1:
                    continue
                batch.append(req)
                ended_early += ends
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=0.5)
            try:
                s.sendall(b"".join(batch))
                sent += len(batch)
                s.shutdown(socket.SHUT_WR)
            except OSError:  # the server dropped it already (garbage): its reset may beat our send
                pass
            _drain(s, time.monotonic() + 0.5)  # a huge READBUF streams until the client goes: it goes
            s.close()
        elapsed = time.monotonic() - t0
        deadline = time.time() + 5
        while srv._clients and time.time() < deadline:
            time.sleep(0.05)
        print(f"iiod fuzz: {sent} requests on {N_CONNECTIONS} connections in {elapsed:.1f} s, server parsed "
              f"{srv.stats['commands']} commands, dropped {srv.stats['dropped_clients']} clients "
              f"({ended_early} connections ended by EXIT or garbage)")
        assert sent == N_CONNECTIONS * REQUESTS_PER_CONNECTION
        assert srv.stats["commands"] >= 0.8 * sent
        assert elapsed < 20.0
        assert not srv._clients  # every fuzzing connection is gone
        # a clean client afterwards: attributes and a full buffer
        r = subprocess.run([attr, "-u", srv.uri, "-c", "ad9361-phy", "RX_LO", "frequency"], capture_output=True,
                           timeout=20, text=True)
        assert r.returncode == 0 and int(r.stdout) == 866_000_000, r.stderr
        n = 2048
        rd = subprocess.run([readdev, "-u", srv.uri, "-b", str(n), "-s", str(n), "cf-ad9361-lpc"],
                            capture_output=True, timeout=30)
        assert rd.returncode == 0 and len(rd.stdout) == n * 8, rd.stderr
        assert np.abs(np.frombuffer(rd.stdout, "<i2")).max() > 0
    finally:
        srv.stop()
