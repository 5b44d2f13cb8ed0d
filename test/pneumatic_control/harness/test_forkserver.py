"""The fork server runs ``python -m`` / ``python SCRIPT.py`` as a fresh interpreter would: argv,
environment, working directory, standard streams, exit status, signals, process groups."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pneumatic_control.errors import UsageError
from pneumatic_control.harness import forkserver

SCRIPT = textwrap.dedent("""
    import os, sys, time
    mode = sys.argv[1]
    if mode == "echo":
        print("argv", sys.argv[2:], "cwd", os.getcwd(), "var", os.environ.get("FS_TEST_VAR"))
        print("err line", file=sys.stderr)
        print("stdin", sys.stdin.read().strip())
        sys.exit(int(sys.argv[2]))
    if mode == "sleep":
        print("pgid", os.getpgid(0), "sid", os.getsid(0), flush=True)
        time.sleep(60)
    if mode == "raise":
        raise RuntimeError("boom")
""")


@pytest.fixture(scope="module")
def server():
    with forkserver.ForkServer(preload=()) as s:
        yield s


@pytest.fixture
def script(tmp_path: Path) -> Path:
    path = tmp_path / "child.py"
    path.write_text(SCRIPT)
    return path


def test_a_script_gets_argv_env_cwd_streams_and_its_exit_status(server, script, tmp_path):
    env = dict(os.environ, FS_TEST_VAR="42")
    p = server.popen([sys.executable, str(script), "echo", "3", "x y"], env=env, cwd=tmp_path,
                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate("hello", timeout=30)
    assert p.returncode == 3
    assert out.splitlines() == [f"argv ['3', 'x y'] cwd {tmp_path} var 42", "stdin hello"]
    assert err == "err line\n"


def test_a_module_runs_as_main(server, tmp_path):
    p = server.popen([sys.executable, "-m", "json.tool"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                     stderr=subprocess.STDOUT)
    out, _ = p.communicate(b'{"a": [1, 2]}', timeout=30)
    assert (p.returncode, out.split()) == (0, [b"{", b'"a":', b"[", b"1,", b"2", b"]", b"}"])
    bad = server.popen([sys.executable, "-m", "no_such_module_here"], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT)
    out, _ = bad.communicate(timeout=30)
    assert bad.returncode == 1 and b"No module named" in out


def test_an_exception_is_printed_and_exits_1(server, script):
    p = server.popen([sys.executable, str(script), "raise"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1 and b"RuntimeError: boom" in out


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, -signal.SIGTERM), (signal.SIGKILL, -signal.SIGKILL),
                                       (signal.SIGINT, -signal.SIGINT)])
def test_signals_end_the_child_as_they_end_a_python(server, script, sig, code):
    p = server.popen([sys.executable, str(script), "sleep"], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("pgid")
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(timeout=0.2)
    assert p.poll() is None
    p.send_signal(sig)
    assert p.wait(timeout=30) == code
    p.stdout.close()


@pytest.mark.parametrize("kw, check", [
    ({}, lambda pid, pg, sid: pg == os.getpgid(0)),  # (the server's group: ours)
    ({"process_group": 0}, lambda pid, pg, sid: pg == pid),
    ({"start_new_session": True}, lambda pid, pg, sid: sid == pid and pg == pid),
])
def test_process_group_and_session(server, script, kw, check):
    p = server.popen([sys.executable, str(script), "sleep"], stdout=subprocess.PIPE, text=True, **kw)
    _, pg, _, sid = p.stdout.readline().split()
    p.kill()
    p.wait(timeout=30)
    p.stdout.close()
    assert check(p.pid, int(pg), int(sid)), (p.pid, pg, sid)


def test_other_commands_run_as_subprocesses(server):
    assert not server.can_fork(["/bin/echo", "-m", "x"])
    assert not server.can_fork([sys.executable, "-c", "print(1)"])
    with pytest.raises(UsageError, match="runs .* -m MODULE"):
        server.popen(["/bin/echo", "hi"])
    with forkserver.use(server):
        p = forkserver.popen(["/bin/echo", "hi"], stdout=subprocess.PIPE)
        assert isinstance(p, subprocess.Popen) and p.communicate(timeout=30)[0] == b"hi\n"
        q = forkserver.popen([sys.executable, "-m", "json.tool", "--help"], stdout=subprocess.DEVNULL)
        assert isinstance(q, forkserver.ForkedProcess) and q.wait(timeout=30) == 0
    assert forkserver.active() is not server


def test_children_get_sigint_when_the_server_dies(script):
    s = forkserver.ForkServer(preload=())
    p = s.popen([sys.executable, str(script), "sleep"], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("pgid")
    os.kill(s.pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while os.path.exists(f"/proc/{p.pid}") and Path(f"/proc/{p.pid}/stat").read_text().split(") ")[1][0] != "Z" \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert time.monotonic() < deadline, "child still running after its server died"
    s.close()
    p.stdout.close()
