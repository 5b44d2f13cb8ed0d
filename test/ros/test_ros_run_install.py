"""``ros2 run`` resolution after a pip install (non-editable) into a venv prefix.

The prefix is a fresh venv that shares the ROS wheels of the project's venv (its site-packages
and lib/ entries are symlinks, so the wheels' bootstrapper finds its libraries under sys.prefix as
in a real venv). The package is installed into it by that venv's own pip (``<prefix>/bin/python
-m pip``): pip run by the project's interpreter with ``--prefix`` would first uninstall the
package from the project's venv, the environment running the tests (after ``make test``,
``make run`` then failed). Each executable is then resolved the way ``ros2 run pneumatic_control
<exe>`` does -- ament_index_python's package prefix, then ``lib/pneumatic_control/<exe>`` -- and
the four are started as a graph, with ``--ros-args``.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rostest_helpers import REPO, child_env
from test.launch.launch_eval import evaluated

pytestmark = pytest.mark.ros

EXES = ("plant_node", "eso_node", "controller_node", "reference_node", "graph_node", "ros2_control_bridge")
#: How the graph is started in the run test: four executables, or the composed one.
LAYOUTS = {
    "separate": {"plant_node": ["-p", "duration:=1.0", "-p", "wait_for_subscribers:=3", "-p", "case:=2"],
                 "controller_node": ["-p", "controller:=pid", "-p", "case:=2"],
                 "eso_node": ["-p", "case:=2"], "reference_node": ["-p", "case:=2"]},
    # one process: a -p applies to every node that declares the parameter
    "composed": {"graph_node": ["-p", "duration:=1.0", "-p", "wait_for_subscribers:=3", "-p", "case:=2",
                                "-p", "controller:=pid"]},
}
#: ``ros2 launch pneumatic_control pneumatic.launch.py lockstep:=true controller:=...``: its
#: executables with the params files it would pass (test/launch/launch_eval.py evaluates it without
#: launch), the plant's run 1 s: the law asked for runs, every sample answered, none waited out.
LAUNCHED = {f"launch-lockstep-{c}-{'composed' if composed == 'true' else 'separate'}":
            dict(lockstep="true", controller=c, composed=composed)
            for c, composed in (("bsmc", "false"), ("pid", "false"), ("pid", "true"))}
SOURCES = ("setup.py", "setup.cfg", "package.xml", "resource", "scripts", "config", "launch",
           "pneumatic_control", "pneumatic_sim", "pneumatic_msgs_py")


def _venv_like_ours(prefix: Path) -> None:
    base = Path(sys.prefix)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(prefix)], check=True)
    py = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = prefix / "lib" / py / "site-packages"
    for e in (base / "lib" / py / "site-packages").iterdir():
        if not e.name.startswith(("pneumatic_", "__pycache__")) and not (site / e.name).exists():
            (site / e.name).symlink_to(e)
    for e in (base / "lib").iterdir():
        if e.name not in (py, "pneumatic_control") and not (prefix / "lib" / e.name).exists():
            (prefix / "lib" / e.name).symlink_to(e)


@pytest.fixture(scope="module")
def prefix(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("install")
    src = root / "src"
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(p, src / name)
    pfx = root / "venv"
    _venv_like_ours(pfx)
    _INSTALL_SEEN["before"] = _our_install()
    r = subprocess.run([str(pfx / "bin" / "python3"), "-m", "pip", "install", "-q", "--no-deps",
                        "--no-build-isolation", "--no-index", str(src)],
                       capture_output=True, text=True, env=_env_of(pfx), cwd=root)
    _INSTALL_SEEN["after"] = _our_install()
    assert r.returncode == 0, r.stderr[-2000:]
    return pfx


#: The running environment's install of this package before and after the prefix install.
_INSTALL_SEEN: dict[str, dict[str, object]] = {}


def _our_install() -> dict[str, object]:
    """What the running environment has of this package: its dist-info files and console script."""
    site = Path(sys.prefix) / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    dists = sorted(p.name for p in site.glob("pneumatic_control-*.dist-info"))
    record = [(site / d / "RECORD").read_bytes() if (site / d / "RECORD").is_file() else b"" for d in dists]
    script = Path(sys.prefix) / "bin" / "pneumatic"
    return {"dists": dists, "record": record, "script": script.is_file()}


def _env_of(pfx: Path) -> dict[str, str]:
    """Environment of a process of the prefix venv: nothing of the running interpreter's own."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH",
                        "VIRTUAL_ENV", "PIP_PREFIX", "PIP_TARGET", "PIP_USER")}
    env["PATH"] = os.pathsep.join([str(pfx / "bin"), "/usr/bin", "/bin"])
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return env


def test_installing_the_copy_left_the_running_environment_alone(prefix):
    """The package of the running venv (``make run`` uses it) is as it was, and importable."""
    assert _INSTALL_SEEN["after"] == _INSTALL_SEEN["before"]
    r = subprocess.run([sys.executable, "-c", "import pneumatic_control.cli, pneumatic_sim.plant"],
                       capture_output=True, text=True, timeout=60, cwd=prefix)
    assert r.returncode == 0, r.stderr[-2000:]


def _env(domain_id: int, pfx: Path) -> dict[str, str]:
    env = child_env(domain_id)
    env.pop("PYTHONPATH", None)  # the installed copy, not the checkout
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.pop("LD_LIBRARY_PATH", None)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(pfx), sys.prefix])
    env["PATH"] = "/usr/bin:/bin"  # the launchers must not depend on a python3 on PATH
    return env


def test_install_layout_and_resolution(prefix, monkeypatch):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join([str(prefix), sys.prefix]))
    assert Path(get_package_prefix("pneumatic_control")) == prefix
    share = Path(get_package_share_directory("pneumatic_control"))
    assert (share / "package.xml").is_file()
    assert sorted(p.name for p in (share / "config").glob("*.yaml")) == sorted(
        p.name for p in (REPO / "config").glob("*.yaml"))
    # ros2 launch pneumatic_control pneumatic.launch.py finds it here
    assert sorted(p.name for p in (share / "launch").glob("*.py")) == ["pneumatic.launch.py"]
    for exe in EXES:
        path = Path(get_package_prefix("pneumatic_control")) / "lib" / "pneumatic_control" / exe
        assert path.is_file() and os.access(path, os.X_OK), path


@pytest.mark.parametrize("layout", sorted([*LAYOUTS, *LAUNCHED]))
def test_ros2_run_executables_run_the_graph(prefix, domain_id, tmp_path, layout):
    from ament_index_python.packages import get_package_prefix

    env = _env(domain_id, prefix)
    os.environ["AMENT_PREFIX_PATH"], old = env["AMENT_PREFIX_PATH"], os.environ.get("AMENT_PREFIX_PATH")
    try:
        lib = Path(get_package_prefix("pneumatic_control")) / "lib" / "pneumatic_control"
    finally:
        if old is None:
            os.environ.pop("AMENT_PREFIX_PATH")
        else:
            os.environ["AMENT_PREFIX_PATH"] = old
    r = subprocess.run([str(prefix / "bin" / "python3"), "-c", "import pneumatic_control; print(pneumatic_control.__file__)"],
                       env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.stdout.strip().startswith(str(prefix)), r.stdout + r.stderr
    if layout in LAUNCHED:
        started = evaluated(**LAUNCHED[layout])
        args = {exe: [*st.param_files(tmp_path), *(["-p", "duration:=1.0"] if exe in ("plant_node", "graph_node") else [])]
                for exe, st in started.items()}
    else:
        args = LAYOUTS[layout]
    plant = "plant_node" if "plant_node" in args else "graph_node"  # whose log has the plant's lines
    procs, logs = {}, {}
    try:
        for exe in args:
            logs[exe] = tmp_path / f"{exe}.log"
            with open(logs[exe], "wb") as f:
                procs[exe] = subprocess.Popen([str(lib / exe), "--ros-args", *args[exe]], env=env,
                                              stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path)
        deadline = time.monotonic() + 60.0
        while b"finished: 200 samples" not in logs[plant].read_bytes():
            assert time.monotonic() < deadline, logs[plant].read_text()
            assert all(p.poll() is None for p in procs.values()), {e: logs[e].read_text() for e in args}
            time.sleep(0.1)
        time.sleep(0.5)  # the last command
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for exe, p in procs.items():  # (a bound against a hang, not a figure)
            assert p.wait(timeout=30.0) == 0, logs[exe].read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for exe in args:
        text = logs[exe].read_text()
        assert "Traceback" not in text, text
    assert "200 samples, 200 commands" in logs[plant].read_text()
    if layout in LAUNCHED:
        law = LAUNCHED[layout]["controller"]
        controller = logs["controller_node" if "controller_node" in args else "graph_node"].read_text()
        assert f"controller_node] {law}: 200 samples answered" in controller, controller
        assert "0 samples advanced on the 5 s wall-clock timeout" in logs[plant].read_text()
