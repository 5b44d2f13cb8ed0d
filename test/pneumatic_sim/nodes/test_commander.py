"""One commander (pure): the first source keeps the valve, others are refused and reported once
(until reset), a restart of the commander succeeds it once it went silent, the allow-list."""
from __future__ import annotations

import pytest

from pneumatic_sim.nodes.commander import MAX_SOURCES, CommanderGate, duplicate_names, gid_text

A, B, C = b"\x01" * 16, b"\x02" * 16, b"\x03" * 16


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        self.ns += 1
        return self.ns


def test_first_source_commands_and_another_is_refused_once():
    g = CommanderGate(clock=Clock())
    assert g.offer(A, "/controller_node") == (True, None)
    ok, line = g.offer(B, "/controller_node")
    assert not ok and "refused valve_command from /controller_node (gid 02.02" in line
    assert "/controller_node (gid 01.01" in line and "one commander" in line
    assert g.offer(B, "/controller_node") == (False, None)  # said once
    assert g.offer(A, "/controller_node") == (True, None)
    assert g.refused == {f"/controller_node {gid_text(B)}": 2}


def test_a_restart_succeeds_a_silent_commander_but_an_older_rival_does_not():
    g = CommanderGate(clock=Clock())
    g.offer(A, "/controller_node")
    g.graph({A: "/controller_node", B: "/controller_node", C: "/rogue"})  # B, C there all along
    g.commander_silent()  # the watchdog tripped
    assert not g.offer(C, "/rogue")[0]  # another name
    assert not g.offer(B, "/controller_node")[0]  # same name, but it was there before the silence
    D = b"\x04" * 16
    ok, line = g.offer(D, "/controller_node")  # same name, new publisher after the silence
    assert ok and "appeared after /controller_node" in line and "(a restart)" in line and g.handovers == 1
    assert not g.offer(A, "/controller_node")[0]  # the old incarnation, if it comes back


def test_a_stale_backlog_of_the_silent_commander_does_not_block_its_restart():
    """The commander stalls (the valve trips), sends its stale backlog (which the valve refuses),
    and dies: its restart still succeeds it."""
    g = CommanderGate(clock=Clock())
    g.offer(A, "/controller_node")
    g.commander_applied()
    g.commander_silent()
    assert g.offer(A, "/controller_node") == (True, None)  # its backlog: passed on to the valve...
    D = b"\x04" * 16  # ...which refuses it (no commander_applied); then a restart
    assert g.offer(D, "/controller_node")[0]
    g2 = CommanderGate(clock=Clock())
    g2.offer(A, "/controller_node")
    g2.commander_silent()
    g2.commander_applied()  # the valve took a fresh command: alive again
    assert not g2.offer(D, "/controller_node")[0]


def test_the_seat_is_free_when_the_commander_leaves_but_not_for_a_refused_source():
    g = CommanderGate(clock=Clock())
    g.offer(A, "/controller_node")
    assert not g.offer(C, "/rogue")[0]
    assert g.graph({A: "/controller_node", C: "/rogue"}) == []
    (line,) = g.graph({C: "/rogue"})
    assert "left the graph" in line
    assert g.offer(C, "/rogue") == (False, None)  # refused before: stays refused
    assert g.forgive() == 1
    assert g.offer(C, "/rogue") == (True, None)  # after an operator's reset


def test_allow_list():
    g = CommanderGate(allowed=("/cyl_a/controller_node",), clock=Clock())
    ok, line = g.offer(A, "/controller_node")
    assert not ok and "not in command_sources (/cyl_a/controller_node)" in line
    assert g.offer(B, "/cyl_a/controller_node") == (True, None)


def test_without_gid_everything_is_one_source():
    g = CommanderGate(clock=Clock())
    assert g.offer(None, "?")[0] and g.offer(None, "?")[0]


def test_a_source_of_unknown_name_never_takes_over_and_is_judged_once_named():
    g = CommanderGate(clock=Clock())
    assert g.offer(A, "?") == (True, None)  # the first commander: its name can come later
    g.commander_silent()
    assert g.offer(B, "?") == (False, None)  # who is it? not known yet: refused, not reported
    g.graph({A: "/controller_node", B: "/controller_node"})
    ok, line = g.offer(B, "/controller_node")
    assert ok and "after /controller_node" in line


def test_duplicate_names():
    names = [("controller_node", "/"), ("plant_node", "/"), ("controller_node", "/"),
             ("controller_node", "/cyl_a")]
    assert duplicate_names(names) == ["/controller_node"]


@pytest.mark.parametrize("restarts", [MAX_SOURCES - 2, MAX_SOURCES + 5, 1_000])
def test_sources_that_left_the_graph_are_forgotten_beyond_max_sources(restarts):
    """A controller restarted ``restarts`` times (a new GID each), a rogue refused all along: the
    gate remembers at most MAX_SOURCES sources, never the commander or one still in the graph."""
    g = CommanderGate(clock=Clock())
    rogue = b"\xff" * 16
    for i in range(restarts):
        gid = i.to_bytes(16, "big")
        g.graph({gid: "/controller_node", rogue: "/rogue"})  # the old one left: the seat is free
        assert g.offer(gid, "/controller_node")[0], i
        g.commander_applied()
        assert not g.offer(rogue, "/rogue")[0]
    assert len(g.sources) == min(restarts + 1, MAX_SOURCES)
    assert g.forgotten == max(0, restarts + 1 - MAX_SOURCES) and g.refused_forgotten == 0
    assert g.holder.gid == (restarts - 1).to_bytes(16, "big")
    assert g.refused == {f"/rogue {gid_text(rogue)}": restarts}  # still in the graph: remembered
    assert (0 .to_bytes(16, "big") in g.sources) is (restarts + 1 <= MAX_SOURCES)  # the oldest goes first


def test_a_forgotten_refused_source_keeps_its_count():
    g = CommanderGate(clock=Clock())
    g.offer(A, "/controller_node")
    g.graph({A: "/controller_node", B: "/rogue"})
    assert not g.offer(B, "/rogue")[0] and not g.offer(B, "/rogue")[0]
    others = {i.to_bytes(16, "big"): f"/n{i}" for i in range(10, 10 + MAX_SOURCES - 2)}
    g.graph({A: "/controller_node", **others})  # B left; MAX_SOURCES remembered: none forgotten yet
    assert B in g.sources and g.forgotten == 0
    g.graph({A: "/controller_node", **others, C: "/late"})  # one more: B, gone, goes
    assert B not in g.sources and (g.forgotten, g.refused_forgotten) == (1, 2) and g.refused == {}
    assert len(g.sources) == MAX_SOURCES and g.holder.gid == A
