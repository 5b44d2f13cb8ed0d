#!/usr/bin/env python3
"""A warm pytest for mutation runs: cosmic-ray's test command asks it to run the tests.

Starting Python, numpy, scipy, numba and pytest for each mutant costs ~1-2 s here, more than
most mutants' tests. The server imports those once (never the project's own modules), then, for
each request, forks a child that runs ``pytest.main(args)`` in the scratch tree; the child imports
the project fresh from disk, so it sees the mutant cosmic-ray has just written. The client (the
test command) sends the pytest arguments and exits with the child's status.

    python bench/mutate_server.py serve SOCKET ROOT TIMEOUT     # started by bench/mutate.py
    python bench/mutate_server.py run SOCKET -- PYTEST_ARGS...  # cosmic-ray's test command
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys


def serve(path: str, root: str, timeout: float) -> int:
    os.environ.setdefault("NUMBA_DISABLE_JIT", "1")
    import numba  # noqa: F401  (heavy, shared by every mutant; the project itself is not imported)
    import numpy  # noqa: F401
    import pytest  # noqa: F401
    import scipy.linalg  # noqa: F401
    import yaml  # noqa: F401
    try:
        import rclpy.serialization  # noqa: F401  (bag tests)
    except ImportError:
        pass
    if os.path.exists(path):
        os.unlink(path)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(4)
    print("ready", flush=True)
    quiet = os.open(os.devnull, os.O_WRONLY)  # pytest's output of each mutant: nobody reads it
    os.dup2(quiet, 1)
    os.dup2(quiet, 2)
    while True:
        conn, _ = srv.accept()
        with conn:
            req = json.loads(conn.makefile().readline())
            if req.get("stop"):
                return 0
            pid = os.fork()
            if pid == 0:  # child: a fresh import of the project, the mutant on disk
                srv.close()
                signal.alarm(int(timeout) + 1)  # a mutant that loops dies here
                os.chdir(root)
                sys.path.insert(0, root)
                try:
                    import pytest as pt
                    code = int(pt.main(req["args"]))
                except BaseException:
                    code = 3
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
            _, status = os.waitpid(pid, 0)
            code = os.waitstatus_to_exitcode(status)
            conn.sendall(f"{code if code >= 0 else 128 - code}\n".encode())


def run(path: str, args: list[str]) -> int:
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.connect(path)
    c.sendall((json.dumps({"args": args}) + "\n").encode())
    reply = c.makefile().readline().strip()
    return int(reply) if reply else 3


def stop(path: str) -> None:
    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    c.connect(path)
    c.sendall(b'{"stop": true}\n')


if __name__ == "__main__":
    if sys.argv[1] == "serve":
        sys.exit(serve(sys.argv[2], sys.argv[3], float(sys.argv[4])))
    sys.exit(run(sys.argv[2], sys.argv[sys.argv.index("--") + 1:]))
