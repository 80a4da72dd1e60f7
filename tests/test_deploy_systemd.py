"""systemd integration: the unit passes ``systemd-analyze verify``; the sd_notify client speaks the
protocol (path and abstract sockets, WATCHDOG_PID); the app, run as a real subprocess with
NOTIFY_SOCKET on a test-owned socket, sends READY, periodic WATCHDOG=1, STATUS and STOPPING, and
its pings stop while the control loop is stalled on purpose (test hook, COMPANION_TEST_HOOKS=1)."""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_deploy_helpers import PX4_CONFIG, ROOT, NotifyListener, start_app, stop_app

from companion.runtime.sdnotify import (
    JournalFormatter,
    ProgressWatchdog,
    SdNotify,
    watchdog_timeout_s,
)

UNIT = ROOT / "systemd" / "slung-load-companion.service"
UNIT_EXEC = "/usr/local/bin/companion"


# -- the unit ------------------------------------------------------------------------------------
@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_verifies(tmp_path: Path) -> None:
    """``systemd-analyze verify`` on the unit, with ExecStart pointing at a real executable
    launcher of this checkout (verify checks that the binary exists). verify exits 0 even on
    unknown keys and unparsable values, so any message about this unit is a failure too."""
    text = UNIT.read_text()
    assert f"ExecStart={UNIT_EXEC} run --config /etc/slung-load-companion/config.yaml" in text
    launcher = tmp_path / "companion"
    launcher.write_text(
        f'#!/bin/sh\nPYTHONPATH={ROOT} exec {sys.executable} -m companion.cli "$@"\n'
    )
    launcher.chmod(0o755)
    # The launcher is a working entry point, not a stand-in that merely exists.
    help_out = subprocess.run([str(launcher), "run", "--help"], capture_output=True, text=True)
    assert help_out.returncode == 0 and "--config" in help_out.stdout
    unit = tmp_path / UNIT.name
    unit.write_text(text.replace(f"ExecStart={UNIT_EXEC} ", f"ExecStart={launcher} "))
    res = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    ours = [
        ln for ln in (res.stdout + res.stderr).splitlines() if UNIT.name in ln or str(unit) in ln
    ]
    assert res.returncode == 0, res.stdout + res.stderr
    assert not ours, "\n".join(ours)
    for key in (
        "Type=notify",
        "WatchdogSec=2",
        "Restart=on-failure",
        "NotifyAccess=main",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "SupplementaryGroups=dialout",
        "DeviceAllow=char-ttyACM rw",
        "DeviceAllow=char-ttyUSB rw",
        "ExecReload=/bin/kill -HUP $MAINPID",
        "User=companion",
    ):
        assert key in text.splitlines(), key


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_verify_check_catches_a_broken_unit(tmp_path: Path) -> None:
    """The check above is not vacuous: a typo'd key in a copy of the unit is reported."""
    unit = tmp_path / UNIT.name
    unit.write_text(
        UNIT.read_text()
        .replace(f"ExecStart={UNIT_EXEC} ", "ExecStart=/bin/true ")
        .replace("WatchdogSec=2", "WatchdogSecs=2")
    )
    res = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True
    )
    assert "WatchdogSecs" in res.stdout + res.stderr


# -- the client ----------------------------------------------------------------------------------
def test_notify_path_and_abstract_socket(tmp_path: Path) -> None:
    path = tmp_path / "n.sock"
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(path))
    rx.settimeout(1.0)
    n = SdNotify.from_env({"NOTIFY_SOCKET": str(path)})
    assert n.ready("up") and rx.recv(100) == b"READY=1\nSTATUS=up"
    assert n.status("two\nlines") and rx.recv(100) == b"STATUS=two lines"
    n.close()
    rx.close()

    name = f"companion-test-{os.getpid()}"
    arx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    arx.bind("\0" + name)
    arx.settimeout(1.0)
    a = SdNotify.from_env({"NOTIFY_SOCKET": "@" + name})
    assert a.watchdog() and arx.recv(100) == b"WATCHDOG=1"
    assert a.stopping() and arx.recv(100) == b"STOPPING=1"
    a.close()
    arx.close()

    off = SdNotify.from_env({})
    assert not off.enabled and not off.ready()
    gone = SdNotify.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")})
    assert not gone.ready() and gone.errors == 1  # never raises


def test_watchdog_env() -> None:
    assert watchdog_timeout_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_timeout_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, pid=7) is None
    assert watchdog_timeout_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "7"}, pid=7) == 0.5
    assert watchdog_timeout_s({"WATCHDOG_USEC": "x"}) is None
    assert watchdog_timeout_s({}) is None


class _Counter:
    def __init__(self) -> None:
        self.n = 0

    def watchdog(self) -> bool:
        self.n += 1
        return True


def test_progress_watchdog_needs_progress() -> None:
    """Half-interval pacing, and no ping without a completed cycle however much time passes."""
    now = [0.0]
    sink = _Counter()
    wd = ProgressWatchdog(sink, 2.0, clock=lambda: now[0])  # type: ignore[arg-type]
    assert wd.poll(1) and sink.n == 1
    now[0] = 0.5
    assert not wd.poll(2)  # too early
    now[0] = 1.0
    assert wd.poll(3) and sink.n == 2
    for k in range(10):  # stalled: the counter stays at 3
        now[0] = 2.0 + k
        assert not wd.poll(3)
    assert sink.n == 2
    now[0] = 20.0
    assert wd.poll(4) and sink.n == 3


def test_journal_formatter_one_line_with_priority() -> None:
    f = JournalFormatter()
    rec = logging.LogRecord("companion.x", logging.WARNING, "", 0, "a\nb", None, None)
    assert f.format(rec) == "<4>companion.x: a | b"
    rec = logging.LogRecord("companion.x", logging.ERROR, "", 0, "bad", None, None)
    assert f.format(rec) == "<3>companion.x: bad"


# -- the app -------------------------------------------------------------------------------------
WATCHDOG_USEC = 400_000  # 0.4 s: pings every 0.2 s
STALL_S = 1.5


def test_app_ready_watchdog_and_stall(tmp_path: Path) -> None:
    """Dry run (no autopilot) without mocap: the loop runs in WAIT_MOCAP. READY=1, then WATCHDOG=1
    about every 0.2 s; SIGUSR1 blocks the loop for 1.5 s and the pings stop for that long, then
    come back; SIGTERM gives STOPPING=1."""
    listener = NotifyListener(tmp_path / "notify.sock")
    from test_deploy_helpers import free_udp_port

    proc = start_app(
        tmp_path,
        PX4_CONFIG,
        ["--dry-run", "--mocap-listen", f"127.0.0.1:{free_udp_port()}", "--log", "f.csv"],
        env={
            "NOTIFY_SOCKET": str(listener.path),
            "WATCHDOG_USEC": str(WATCHDOG_USEC),
            "COMPANION_TEST_HOOKS": "1",
            "COMPANION_TEST_STALL_S": str(STALL_S),
        },
    )
    try:
        t_ready = listener.wait_for("READY=1", 10.0)
        assert t_ready is not None, "no READY=1"
        time.sleep(1.5)
        before = [t for t in listener.times("WATCHDOG=1") if t >= t_ready]
        assert len(before) >= 5, before
        gaps = [b - a for a, b in zip(before, before[1:])]
        assert max(gaps) < 0.35 and min(gaps) > 0.15, gaps

        t_stall = time.monotonic()
        proc.send_signal(signal.SIGUSR1)
        time.sleep(STALL_S + 1.0)
        after = [t for t in listener.times("WATCHDOG=1") if t > t_stall]
        assert after, "pings did not resume after the stall"
        # The longest silence spans the stall: no ping while the loop was blocked.
        pings = [t for t in listener.times("WATCHDOG=1") if t >= t_ready]
        silence = max(b - a for a, b in zip(pings, pings[1:]))
        assert silence > STALL_S - 0.1, silence
        assert silence > 2 * WATCHDOG_USEC / 1e6  # long enough for systemd to act
        assert sum(1 for t in pings if t_stall + 0.25 < t < t_stall + STALL_S - 0.1) == 0
        resumed = [t for t in pings if t > t_stall + STALL_S]
        assert len(resumed) >= 3, resumed
    finally:
        rc, out, err = stop_app(proc)
        listener.close()
    lines = listener.lines()
    assert "STOPPING=1" in lines, lines
    assert any(ln.startswith("STATUS=WAIT_MOCAP") for ln in lines), lines
    assert "test hook: stalling the control loop" in err
    assert rc == 0, err[-2000:]
    print(
        f"pings before stall {len(before)} (gaps {min(gaps):.3f}..{max(gaps):.3f} s), "
        f"silence {silence:.3f} s for a {STALL_S} s stall, {len(resumed)} after"
    )


def test_no_test_hook_without_env(tmp_path: Path) -> None:
    """Without COMPANION_TEST_HOOKS the stall hook is not installed (SIGUSR1 keeps its default
    action: the process dies from it rather than stalling)."""
    listener = NotifyListener(tmp_path / "notify.sock")
    from test_deploy_helpers import free_udp_port

    proc = start_app(
        tmp_path,
        PX4_CONFIG,
        ["--dry-run", "--mocap-listen", f"127.0.0.1:{free_udp_port()}", "--log", "f.csv"],
        env={"NOTIFY_SOCKET": str(listener.path)},
    )
    try:
        assert listener.wait_for("READY=1", 10.0) is not None
        assert not listener.times("WATCHDOG=1")  # no WATCHDOG_USEC, no pings
        proc.send_signal(signal.SIGUSR1)
        proc.wait(5.0)
        assert proc.returncode == -signal.SIGUSR1
    finally:
        stop_app(proc)
        listener.close()
