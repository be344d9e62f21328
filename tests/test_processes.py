"""A build that is killed, terminated or interrupted leaves no process of its own and no folder."""

import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import EXAMPLE


def session_processes(sid: int) -> list[tuple[int, str]]:
    """(pid, state) of every process in session sid (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        state, session = fields[0], int(fields[3])
        if session == sid:
            out.append((int(entry), state))
    return out


def alive(sid: int) -> list[int]:
    return [pid for pid, state in session_processes(sid) if state not in ("Z", "X")]


def _as_from_a_terminal() -> None:
    """A command typed at a terminal starts with Ctrl-C's default action; a test run launched in the
    background of a non-interactive shell inherits SIGINT ignored (POSIX), which the build keeps."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("how, code", [("SIGKILL", -9), ("SIGTERM", 143), ("Ctrl-C", 130)])
def test_killed_build_leaves_no_process_and_no_folder(how, code, tmp_path):
    out = tmp_path / "twin"
    env = dict(os.environ, MUJOCO_GL="osmesa", REAL2SIM_CACHE=str(tmp_path / "cache"))
    # A finer reconstruction grid keeps both workers busy for tens of seconds: the example alone
    # now builds in ~10 s, and the signal must arrive while the objects are still being built.
    proc = subprocess.Popen([sys.executable, "-m", "real2sim.cli", "build", str(EXAMPLE), "--out", str(out),
                             "--workers", "2", "--recon.grid-cells", "120"], start_new_session=True,
                            stdout=subprocess.DEVNULL, preexec_fn=_as_from_a_terminal,
                            stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    try:
        deadline = time.time() + 120
        while len([p for p in alive(proc.pid) if p != proc.pid]) < 2:  # both pool workers at work
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read().decode()[-2000:]
            time.sleep(0.1)
        time.sleep(1.0)
        if how == "Ctrl-C":  # the terminal sends SIGINT to the whole foreground process group
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, getattr(signal, how))
        assert proc.wait(timeout=60) == code, proc.stderr.read().decode()[-2000:]
        deadline = time.time() + 10
        while alive(proc.pid) and time.time() < deadline:
            time.sleep(0.1)
        assert alive(proc.pid) == [], session_processes(proc.pid)
        assert not out.exists() and not list(tmp_path.glob(".twin.*"))
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
