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


@pytest.mark.parametrize("hang", ["threading.Event().wait()", "time.sleep(60)"])
def test_a_hung_teardown_ends_the_process_with_its_stacks(hang):
    code = textwrap.dedent(f"""
        import threading, time
        from pneumatic_control.nodes.params import bounded_teardown
        def hung_clean_up():
            {hang}
        bounded_teardown("demo_node", hung_clean_up, limit=0.5)
        print("not reached")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "not reached" not in r.stdout
    assert "[demo_node] warning: the ROS teardown did not finish within 0.5 s" in r.stderr, r.stderr
    assert "hung_clean_up" in r.stderr, r.stderr  # (the stack says where it hung)
