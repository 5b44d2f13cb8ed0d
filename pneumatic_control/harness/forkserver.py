"""Start ``python -m MODULE ARGS...`` processes forked from a warm parent.

Why: starting a node here costs about 1 s of CPU before it publishes (two interpreter starts
through the ROS wheels' bootstrapper, numpy, numba's cached kernels, rclpy), so four node
processes on a 2-core machine take about 2.4 s to come up, and they come up spread over that
time. Fast DDS (2.14, as ``rmw_fastrtps`` configures it) then connects participants created
within about 0.5 s of each other at once (their five start-up announcements, 0.1 s apart,
cross), and a later one only at an earlier one's next periodic announcement: up to 3 s more
(docs/ROS.md "Start-up"). A :class:`ForkServer` imports the package once (no rclpy context,
so no DDS thread exists when it forks); each :meth:`ForkServer.popen` forks a child that sets
the given environment, working directory, standard streams and process group and runs the
module as ``python -m`` would (``runpy``, ``sys.argv``, exit status). Children of one call
start within milliseconds, so their participants connect at once.

The children are real processes running the real ``main``; what they skip is the interpreter
start and the imports. They are the server's children: :class:`ForkedProcess` offers what the
harness uses of :class:`subprocess.Popen` (``pid``, ``poll``, ``wait``, ``communicate``,
``send_signal``, ``terminate``, ``kill``, pipes), with exit statuses reported by the server.
Commands that are not ``<this python> -m MODULE ...`` run as ordinary subprocesses
(:func:`popen`). The server is a child of its creator and gets SIGKILL if the creator dies; a
child gets SIGINT if the server dies (``PR_SET_PDEATHSIG``: no orphaned 200 Hz loop).

Protocol (a ``SOCK_SEQPACKET`` socket pair): a request is one JSON message with three file
descriptors (stdin, stdout, stderr) attached; the answer ``{"pid": N}`` or ``{"error": "..."}``;
later, unasked, ``{"exit": N, "code": C}`` (C: exit status, or -S when killed by signal S).
"""
from __future__ import annotations

import array
import contextlib
import ctypes
import io
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import IO, Any, Iterator, Mapping, Sequence

from pneumatic_control.errors import UsageError

#: Modules the server imports before it answers (the nodes, the recorder, the replayer and
#: what they import: numpy, numba kernels, rclpy without a context).
PRELOAD = (
    "rclpy", "rclpy.node", "rclpy.executors",
    "pneumatic_sim.nodes.plant_node", "pneumatic_control.nodes.eso_node",
    "pneumatic_control.nodes.reference_node", "pneumatic_control.nodes.controller_node",
    "pneumatic_control.nodes.graph_node", "pneumatic_control.bag.recorder", "pneumatic_control.bag.replay",
    "pneumatic_control.cli.main",
)
_MAX_MSG = 1 << 20
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_PR_SET_PDEATHSIG = 1


def _pdeathsig(sig: int) -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig))
    except OSError:
        pass


def _send(sock: socket.socket, obj: Mapping[str, Any], fds: Sequence[int] = ()) -> None:
    data = json.dumps(obj).encode()
    anc = [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", fds).tobytes())] if fds else []
    sock.sendmsg([data], anc)


def _recv(sock: socket.socket) -> tuple[dict[str, Any] | None, list[int]]:
    data, anc, _, _ = sock.recvmsg(_MAX_MSG, socket.CMSG_SPACE(3 * array.array("i").itemsize))
    fds: list[int] = []
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            a = array.array("i")
            a.frombytes(payload[: len(payload) - len(payload) % a.itemsize])
            fds += list(a)
    return (json.loads(data) if data else None), fds


class ForkedProcess:
    """A child of a :class:`ForkServer`, used like :class:`subprocess.Popen`."""

    def __init__(self, args: Sequence[str], pid: int, server: "ForkServer",
                 pipes: Mapping[str, IO[Any] | None]) -> None:
        self.args, self.pid, self._server = list(args), pid, server
        self.stdin, self.stdout, self.stderr = pipes.get("stdin"), pipes.get("stdout"), pipes.get("stderr")
        self.returncode: int | None = None

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._server._wait_exit(self, timeout):
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode  # type: ignore[return-value]

    def communicate(self, input: Any = None, timeout: float | None = None) -> tuple[Any, Any]:
        """Write ``input``, read stdout and stderr to their ends, wait (as Popen does)."""
        if self.stdin is not None:
            with contextlib.suppress(BrokenPipeError):
                if input:
                    self.stdin.write(input)
                self.stdin.close()
        out: dict[str, list[Any]] = {"stdout": [], "stderr": []}
        readers = []
        for name in out:
            stream = getattr(self, name)
            if stream is not None:
                t = threading.Thread(target=lambda s=stream, o=out[name]: o.append(s.read()), daemon=True)
                t.start()
                readers.append(t)
        deadline = None if timeout is None else time.monotonic() + timeout
        for t in readers:
            t.join(None if deadline is None else max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout)
        self.wait(None if deadline is None else max(0.0, deadline - time.monotonic()))
        return tuple((v[0] if v else None) if getattr(self, k) is not None else None  # type: ignore[return-value]
                     for k, v in out.items())

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __enter__(self) -> "ForkedProcess":
        return self

    def __exit__(self, *exc: Any) -> None:
        for s in (self.stdin, self.stdout, self.stderr):
            if s is not None:
                s.close()
        self.wait()


class ForkServer:
    """A warm parent that forks ``python -m`` children (module docstring).

    Args:
        preload: modules to import before forking.
        env: environment of the server itself (default: this process's).
        start_timeout: s allowed for the imports.

    Raises:
        UsageError: the server did not start (its output is in the message).
    """

    def __init__(self, *, preload: Sequence[str] = PRELOAD, env: Mapping[str, str] | None = None,
                 start_timeout: float = 120.0) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        server_env = dict(os.environ if env is None else env)
        server_env["PYTHONPATH"] = os.pathsep.join(  # (the package this process imports, first)
            [_PACKAGE_ROOT] + [p for p in server_env.get("PYTHONPATH", "").split(os.pathsep) if p])
        self._proc = subprocess.Popen(
            [sys.executable, "-c", f"from {__name__} import _main; _main()", str(theirs.fileno()), *preload],
            pass_fds=[theirs.fileno()],
            env=server_env, stdin=subprocess.DEVNULL,
            preexec_fn=lambda: _pdeathsig(signal.SIGKILL))
        theirs.close()
        ours.settimeout(start_timeout)
        try:
            hello, _ = _recv(ours)
        except (OSError, ValueError) as exc:
            self._proc.kill()
            raise UsageError(f"fork server did not start: {exc}") from exc
        if not hello or hello.get("ready") is not True:
            self._proc.kill()
            raise UsageError(f"fork server did not start: {hello}")
        ours.settimeout(None)
        self._lock = threading.Lock()  # one request at a time
        self._cond = threading.Condition()
        self._replies: list[dict[str, Any]] = []
        self._exits: dict[int, int] = {}
        self._closed = False
        self._reader = threading.Thread(target=self._read, name="forkserver-reader", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self._proc.pid

    def can_fork(self, cmd: Sequence[str]) -> bool:
        """``cmd`` is ``<this python> -m MODULE ...`` or ``<this python> SCRIPT.py ...``."""
        return (len(cmd) >= 2 and not self._closed
                and os.path.abspath(str(cmd[0])) == os.path.abspath(sys.executable)
                and ((cmd[1] == "-m" and len(cmd) >= 3) or str(cmd[1]).endswith(".py")))

    def popen(self, cmd: Sequence[str], *, env: Mapping[str, str] | None = None, cwd: str | os.PathLike | None = None,
              stdin: Any = None, stdout: Any = None, stderr: Any = None, text: bool = False,
              process_group: int | None = None, start_new_session: bool = False) -> ForkedProcess:
        """Fork ``cmd`` (``python -m MODULE ARGS...`` or ``python SCRIPT.py ARGS...``); arguments
        as :class:`subprocess.Popen`'s (``PIPE``, ``DEVNULL``, ``STDOUT``, a file object or
        descriptor, None: ours)."""
        if not self.can_fork(cmd):
            raise UsageError(f"the fork server runs '{sys.executable} -m MODULE ...' or "
                             f"'{sys.executable} SCRIPT.py ...' only, not {list(cmd)}")
        mine: list[int] = []   # our ends of pipes
        theirs: list[int] = []  # the child's descriptors, closed here once sent
        try:
            fds, ends = self._streams(stdin, stdout, stderr, mine, theirs)
            module = cmd[1] == "-m"
            req = {"module" if module else "script": str(cmd[2] if module else os.path.abspath(cmd[1])),
                   "args": list(map(str, cmd[3:] if module else cmd[2:])),
                   "env": dict(os.environ if env is None else env),
                   "cwd": os.fspath(cwd) if cwd is not None else os.getcwd(), "pgid": process_group,
                   "session": bool(start_new_session)}
            with self._lock:
                _send(self._sock, req, fds)
                reply = self._reply()
        except BaseException:
            for fd in mine:
                os.close(fd)
            raise
        finally:
            for fd in theirs:
                os.close(fd)
        if "pid" not in reply:
            for fd in mine:
                os.close(fd)
            raise UsageError(f"fork server could not start {list(cmd)}: {reply.get('error')}")
        pipes = {name: (os.fdopen(fd, ("w" if name == "stdin" else "r") + ("" if text else "b"),
                                  **({"buffering": 1} if text and name == "stdin" else {})) if fd is not None else None)
                 for name, fd in ends.items()}
        return ForkedProcess(cmd, int(reply["pid"]), self, pipes)

    @staticmethod
    def _streams(stdin: Any, stdout: Any, stderr: Any, mine: list[int], theirs: list[int]
                 ) -> tuple[list[int], dict[str, int | None]]:
        fds: list[int] = []
        ends: dict[str, int | None] = {}
        for i, (name, spec) in enumerate((("stdin", stdin), ("stdout", stdout), ("stderr", stderr))):
            ends[name] = None
            if spec == subprocess.STDOUT and name == "stderr":
                fds.append(fds[1])
            elif spec == subprocess.PIPE:
                r, w = os.pipe()
                mine.append(r if name != "stdin" else w)
                theirs.append(w if name != "stdin" else r)
                ends[name] = mine[-1]
                fds.append(theirs[-1])
            elif spec == subprocess.DEVNULL:
                theirs.append(os.open(os.devnull, os.O_RDWR))
                fds.append(theirs[-1])
            elif spec is None:
                fds.append(i)
            elif isinstance(spec, int):
                fds.append(spec)
            else:
                fds.append(spec.fileno())
        return fds, ends

    def _reply(self) -> dict[str, Any]:
        with self._cond:
            while not self._replies:
                if self._closed:
                    return {"error": "the fork server has exited"}
                self._cond.wait(1.0)
            return self._replies.pop(0)

    def _read(self) -> None:
        while True:
            try:
                msg, fds = _recv(self._sock)
            except (OSError, ValueError):
                msg = None
            with self._cond:
                if msg is None:
                    self._closed = True
                    self._cond.notify_all()
                    return
                if "exit" in msg:
                    self._exits[int(msg["exit"])] = int(msg["code"])
                else:
                    self._replies.append(msg)
                self._cond.notify_all()

    def _wait_exit(self, proc: ForkedProcess, timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while proc.pid not in self._exits:
                if self._closed:  # the server is gone: it can no longer tell; ask the kernel
                    if not os.path.exists(f"/proc/{proc.pid}"):
                        self._exits[proc.pid] = -signal.SIGKILL
                        break
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(0.2 if left is None else min(left, 0.2))
            proc.returncode = self._exits.pop(proc.pid)
        return True

    def close(self, timeout: float = 10.0) -> None:
        """Stop the server (children still running get SIGINT from its exit)."""
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout)
        self._sock.close()

    def __enter__(self) -> "ForkServer":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_ACTIVE: list[ForkServer] = []


@contextlib.contextmanager
def use(server: ForkServer) -> Iterator[ForkServer]:
    """Within this block :func:`popen` (and so the harness) forks from ``server``."""
    _ACTIVE.append(server)
    try:
        yield server
    finally:
        _ACTIVE.remove(server)


def active() -> ForkServer | None:
    return _ACTIVE[-1] if _ACTIVE else None


def popen(cmd: Sequence[str], **kw: Any) -> "subprocess.Popen[Any] | ForkedProcess":
    """:class:`subprocess.Popen`, or a fork of the active server (:func:`use`) when it can run
    ``cmd`` and only the arguments it knows are given."""
    server = active()
    known = {"env", "cwd", "stdin", "stdout", "stderr", "text", "process_group", "start_new_session"}
    if server is not None and server.can_fork(cmd) and set(kw) <= known | {"preexec_fn"}:
        kw.pop("preexec_fn", None)  # (the server's children get SIGINT when it dies)
        return server.popen(cmd, **kw)
    return subprocess.Popen(cmd, **kw)


def run(cmd: Sequence[str], *, input: Any = None, capture_output: bool = False, timeout: float | None = None,
        check: bool = False, **kw: Any) -> subprocess.CompletedProcess:
    """:func:`subprocess.run` through :func:`popen` (forked when the active server can)."""
    if capture_output:
        kw["stdout"] = kw["stderr"] = subprocess.PIPE
    if input is not None:
        kw["stdin"] = subprocess.PIPE
    p = popen(cmd, **kw)
    try:
        out, err = p.communicate(input, timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise
    if check and p.returncode:
        raise subprocess.CalledProcessError(p.returncode, list(cmd), out, err)
    return subprocess.CompletedProcess(list(cmd), p.returncode, out, err)


# ---------------------------------------------------------------- the server side

def _child(req: Mapping[str, Any], fds: Sequence[int], sock: socket.socket, wake: int) -> None:
    """In the forked child: become ``python -m MODULE ARGS...``; never returns."""
    import atexit
    import runpy
    import traceback

    code = 1
    try:
        signal.set_wakeup_fd(-1)
        os.close(wake)
        sock.close()
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if req.get("session"):
            os.setsid()
        elif req.get("pgid") is not None:
            os.setpgid(0, int(req["pgid"]))
        _pdeathsig(signal.SIGINT)
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
        for fd in set(fds):
            if fd > 2:
                os.close(fd)
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=True,
                                      write_through="PYTHONUNBUFFERED" in os.environ)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), line_buffering=True,
                                      write_through=True, errors="backslashreplace")
        if "script" in req:  # (as ``python SCRIPT.py``: its directory first on the path)
            sys.argv = [req["script"], *req["args"]]
            sys.path.insert(0, os.path.dirname(req["script"]))
            runpy.run_path(req["script"], run_name="__main__")
        else:
            sys.argv = [req["module"], *req["args"]]
            sys.modules.pop(req["module"], None)  # (not imported yet, as in a fresh ``python -m``)
            runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
        if not isinstance(exc.code, (int, type(None))):
            print(exc.code, file=sys.stderr)
    except KeyboardInterrupt:  # as the interpreter does: the traceback, then die of SIGINT
        traceback.print_exc()
        code = -signal.SIGINT
    except BaseException:
        traceback.print_exc()
    finally:
        with contextlib.suppress(BaseException):
            atexit._run_exitfuncs()
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        if code == -signal.SIGINT:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
        os._exit(code & 0xFF)


def _warm() -> None:
    """Load the compiled kernels the nodes load at construction (plant, observer, both
    controllers, the trajectories), so a child does not load them again (about 0.4 s of CPU)."""
    from pneumatic_control.core.controllers import make_controller, resolve_gains
    from pneumatic_control.core.eso import ESO
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_msgs_py.samples import Estimate, Measurement, Reference
    from pneumatic_sim.plant import Plant

    sc, dt = get_scenario("1"), 0.005
    plant = Plant(sc.plant)
    plant.step(0.0, dt), plant.truth
    sc.reference.sample(0.0)
    model, m = DesignModel(sc.plant), Measurement(0.0, 3e5, 3e5, 0.0)
    eso = ESO(model, bandwidth=100.0, dt=dt)
    eso.reset(m), eso.update(m, dt)
    for name in ("bsmc", "pid"):
        make_controller(name, model=model, gains=resolve_gains(name, sc.controller_preset)).step(
            Reference(0.0, 0.0, 0.0, 0.0), m, Estimate(0.0, 0.0, 0.0, 0.0, 0.0), dt)


def _serve(sock: socket.socket, preload: Sequence[str]) -> None:
    import importlib

    _pdeathsig(signal.SIGKILL)
    for name in preload:
        importlib.import_module(name)
    _warm()
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (a Ctrl-C is for the children; we end with the socket)
    _send(sock, {"ready": True})
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(r, selectors.EVENT_READ)
    children: set[int] = set()
    while True:
        for key, _ in sel.select(1.0):
            if key.fileobj is r:
                with contextlib.suppress(BlockingIOError):
                    os.read(r, 4096)
                continue
            try:
                req, fds = _recv(sock)
            except (OSError, ValueError):
                req, fds = None, []
            if req is None:
                return
            sys.stdout.flush()
            sys.stderr.flush()
            try:
                pid = os.fork()
            except OSError as exc:
                _send(sock, {"error": str(exc)})
                pid = -1
            if pid == 0:
                _child(req, fds, sock, w)
            for fd in set(fds):
                if fd > 2:
                    os.close(fd)
            if pid > 0:
                if req.get("pgid") is not None and not req.get("session"):
                    with contextlib.suppress(OSError):
                        os.setpgid(pid, int(req["pgid"]) or pid)
                children.add(pid)
                _send(sock, {"pid": pid})
        _reap(sock, children)


def _reap(sock: socket.socket, children: set[int]) -> None:
    for pid in list(children):
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            done, status = pid, 0
        if done:
            children.discard(pid)
            _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def _main() -> None:  # (``python -c``: this module must not run as ``__main__`` of itself)
    _serve(socket.socket(fileno=int(sys.argv[1])), sys.argv[2:])
