"""Model files: the design model of a cylinder as YAML (SI units), e.g. from ``pneumatic identify``.

Format (``format`` and ``base`` optional; unknown keys are refused with the nearest known name)::

    format: pneumatic_control.model/1
    base: paper-experiment          # plant preset, or case:<name> (a case's plant); default paper-experiment
    parameters:                     # PlantParams fields, SI units; the others come from the base
      mass: 6.4                     # kg
      supply_pressure: 5.1e+06      # Pa (absolute)
      sonic_conductance: 1.4e-08    # m^3/(s Pa)
    identification: {...}           # optional, free-form: where the numbers came from

Every value is checked: a known name, the right type (numbers may be written ``1e-8`` even though
YAML 1.1 reads that as a string), finite, inside the range of :data:`FIELD_RANGES`, and the
cross-field rules of :class:`~pneumatic_sim.params.PlantParams`. Errors are one line:
``plant.yaml: parameters.mass = -1 kg is outside [0.001, 10000] kg``.

The file is what ``--model-file`` (``pneumatic simulate``, ``tune``, ``robustness``) and the
``model_file`` parameter of ``eso_node`` / ``controller_node`` use as the design model.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from pneumatic_control.errors import UsageError
from pneumatic_sim.errors import PlantError
from pneumatic_sim.params import PLANT_PRESETS, PlantParams

FORMAT = "pneumatic_control.model/1"
DEFAULT_BASE = "paper-experiment"
TOP_KEYS = ("format", "base", "parameters", "identification")

#: Allowed range (inclusive) and unit of every numeric PlantParams field.
FIELD_RANGES: dict[str, tuple[float, float, str]] = {
    "piston_diameter": (1e-3, 1.0, "m"), "rod_diameter": (0.0, 1.0, "m"), "stroke": (1e-3, 10.0, "m"),
    "dead_volume_1": (1e-9, 0.1, "m^3"), "dead_volume_2": (1e-9, 0.1, "m^3"),
    "mass": (1e-3, 1e4, "kg"), "viscous_friction": (0.0, 1e5, "N s/m"),
    "coulomb_friction": (0.0, 1e5, "N"), "static_friction": (0.0, 1e5, "N"),
    "stribeck_velocity": (1e-5, 10.0, "m/s"), "stick_velocity": (1e-7, 1.0, "m/s"),
    "gas_constant": (1.0, 1e4, "J/(kg K)"), "temperature": (100.0, 1000.0, "K"), "kappa": (1.0, 2.0, "1"),
    "beta_e": (1e3, 1e10, "Pa"), "supply_pressure": (1.2e5, 2e7, "Pa"),
    "exhaust_pressure": (1e3, 1e6, "Pa"), "ambient_pressure": (1e3, 1e6, "Pa"), "u_max": (0.1, 100.0, "V"),
    "valve_natural_frequency": (1.0, 1e4, "Hz"), "valve_damping": (0.01, 10.0, "1"),
    "sonic_conductance": (1e-12, 1e-5, "m^3/(s Pa)"), "critical_pressure_ratio": (0.01, 0.99, "1"),
    "laminar_pressure_ratio": (0.5, 0.99999, "1"), "leakage_fraction": (0.0, 0.5, "1"),
    "dead_zone": (0.0, 100.0, "V"), "internal_leakage": (0.0, 1e-6, "m^3/(s Pa)"),
    "paper_flow_gain": (1e-12, 1e-3, "m^3/(s V sqrt(Pa))"), "load_force": (-1e5, 1e5, "N"),
    "disturbance_amplitude": (0.0, 1e5, "N"), "disturbance_frequency": (0.0, 1e3, "Hz"),
    "load_step_force": (-1e5, 1e5, "N"), "load_step_time": (0.0, 1e6, "s"),
    "encoder_lines_per_m": (1.0, 1e9, "1/m"), "pressure_noise_std": (0.0, 1e6, "Pa"),
    "initial_position": (-5.0, 5.0, "m"),
}
#: Fields that take one of a few strings.
FIELD_CHOICES = {"model": ("gas", "paper"), "modulus": ("kappa_p", "constant")}


class ModelFileError(UsageError):
    """A model file cannot be used (unreadable, unknown key, bad or out-of-range value)."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last)."""


def _mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            raise ModelFileError(f"line {key_node.start_mark.line + 1}: key {key!r} given twice")
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def _unknown(kind: str, key: Any, known: tuple[str, ...]) -> str:
    near = difflib.get_close_matches(str(key), known, n=1)
    hint = f"; did you mean {near[0]!r}?" if near else f"; known: {', '.join(known)}"
    return f"unknown {kind} {key!r}{hint}"


def base_plant(spec: str) -> PlantParams:
    """The plant a file's ``base`` names: a preset, or ``case:<name>`` (that case's plant)."""
    if not isinstance(spec, str):
        raise ModelFileError(f"base must be a plant preset or case:<name>, got {spec!r}")
    if spec.startswith("case:"):
        from pneumatic_control.core.scenarios import get_scenario

        try:
            return get_scenario(spec[5:]).plant
        except UsageError as exc:
            raise ModelFileError(f"base {spec!r}: {exc}") from None
    if spec not in PLANT_PRESETS:
        raise ModelFileError(f"base {spec!r} is neither a plant preset ({', '.join(sorted(PLANT_PRESETS))}) "
                             f"nor case:<name>")
    return PLANT_PRESETS[spec]


def _value(name: str, raw: Any, prefix: str = "parameters.") -> Any:
    """``raw`` checked and converted for PlantParams field ``name``; ModelFileError if bad."""
    where = f"{prefix}{name}"
    if name in FIELD_CHOICES:
        if raw not in FIELD_CHOICES[name]:
            raise ModelFileError(f"{where} = {raw!r} is not one of: {', '.join(FIELD_CHOICES[name])}")
        return raw
    if name == "encoder_quadrature":
        if not isinstance(raw, bool):
            raise ModelFileError(f"{where} must be true or false, got {raw!r}")
        return raw
    lo, hi, unit = FIELD_RANGES[name]
    if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
        raise ModelFileError(f"{where} must be a number ({unit}), got {raw!r}")
    try:
        v = float(raw)
    except ValueError:
        raise ModelFileError(f"{where} must be a number ({unit}), got {raw!r}") from None
    if not math.isfinite(v):
        raise ModelFileError(f"{where} must be finite, got {raw!r}")
    if not lo <= v <= hi:
        raise ModelFileError(f"{where} = {v:g} {unit} is outside [{lo:g}, {hi:g}] {unit}")
    return v


def parse_model(doc: Any) -> PlantParams:
    """The design model of a parsed model-file document (see the module docstring).

    Raises:
        ModelFileError: anything that is not a valid model file, in one line.
    """
    if not isinstance(doc, dict):
        raise ModelFileError("a model file is a YAML mapping with a 'parameters' mapping")
    for key in doc:
        if key not in TOP_KEYS:
            raise ModelFileError(_unknown("key", key, TOP_KEYS))
    if doc.get("format", FORMAT) != FORMAT:
        raise ModelFileError(f"format {doc['format']!r} is not {FORMAT!r}")
    params = doc.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ModelFileError("'parameters' must be a mapping of plant parameter names to values")
    if "identification" in doc and not isinstance(doc["identification"], dict):
        raise ModelFileError("'identification' must be a mapping")
    return with_parameters(base_plant(doc.get("base", DEFAULT_BASE)), params)


def with_parameters(base: PlantParams, values: Mapping[str, Any], *, prefix: str = "parameters.") -> PlantParams:
    """``base`` with the fields ``values`` (name -> raw value) changed, every one checked as in a
    model file (name, type, finite, range, cross-field rules).

    Raises:
        ModelFileError: the first bad name or value, in one line.
    """
    names = tuple(f.name for f in fields(PlantParams))
    changes = {}
    for key, raw in values.items():
        if key not in names:
            raise ModelFileError(_unknown("plant parameter", key, names))
        changes[key] = _value(key, raw, prefix)
    try:
        return base.replace(**changes)
    except PlantError as exc:
        raise ModelFileError(str(exc)) from None


def parse_assignments(items: Sequence[str], option: str) -> dict[str, str]:
    """``["mass=6.4", ...]`` -> ``{"mass": "6.4"}`` (values checked by :func:`with_parameters`)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ModelFileError(f"{option} expects NAME=VALUE, got {item!r}")
        out[name.strip()] = yaml.safe_load(value) if value.strip() in ("true", "false") else value.strip()
    return out


def read_model_text(text: str, source: str = "<model>") -> PlantParams:
    """Parse model-file text; errors are prefixed with ``source``."""
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 -- a SafeLoader subclass
    except ModelFileError as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ModelFileError(f"{source}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    try:
        return parse_model(doc)
    except ModelFileError as exc:
        raise ModelFileError(f"{source}: {exc}") from None


def load_model_file(path: str | Path) -> PlantParams:
    """Read and validate a model file (see the module docstring).

    Raises:
        ModelFileError: the file cannot be read or is not a valid model file (one line, with the path).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{p}: cannot read the model file: {getattr(exc, 'strerror', None) or exc}") from None
    return read_model_text(text, str(p))


def _unit(name: str) -> str:
    return FIELD_RANGES[name][2] if name in FIELD_RANGES else ""


def model_file_text(params: PlantParams, *, base: str = DEFAULT_BASE,
                    notes: Mapping[str, str] | None = None,
                    identification: Mapping[str, Any] | None = None, header: str = "") -> str:
    """A model file holding every field of ``params`` (so it does not depend on the base's
    defaults), each with its unit and an optional note (``notes[name]``, e.g. the fit's error)."""
    base_plant(base)
    notes = notes or {}
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += [f"format: {FORMAT}", f"base: {base}", "parameters:"]
    for f in fields(PlantParams):
        v = getattr(params, f.name)
        text = yaml.safe_dump(v).splitlines()[0]  # floats always with a '.', so YAML 1.1 reads them
        comment = " -- ".join(x for x in (_unit(f.name), notes.get(f.name, "")) if x)
        lines.append(f"  {f.name}: {text}" + (f"  # {comment}" if comment else ""))
    if identification:
        lines.append(yaml.safe_dump({"identification": dict(identification)}, sort_keys=False,
                                    default_flow_style=False).rstrip())
    text = "\n".join(lines) + "\n"
    read_model_text(text, "generated model file")  # never write what cannot be read back
    return text


def write_model_file(path: str | Path, params: PlantParams, *, force: bool = False, **kwargs: Any) -> Path:
    """Write :func:`model_file_text` to ``path`` (refuses to replace a file unless ``force``)."""
    p = Path(path)
    if p.exists() and not force:
        raise ModelFileError(f"{p} exists; use --force to replace it")
    text = model_file_text(params, **kwargs)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
    return p


#: Description of the nodes' ``model_file`` parameter.
MODEL_FILE_HELP = ("design model file (YAML, SI units; e.g. from `pneumatic identify BAG --out "
                   "plant.yaml`); '' = the case's plant")


def design_model(scenario: Any, model_file: str | Path | None) -> Any:
    """The design model a node or CLI uses: the model file if one is named, else the case's plant.

    Raises:
        ModelFileError: the file cannot be used (one line).
    """
    from pneumatic_control.core.model import DesignModel

    return DesignModel(load_model_file(model_file) if model_file else scenario.plant)
