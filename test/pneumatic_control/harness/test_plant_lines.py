"""The harness reads the plant's overload lines and summary from its log (either layout)."""
from __future__ import annotations

import pytest

from pneumatic_control.harness.graph import NodeExit, plant_lines

LOG = """[INFO] [1.0] [cyl_1.plant_node]: starting: 200 Hz
[ERROR] [2.0] [cyl_1.plant_node]: overloaded: 98 % of the last 200 valve commands missed their sample's tick; x
[WARN] [2.5] [cyl_1.plant_node]: loop: ERROR: overloaded: 98 % of the last 200 valve commands missed (a diagnostics echo)
[INFO] [5.0] [cyl_1.plant_node]: no longer overloaded: valve commands on time again for 200 samples; y
[{label}] 4000 samples, 3990 commands (12 late, 3 lost, 0 unmatched), watchdog tripped 2 times
"""


def node(tmp_path, name: str, text: str) -> NodeExit:
    path = tmp_path / f"{name}.log"
    path.write_text(text)
    return NodeExit(name, 0, 0.1, "SIGINT", False, str(path))


@pytest.mark.parametrize("name, label", [("plant_node", "plant_node"), ("graph_node", "graph_node/plant_node")])
def test_overload_lines_and_summary_of_either_layout(tmp_path, name, label):
    nodes = [node(tmp_path, "eso_node", "[eso_node] 4000 updates\n"), node(tmp_path, name, LOG.format(label=label))]
    overload, summary = plant_lines(nodes)
    assert [x.split(":")[0] for x in overload] == ["overloaded", "no longer overloaded"]
    assert overload[0].endswith("tick; x") and overload[1].endswith("samples; y")
    assert summary.startswith("4000 samples") and "watchdog tripped 2 times" in summary


def test_no_log_or_a_missing_file_gives_nothing(tmp_path):
    missing = NodeExit("plant_node", 0, 0.1, "SIGINT", False, str(tmp_path / "gone.log"))
    assert plant_lines([missing, NodeExit("plant_node", 0, 0.1, "SIGINT", False, "")]) == ([], "")
