"""bounded_teardown: a stopped node's ROS teardown runs within its limit or the process ends with
a warning and the stacks of its threads (a hung DDS clean-up must not keep a stopped node alive)."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from pneumatic_control.nodes.params import bounded_teardown


def test_a_teardown_that_finishes_returns():
    ran = []
    bounded_teardown("t", lambda: ran.append(1), limit=5.0)
    assert ran == [1]


def test_a_teardown_that_fails_raises_in_the_caller():
    def boom() -> None:
        raise RuntimeError("context gone")

    with pytest.raises(RuntimeError, match="context gone"):
        bounded_teardown("t", boom, limit=5.0)


@pytest.mark.parametrize("hang, holds_the_interpreter", [
    ("threading.Event().wait()", False),
    ("time.sleep(60)", False),
    ("ctypes.PyDLL(None).sleep(60)", True),  # (a C call that keeps the GIL, as rcl_node_fini did)
])
def test_a_hung_teardown_ends_the_process_with_its_stacks(hang, holds_the_interpreter):
    code = textwrap.dedent(f"""
        import ctypes, threading, time
        from pneumatic_control.nodes.params import bounded_teardown
        def hung_clean_up():
            {hang}
        bounded_teardown("demo_node", hung_clean_up, limit=0.5)
        print("not reached")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "not reached" not in r.stdout
    if holds_the_interpreter:  # (faulthandler's own thread writes the stacks, a C timer exits)
        assert "Timeout (0:00:01.500000)!" in r.stderr, r.stderr
    else:
        assert "[demo_node] warning: the ROS teardown did not finish within 0.5 s" in r.stderr, r.stderr
    assert "hung_clean_up" in r.stderr, r.stderr  # (the stack says where it hung)


def test_the_exit_timer_is_cancelled_after_a_teardown_that_finishes():
    code = textwrap.dedent("""
        import time
        from pneumatic_control.nodes.params import bounded_teardown
        bounded_teardown("demo_node", lambda: None, limit=0.2)
        time.sleep(3.0)  # (past limit + 2 s: a timer left armed would have ended the process)
        print("still here")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "still here" in r.stdout, r.stderr
    assert "Timeout" not in r.stderr, r.stderr
