"""Model files (core/model_file.py): round trip, partial files on a base, and every refusal."""
from __future__ import annotations

import math
from dataclasses import fields

import pytest

from pneumatic_control.core import model_file as mf
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_sim.params import PlantParams, plant_preset


def test_every_numeric_plant_field_has_a_range_and_unit():
    numeric = {f.name for f in fields(PlantParams) if isinstance(getattr(PlantParams(), f.name), float)}
    assert numeric == set(mf.FIELD_RANGES)
    for name, (lo, hi, unit) in mf.FIELD_RANGES.items():
        assert lo <= getattr(PlantParams(), name) <= hi, name  # the defaults are inside
        assert unit, name


@pytest.mark.parametrize("params", [plant_preset("paper-experiment").replace(mass=6.4, sonic_conductance=1.4e-8),
                                    plant_preset("paper-sim"), get_scenario("4").plant])
def test_round_trip_is_exact(tmp_path, params):
    p = mf.write_model_file(tmp_path / "m.yaml", params, notes={"mass": "identified"},
                            identification={"bag": "x", "fit": {"nrmse_percent": 1.2}}, header="a\nb")
    assert mf.load_model_file(p) == params
    text = p.read_text()
    assert "mass: " in text and "# kg -- identified" in text and text.startswith("# a\n# b\n")


def test_partial_file_takes_the_rest_from_its_base(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("base: case:4\nparameters:\n  mass: 3.2   # kg\n  sonic_conductance: 1e-8\n")
    got = mf.load_model_file(p)
    assert got == get_scenario("4").plant.replace(mass=3.2, sonic_conductance=1e-8)
    p.write_text("parameters: {mass: 2}\n")
    assert mf.load_model_file(p) == plant_preset(mf.DEFAULT_BASE).replace(mass=2.0)


def test_refusing_to_overwrite(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("x")
    with pytest.raises(mf.ModelFileError, match="exists; use --force"):
        mf.write_model_file(p, PlantParams())
    mf.write_model_file(p, PlantParams(), force=True)
    assert mf.load_model_file(p) == PlantParams()


@pytest.mark.parametrize("text, match", [
    ("parameters: {mas: 1.6}", r"f\.yaml: unknown plant parameter 'mas'; did you mean 'mass'\?"),
    ("parameter: {mass: 1.6}", r"unknown key 'parameter'; did you mean 'parameters'\?"),
    ("parameters: {mass: -1}", r"parameters\.mass = -1 kg is outside \[0\.001, 10000\] kg"),
    ("parameters: {supply_pressure: 9e9}", r"supply_pressure = 9e\+09 Pa is outside"),
    ("parameters: {mass: .nan}", r"parameters\.mass must be finite, got nan"),
    ("parameters: {mass: .inf}", r"parameters\.mass must be finite"),
    ("parameters: {mass: inf}", r"parameters\.mass must be finite"),
    ("parameters: {mass: heavy}", r"parameters\.mass must be a number \(kg\), got 'heavy'"),
    ("parameters: {mass: true}", r"parameters\.mass must be a number"),
    ("parameters: {mass: [1]}", r"parameters\.mass must be a number"),
    ("parameters: {model: gaz}", r"parameters\.model = 'gaz' is not one of: gas, paper"),
    ("parameters: {encoder_quadrature: 1}", r"encoder_quadrature must be true or false"),
    ("parameters: {mass: 1.0, mass: 2.0}", r"line 1: key 'mass' given twice"),
    ("parameters: {rod_diameter: 0.05}", r"rod_diameter must be smaller than piston_diameter"),
    ("parameters: {}", r"'parameters' must be a mapping"),
    ("parameters: [mass]", r"'parameters' must be a mapping"),
    ("- 1\n- 2", r"a model file is a YAML mapping"),
    ("", r"a model file is a YAML mapping"),
    ("parameters: {mass: [1}", r"not valid YAML at line 1"),
    ("format: other/2\nparameters: {mass: 1.0}", r"format 'other/2' is not"),
    ("base: nowhere\nparameters: {mass: 1.0}", r"base 'nowhere' is neither a plant preset"),
    ("base: case:9\nparameters: {mass: 1.0}", r"unknown case '9'"),
    ("identification: 3\nparameters: {mass: 1.0}", r"'identification' must be a mapping"),
])
def test_bad_model_file_is_one_clear_line(text, match):
    with pytest.raises(mf.ModelFileError, match=match) as exc:
        mf.read_model_text(text, "f.yaml")
    assert "\n" not in str(exc.value)
    assert str(exc.value).startswith("f.yaml: ")


def test_unreadable_file(tmp_path):
    with pytest.raises(mf.ModelFileError, match="cannot read the model file"):
        mf.load_model_file(tmp_path / "missing.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(mf.ModelFileError, match="cannot read the model file"):
        mf.load_model_file(tmp_path / "bin.yaml")


@pytest.mark.parametrize("items, match", [
    (["mass"], "expects NAME=VALUE"),
    (["=3"], "expects NAME=VALUE"),
])
def test_assignments_need_a_name_and_a_value(items, match):
    with pytest.raises(mf.ModelFileError, match=match):
        mf.parse_assignments(items, "--plant-set")


def test_assignments_are_checked_like_a_file():
    base = get_scenario("1").plant
    got = mf.with_parameters(base, mf.parse_assignments(["mass=6.4", "supply_pressure=5.1e6"], "--plant-set"),
                             prefix="--plant-set ")
    assert (got.mass, got.supply_pressure) == (6.4, 5.1e6)
    with pytest.raises(mf.ModelFileError, match=r"--plant-set mass = 0 kg is outside"):
        mf.with_parameters(base, {"mass": "0"}, prefix="--plant-set ")
    with pytest.raises(mf.ModelFileError, match="did you mean 'sonic_conductance'"):
        mf.with_parameters(base, {"sonic_conductanse": "1e-8"})


def test_design_model_is_the_file_or_the_case(tmp_path):
    sc = get_scenario("2")
    assert mf.design_model(sc, "").params == sc.plant
    p = mf.write_model_file(tmp_path / "m.yaml", sc.plant.replace(mass=5.0))
    assert mf.design_model(sc, p).params.mass == 5.0
    assert not math.isnan(mf.design_model(sc, str(p)).r_terms(0.0, 2e6, 2e6)[0])
