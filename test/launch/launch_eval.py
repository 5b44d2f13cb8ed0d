"""launch/pneumatic.launch.py evaluated without launch (not on PyPI): stand-ins for the launch and
launch_ros names it uses, whose substitutions perform as Jazzy's launch 3.4 and launch_ros define
them (their sources: IfElseSubstitution, EqualsSubstitution, AllSubstitution, LaunchConfiguration,
perform_typed_substitution's bool rule, ParameterFile's ``$(var NAME)`` with allow_substs; a
dict becomes a ``/**`` params file), give the params files and parameters each executable it
starts gets for given launch arguments; FindPackageShare is the source tree. test/launch/test_launch_file.py checks them; test/ros/test_ros_run_install.py
runs the installed executables with them."""
from __future__ import annotations

import importlib.util
import os
import re
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

import yaml

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch" / "pneumatic.launch.py"


class _Subst:
    """A substitution of launch (``perform(context)`` -> text), as its Jazzy sources define it."""

    def __init__(self, *args, **kw):
        self.args, self.kw = args, kw


def _text(x, ctx) -> str:  # (launch.utilities.perform_substitutions)
    if isinstance(x, str):
        return x
    if isinstance(x, (list, tuple)):
        return "".join(_text(i, ctx) for i in x)
    return x.perform(ctx)


def _bool(x, ctx) -> bool:  # (perform_typed_substitution(..., bool): yaml, with '1' / '0' as well)
    text = _text(x, ctx)
    value = yaml.safe_load({"1": "true", "0": "false"}.get(text, text))
    if not isinstance(value, bool):
        raise ValueError(f"not a bool: {text!r}")
    return value


class _LaunchConfiguration(_Subst):
    def perform(self, ctx):
        return ctx[self.args[0]]


class _IfElse(_Subst):
    def perform(self, ctx):
        cond, if_value, else_value = self.args
        return _text(if_value if _bool(cond, ctx) else else_value, ctx)


class _Equals(_Subst):
    def perform(self, ctx):
        left, right = (_text(a, ctx) for a in self.args)
        if {left.lower(), right.lower()} <= {"true", "false", "1", "0"}:
            return str((left.lower() in ("true", "1")) == (right.lower() in ("true", "1"))).lower()
        return str(left == right).lower()


class _All(_Subst):
    def perform(self, ctx):
        return str(all(_bool(a, ctx) for a in self.args)).lower()


class _ParameterValue(_Subst):
    def perform(self, ctx):
        text = _text(self.args[0], ctx)
        return {int: int, bool: lambda t: _bool(t, ctx), str: str}[self.kw["value_type"]](text)


class _Condition(_Subst):
    def holds(self, ctx) -> bool:
        return _bool(self.args[0], ctx) != self.kw.get("negate", False)


class _PathJoin(_Subst):
    def perform(self, ctx):
        return os.path.join(*(_text(part, ctx) for part in self.args[0]))


class _FindPackageShare(_Subst):
    def perform(self, ctx):  # (the source tree: its config/ and launch/ are what share/ installs)
        return str(REPO)


class _ParameterFile(_Subst):
    """A params file; with ``allow_substs`` its text with ``$(var NAME)`` performed (the one
    substitution the package's templates use)."""

    def text(self, ctx) -> str:
        raw = Path(_text(self.args[0], ctx)).read_text()
        if not self.kw.get("allow_substs", False):
            return raw
        return re.sub(r"\$\(var ([A-Za-z_][A-Za-z0-9_]*)\)", lambda m: ctx[m.group(1)], raw)


@dataclass
class Started:
    """One executable the launch file starts: its params files (text, in order) and the
    parameters of its dicts (which launch_ros writes to a file of their own under ``/**``)."""
    executable: str
    files: list[str]
    params: dict[str, Any]

    def node_params(self, node: str) -> dict[str, Any]:
        """What node ``node`` of it ends with, as rcl ranks the entries (measured here with rclpy:
        a node's own entry, ``/**/<node>``, above ``/**``; within a rank, the later one)."""
        docs = [yaml.safe_load(t) or {} for t in self.files] + [{"/**": {"ros__parameters": self.params}}]
        out: dict[str, Any] = {}
        for key in ("/**", f"/**/{node}"):
            for d in docs:
                out.update((d.get(key) or {}).get("ros__parameters", {}))
        return out

    def param_files(self, folder: Path) -> list[str]:
        """``--params-file`` arguments for these, written into ``folder`` as launch_ros would."""
        args = []
        for i, text in enumerate([*self.files, yaml.safe_dump({"/**": {"ros__parameters": self.params}})]):
            path = folder / f"{self.executable}_{i}.yaml"
            path.write_text(text)
            args += ["--params-file", str(path)]
        return args


def evaluated(**config: str) -> dict[str, Started]:
    """Every executable the launch file starts with these arguments (the others at their
    defaults, performed in the order they are declared)."""
    names = {
        "launch": {"LaunchDescription": lambda entities: entities},
        "launch.actions": {"DeclareLaunchArgument": _Subst},
        "launch.conditions": {"IfCondition": _Condition,
                              "UnlessCondition": lambda x: _Condition(x, negate=True)},
        "launch.substitutions": {"AllSubstitution": _All, "EqualsSubstitution": _Equals,
                                 "IfElseSubstitution": _IfElse, "LaunchConfiguration": _LaunchConfiguration,
                                 "PathJoinSubstitution": _PathJoin},
        "launch_ros.actions": {"Node": _Subst},
        "launch_ros.parameter_descriptions": {"ParameterFile": _ParameterFile, "ParameterValue": _ParameterValue},
        "launch_ros.substitutions": {"FindPackageShare": _FindPackageShare},
    }
    stand_ins = {mod: types.SimpleNamespace(**attrs) for mod, attrs in names.items()}
    with mock.patch.dict(sys.modules, {**stand_ins, "launch_ros": types.SimpleNamespace()}):
        spec = importlib.util.spec_from_file_location("pneumatic_launch_evaluated", LAUNCH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        entities = module.generate_launch_description()
    ctx: dict[str, str] = {}
    for arg in (e for e in entities if "executable" not in e.kw):
        name = arg.args[0]
        ctx[name] = config[name] if name in config else _text(arg.kw["default_value"], ctx)
        if arg.kw.get("choices") is not None and ctx[name] not in arg.kw["choices"]:
            raise ValueError(f"argument {name}: {ctx[name]!r} is not one of {arg.kw['choices']}")
    started = {}
    for node in (e for e in entities if "executable" in e.kw and e.kw["condition"].holds(ctx)):
        parameters = node.kw["parameters"]
        files = [(p.text(ctx) if isinstance(p, _ParameterFile) else Path(_text(p, ctx)).read_text())
                 for p in parameters if not isinstance(p, dict)]
        params = {k: (v.perform(ctx) if hasattr(v, "perform") else v)
                  for d in parameters if isinstance(d, dict) for k, v in d.items()}
        started[node.kw["executable"]] = Started(node.kw["executable"], files, params)
    return started
