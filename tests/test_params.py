"""Parameter files, overrides and payloads: the defaults against models/MODEL.md's table, and every
refusal with its message (ParameterError names the parameter)."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

import models
from models import ParameterError

# models/MODEL.md's default table, in its own units (degrees where it gives degrees).
SPEC_TABLE = {
    "r_b": 0.70, "r_r": 0.60, "h_0": 0.50, "x_retracted": 0.20, "lead": 0.010, "J_in": 3.4e-4,
    "tau_max": 4.0, "alpha_dot_max": 100.0, "L_min": 0.40, "L_max": 0.86, "m_r": 40.0,
    "axial_max": 3000.0, "lateral_max": 1500.0, "bending_max": 2800.0, "torsion_max": 1000.0,
}
SPEC_DEG = {"beta": [-12, 12, 108, 132, 228, 252], "rho": [-48, 48, 72, 168, 192, 288], "cone": 70}


def _toml_value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in x) + "]"
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return repr(x)


def _write(path, entries: dict) -> str:
    """A parameter file from {name: {key: value}} (key order kept)."""
    lines = []
    for name, entry in entries.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml_value(val)}" for k, val in entry.items()]
        lines.append("")
    path.write_text("\n".join(lines))
    return str(path)


@pytest.fixture
def entries() -> dict:
    """The default file's entries, to be edited by a test."""
    return tomllib.loads(models.DEFAULT_FILE.read_text())


# -- the default file ---------------------------------------------------------------------
def test_default_file_matches_the_spec_table():
    p = models.default()
    for name, value in SPEC_TABLE.items():
        assert getattr(p, name) == pytest.approx(value, rel=1e-15), name
    for name, value in SPEC_DEG.items():
        assert np.degrees(getattr(p, name)) == pytest.approx(value, rel=1e-12), name
    assert p.I_r == (16.0, 9.0, 9.0)
    assert p.g == (0.0, 0.0, 0.0)
    assert p.lam == pytest.approx(0.010 / (2 * math.pi), rel=1e-15)


def test_every_default_entry_has_value_unit_and_source(entries):
    names = {f for f in models.Params.__dataclass_fields__}
    assert set(entries) == names
    for name, entry in entries.items():
        assert {"value", "unit", "source"} <= set(entry), name
        assert entry["source"].strip(), name


def test_written_default_file_loads_equal(tmp_path, entries):
    """The test's TOML writer round-trips the default (so the refusals below test the loader)."""
    p = models.load(_write(tmp_path / "p.toml", entries))
    assert p == models.default()
    assert p.digest() == models.default().digest()


def test_overrides_apply_and_change_the_digest():
    p = models.default()
    q = p.replace({"m_r": 55.0, "g": [-9.81, 0, 0]})
    assert q.m_r == 55.0 and q.g == (-9.81, 0.0, 0.0)
    assert q.digest() != p.digest()
    assert p.replace({}) is p and p.replace(None) is p
    assert models.load(overrides={"lead": 0.012}).lead == 0.012


# -- refusals: files ----------------------------------------------------------------------
@pytest.mark.parametrize("name, value, match", [
    ("r_b", "0.7", r"r_b: must be a number, got '0.7'"),
    ("J_in", True, r"J_in: must be a number, got True"),
    ("beta", [0.0, 1.0, 2.0, 3.0, 4.0], r"beta: must be a list of 6 numbers"),
    ("I_r", [16.0, 9.0], r"I_r: must be a list of 3 numbers"),
    ("rho", [0.0, 1.0, 2.0, 3.0, 4.0, "5"], r"rho\[5\]: must be a number"),
    ("m_r", math.nan, r"m_r: must be finite, got nan"),
    ("g", [0.0, math.nan, 0.0], r"g\[1\]: must be finite"),
    ("m_r", 0.0, r"m_r: must be positive, got 0.0"),
    ("m_r", -40.0, r"m_r: must be positive, got -40.0"),
    ("J_in", 0.0, r"J_in: must be positive"),
    ("lead", -0.01, r"lead: must be positive"),
    ("I_r", [1.0, 1.0, 5.0], r"I_r: principal moments .* break the triangle inequality"),
    ("I_r", [-1.0, 9.0, 9.0], r"I_r: principal moments must be positive"),
    ("L_min", 0.9, r"L_min: must be below L_max \(0.86\), got 0.9"),
    ("L_min", 0.86, r"L_min: must be below L_max"),
    ("h_0", 0.9, r"h_0: home leg 1 length 0\.990\d m is outside the stroke \[0.4, 0.86\] m"),
    ("cone", 1.6, r"cone: must be in \(0, pi/2\)"),
    ("singularity_margin", 1.0, r"singularity_margin: must be in \(0, 1\)"),
    ("x_retracted", 0.5, r"x_retracted: must be below h_0"),
])
def test_bad_file_value_is_refused(tmp_path, entries, name, value, match):
    entries[name]["value"] = value
    path = _write(tmp_path / "bad.toml", entries)
    with pytest.raises(ParameterError, match=match) as exc:
        models.load(path)
    assert exc.value.name.split("[")[0] == name


def test_home_beyond_the_cone_is_refused(tmp_path, entries):
    """h_0 = 0.1 m: legs 0.425 m long (inside the stroke) lean 76 deg from the x axis."""
    entries["h_0"]["value"] = 0.1
    entries["x_retracted"]["value"] = 0.05
    with pytest.raises(ParameterError, match=r"h_0: home leg 1 makes 76\.\d+ deg with the x axis, "
                                             r"beyond the cone 70\.00 deg"):
        models.load(_write(tmp_path / "bad.toml", entries))


def test_geometry_singular_at_home_is_refused(tmp_path, entries):
    """rho = beta and r_r = r_b: six parallel legs cannot hold the ring laterally."""
    entries["r_r"]["value"] = entries["r_b"]["value"]
    entries["rho"]["value"] = entries["beta"]["value"]
    with pytest.raises(ParameterError, match=r"rho: the geometry is singular at home"):
        models.load(_write(tmp_path / "bad.toml", entries))


def test_unknown_entry_in_file_is_refused(tmp_path, entries):
    entries["m_ring"] = {"value": 40.0, "unit": "kg", "source": "typo"}
    with pytest.raises(ParameterError, match=r"m_ring: unknown parameter \(known: .*m_r"):
        models.load(_write(tmp_path / "bad.toml", entries))


def test_missing_entry_is_refused(tmp_path, entries):
    del entries["lead"]
    with pytest.raises(ParameterError, match=r"lead: missing from the parameter file"):
        models.load(_write(tmp_path / "bad.toml", entries))


def test_entry_without_source_is_refused(tmp_path, entries):
    del entries["J_in"]["source"]
    with pytest.raises(ParameterError, match=r"J_in: each entry needs its 'source'"):
        models.load(_write(tmp_path / "bad.toml", entries))


def test_entry_without_value_or_not_a_table_is_refused(tmp_path, entries):
    del entries["J_in"]["value"]
    with pytest.raises(ParameterError, match=r"J_in: each entry needs a table with a 'value'"):
        models.load(_write(tmp_path / "bad.toml", entries))
    path = tmp_path / "flat.toml"
    path.write_text("r_b = 0.7\n")
    with pytest.raises(ParameterError, match=r"r_b: each entry needs a table"):
        models.load(path)


def test_invalid_toml_is_refused(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[r_b\nvalue = 0.7\n")
    with pytest.raises(ParameterError, match=r"not a valid TOML parameter file"):
        models.load(path)


# -- refusals: overrides ------------------------------------------------------------------
@pytest.mark.parametrize("overrides, match", [
    ({"mass": 3.0}, r"mass: unknown parameter"),
    ({"m_r": "heavy"}, r"m_r: must be a number, got 'heavy'"),
    ({"m_r": False}, r"m_r: must be a number, got False"),
    ({"m_r": None}, r"m_r: must be a number, got None"),
    ({"m_r": float("inf")}, r"m_r: must be finite"),
    ({"beta": [0.0] * 5}, r"beta: must be a list of 6 numbers"),
    ({"I_r": [1, 1, 5]}, r"I_r: .*triangle inequality"),
    ({"h_0": 2.0}, r"h_0: home leg 1 length .* outside the stroke"),
    ({"L_max": 0.3}, r"^L_max: with this value the check of L_min fails: must be below L_max \(0\.3\), got 0\.4$"),
    ({"r_r": 0.7, "rho": list(models.default().beta)}, r"rho: the geometry is singular at home"),
])
def test_bad_override_is_refused(overrides, match):
    with pytest.raises(ParameterError, match=match):
        models.default().replace(overrides)


def test_override_must_be_a_mapping():
    with pytest.raises(ParameterError, match=r"model: must be an object of parameter overrides, got list"):
        models.default().replace([("m_r", 1.0)])


def test_parameter_error_is_a_value_error_with_name_and_reason():
    with pytest.raises(ValueError) as exc:
        models.default().replace({"m_r": -1})
    assert isinstance(exc.value, ParameterError)
    assert exc.value.name == "m_r"
    assert exc.value.reason == "must be positive, got -1.0"


def test_params_are_frozen():
    with pytest.raises(AttributeError):
        models.default().m_r = 1.0  # type: ignore[misc]


# -- payloads -----------------------------------------------------------------------------
def test_payload_from_request_packs_the_vector():
    assert np.all(models.payload_from_request(None) == 0)
    I = [[300.0, 10.0, -5.0], [10.0, 250.0, 2.0], [-5.0, 2.0, 200.0]]
    pl = models.payload_from_request({"mass": 1200, "inertia": I, "com": [0.8, 0.01, -0.02]})
    assert pl.tolist() == [1200.0, 0.8, 0.01, -0.02, 300.0, 250.0, 200.0, 10.0, -5.0, 2.0]
    pl = models.payload_from_request({"mass": 10.0, "inertia": [3.0, 2.0, 2.0]})
    assert pl.tolist() == [10.0, 0, 0, 0, 3.0, 2.0, 2.0, 0, 0, 0]


@pytest.mark.parametrize("payload, match", [
    ({"mass": -1.0, "inertia": [1, 1, 1]}, r"payload\.mass: must be a finite number >= 0 kg, got -1\.0"),
    ({"mass": math.nan, "inertia": [1, 1, 1]}, r"payload\.mass: must be a finite number"),
    ({"mass": "12 t"}, r"payload\.mass: must be a finite number"),
    ({"mass": True}, r"payload\.mass: must be a finite number"),
    ({"mass": 100.0, "inertia": [1.0, 1.0, 5.0]}, r"payload\.inertia: .*triangle inequality"),
    ({"mass": 100.0, "inertia": [-1.0, 1.0, 1.0]}, r"payload\.inertia: principal moments must be positive"),
    ({"mass": 100.0, "inertia": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]}, r"payload\.inertia: .*symmetric"),
    ({"mass": 100.0, "inertia": [1.0, 1.0]}, r"payload\.inertia: must be 3 principal moments or a 3x3"),
    ({"mass": 100.0, "inertia": [1.0, "a", 1.0]}, r"payload\.inertia: must be numbers"),
    ({"mass": 100.0, "inertia": [1.0, math.inf, 1.0]}, r"payload\.inertia: must be finite"),
    ({"mass": 0.0, "inertia": [1.0, 1.0, 1.0]}, r"payload\.inertia: a payload of zero mass has zero inertia"),
    ({"mass": 100.0, "inertia": [1, 1, 1], "com": [0.1, 0.2]}, r"payload\.com: must have shape \(3,\)"),
    ({"mass": 100.0, "inertia": [1, 1, 1], "com": [0.1, math.nan, 0]}, r"payload\.com: must be finite"),
    ({"mass": 100.0, "inertia": [1, 1, 1], "centre": [0, 0, 0]}, r"payload\.centre: unknown field"),
    ([100.0], r"payload: must be an object"),
])
def test_bad_payload_is_refused(payload, match):
    with pytest.raises(ParameterError, match=match):
        models.payload_from_request(payload)


def test_payload_refusal_names_the_given_field():
    with pytest.raises(ParameterError, match=r"request\.payload\.mass") as exc:
        models.payload_from_request({"mass": -5}, field="request.payload")
    assert exc.value.name == "request.payload.mass"


def test_retracted_pose_beyond_the_cone_is_refused():
    """x_retracted = 0.05 m: the retracted legs lean 83 deg (cone 70 deg): refused at load."""
    with pytest.raises(ParameterError, match=r"x_retracted: retracted leg \d makes 8\d\.\d+ deg"):
        models.default().replace({"x_retracted": 0.05})


def test_retracted_pose_below_the_stroke_is_refused():
    """L_min = 0.47 m: the retracted legs are 0.459 m long."""
    with pytest.raises(ParameterError, match=r"^L_min: with this value the check of x_retracted fails: retracted leg "
                                             r"\d length 0\.45\d+ m is outside the stroke") as exc:
        models.default().replace({"L_min": 0.47})
    assert exc.value.name == "L_min" and "x_retracted" in exc.value.inputs


def test_point_mass_payload_is_accepted():
    """A payload given by its mass alone is a point mass: zero inertia about its own centre."""
    v = models.payload_from_request({"mass": 12000.0, "com": [3.0, 0.0, 0.0]})
    assert v[0] == 12000.0 and np.all(v[4:] == 0.0)


# -- what a file says besides the values ----------------------------------------------------
def test_parameter_table_has_a_unit_and_a_description_for_every_parameter(entries):
    import dataclasses

    from models.params import parameter_table

    table = parameter_table()
    assert list(table) == [f.name for f in dataclasses.fields(models.Params)]
    for name, notes in table.items():
        assert notes == {"unit": entries[name]["unit"], "description": entries[name]["description"],
                         "source": entries[name]["source"]}, name
        assert len(notes["description"]) > 10 and notes["unit"], name


def test_parameter_table_of_a_file_falls_back_on_the_default_entry_by_entry(tmp_path, entries):
    from models.params import parameter_table

    entries["m_r"]["description"] = "The ring, weighed on the stand."
    del entries["tau_max"]["description"]
    del entries["cone"]["unit"]
    table = parameter_table(_write(tmp_path / "unit.toml", entries))
    default = parameter_table()
    assert table["m_r"]["description"] == "The ring, weighed on the stand."
    assert table["tau_max"]["description"] == default["tau_max"]["description"] == "Input-link torque limit [N m]."
    assert table["cone"]["unit"] == default["cone"]["unit"] == "rad"
    assert models.load(tmp_path / "unit.toml") == models.default()  # descriptions are no values
    (tmp_path / "bad.toml").write_text("[m_r\nvalue = 1")
    with pytest.raises(ParameterError, match="not a valid TOML"):
        parameter_table(tmp_path / "bad.toml")
