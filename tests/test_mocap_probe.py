"""``companion mocap-probe`` as a real subprocess fed by a test sender on 127.0.0.1."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading

import pytest
from mocap_packets import qslm_body, qslm_packet, vicon_object, vicon_packet

TIMEOUT = 30.0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def probe(*argv: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "mocap-probe", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def feed(proc: subprocess.Popen, port: int, make) -> tuple[str, str]:
    """Send ``make(seq)`` every 20 ms until the probe exits."""
    stop = threading.Event()

    def run() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            seq = 1
            while not stop.wait(0.02):
                s.sendto(make(seq), ("127.0.0.1", port))
                seq += 1

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    finally:
        stop.set()
        t.join(2.0)
        if proc.poll() is None:
            proc.kill()
    return out, err


def test_qslm_json_three_frames():
    port = free_port()
    proc = probe(
        "--format",
        "qslm",
        "--listen",
        f"127.0.0.1:{port}",
        "--json",
        "--count",
        "3",
        "--timeout",
        "20",
    )
    make = lambda seq: qslm_packet(  # noqa: E731
        seq, seq * 1000, [qslm_body(1, (1.0, 2.0, -1.2)), qslm_body(2, (1, 2, -0.6), valid=False)]
    )
    out, err = feed(proc, port, make)
    assert proc.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 3
    seqs = []
    for line in lines:
        obj = json.loads(line)
        assert set(obj) == {"frame", "bodies"}
        seqs.append(obj["frame"])
        a, b = obj["bodies"]
        assert set(a) == {"id", "name", "valid", "position_ned", "quaternion_wxyz"}
        assert a["id"] == 1 and a["valid"] is True and b["valid"] is False
        assert a["position_ned"] == pytest.approx([1.0, 2.0, -1.2], abs=1e-6)
        assert a["quaternion_wxyz"] == pytest.approx([1, 0, 0, 0])
    assert seqs == sorted(seqs)


def test_vicon_text_output_in_ned():
    port = free_port()
    proc = probe(
        "--format", "vicon", "--listen", f"127.0.0.1:{port}", "--count", "2", "--timeout", "20"
    )
    make = lambda seq: vicon_packet(  # noqa: E731
        seq, [vicon_object("quad", (0.0, 0.0, 1200.0), (0.0, 0.0, math.radians(30)))]
    )
    out, err = feed(proc, port, make)
    assert proc.returncode == 0, err
    assert "'quad'" in out and "-1.200" in out and "yaw   -30.0" in out
    assert "Hz" in out and "gaps" in out


def test_timeout_without_frames_exits_1():
    proc = probe("--listen", f"127.0.0.1:{free_port()}", "--timeout", "0.3", "--json")
    out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 1 and out == "" and "no frames" in err


def test_port_in_use_exits_2_with_one_line():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        proc = probe("--listen", f"127.0.0.1:{port}", "--timeout", "5")
        out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 2
    assert len(err.strip().splitlines()) == 1 and "cannot listen" in err


@pytest.mark.parametrize(
    "argv",
    [["--listen", "nonsense"], ["--format", "xyz"], ["--natnet-version", "2.9"], ["--count", "0"]],
)
def test_bad_arguments_exit_2(argv):
    proc = probe(*argv, "--timeout", "1")
    proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 2
