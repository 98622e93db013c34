"""The settings files and their one strict reader (planner/config.py).

Every settings file of the project (planner/settings.toml, planner/analyses/studies.toml,
planner/flight/flight.toml, service/settings.toml) is read by planner.config.read_settings against
its schema. Each is edited here the ways a person gets a settings file wrong (a misspelt key, a
section left out, a key left out, a value of the wrong type or out of range, a derived value set
by hand), and the refusal must name ``file: section.key`` and the reason. The values derived from
another setting are compared with the raw TOML of their source, read by tomllib (not the loader).
"""
from __future__ import annotations

import os
import pickle
import re
import tomllib
from pathlib import Path
from typing import Callable

import pytest

from planner.analyses.studies import STUDIES_FILE, AxisSettings, load_study_settings
from planner.config import (PLANNER_SCHEMA, PLANNER_SETTINGS_FILE, Settings, SettingsError, default_settings,
                            load_settings, read_settings)
from planner.flight.settings import FLIGHT_FILE, flight_settings
from planner.problem import METHODS
from service.settings import SERVICE_SCHEMA, SERVICE_SETTINGS_FILE, settings as service_settings


def _add(text: str, section: str, line: str) -> str:
    """``line`` added as the first key of ``[section]``."""
    header = f"[{section}]\n"
    assert header in text
    return text.replace(header, header + line + "\n", 1)


def _drop_section(text: str, section: str) -> str:
    """``[section]`` and its keys removed (up to the next header)."""
    out, n = re.subn(rf"^\[{re.escape(section)}\]\n(?:(?!\[).*\n)*", "", text, count=1, flags=re.M)
    assert n == 1
    return out


def _set(text: str, key: str, value: str) -> str:
    """The first line ``key = ...`` set to ``key = value`` (its comment dropped)."""
    out, n = re.subn(rf"^{re.escape(key)} *=.*$", f"{key} = {value}", text, count=1, flags=re.M)
    assert n == 1
    return out


def _drop_key(text: str, key: str) -> str:
    out, n = re.subn(rf"^{re.escape(key)} *=.*\n", "", text, count=1, flags=re.M)
    assert n == 1
    return out


def _planner(path: Path):
    return load_settings(path)


def _service(path: Path):
    return load_settings(path, SERVICE_SCHEMA)


FILES: dict[str, tuple[Path, Callable[[Path], object]]] = {
    "planner": (PLANNER_SETTINGS_FILE, _planner),
    "studies": (STUDIES_FILE, load_study_settings),
    "flight": (FLIGHT_FILE, flight_settings),
    "service": (SERVICE_SETTINGS_FILE, _service),
}

# (file, edit of its text, what the refusal must say after "<file>: ")
BROKEN = [
    ("planner", lambda t: _add(t, "margins", "limt = 1"), r"margins\.limt: unknown setting \(known: .*limit"),
    ("planner", lambda t: _drop_section(t, "store"), r"store: section missing"),
    ("planner", lambda t: _drop_key(t, "plans"), r"store\.plans: missing"),
    ("planner", lambda t: _set(t, "intervals", "1"), r"grid\.intervals: must be >= 2, got 1"),
    ("planner", lambda t: _set(t, "intervals", "40.5"), r"grid\.intervals: must be an integer, got 40\.5"),
    ("planner", lambda t: _set(t, "method", '"euler"'), r"grid\.method: must be one of 'hermite-simpson'"),
    ("planner", lambda t: _set(t, "jit", "1"), r"nlp\.jit: must be one of false, true, 'background', 'cached', got 1"),
    ("planner", lambda t: _set(t, "capture", "{ min = 1.0 }"), r"duration\.capture\.max: missing"),
    ("planner", lambda t: _set(t, "com", "[3.0, 0.0]"), r"vehicle\.com: must be a list of 3 items"),
    ("planner", lambda t: _set(t, "stroke_use", "1.5"), r"guess\.stroke_use: must be in \(0, 1\], got 1\.5"),
    ("planner", lambda t: t + "\n[extra]\nx = 1\n", r"extra: unknown section"),
    ("studies", lambda t: _add(t, "boundary", "retires = 2"), r"boundary\.retires: unknown setting"),
    ("studies", lambda t: _drop_section(t, "montecarlo"), r"montecarlo: section missing"),
    ("studies", lambda t: _set(t, "confidence", "1.5"), r"montecarlo\.confidence: must be in \(0, 1\), got 1\.5"),
    ("studies", lambda t: _set(t, "tol", "0"), r"boundary\.closing_speed\.tol: must be > 0, got 0"),
    ("studies", lambda t: _set(t, "max", "-0.1"), r"boundary\.closing_speed\.max: must be > 0, got -0\.1"),
    ("studies", lambda t: _set(t, "max", "0.0001").replace("min = 0.0", "min = 0.001", 1),
     r"boundary\.closing_speed: max must exceed min"),
    ("studies", lambda t: _set(t, "percentiles", "[5, 101]"), r"montecarlo\.percentiles\[1\]: must be in \[0, 100\]"),
    ("flight", lambda t: _add(t, "loop", "gain = 2"), r"loop\.gain: unknown setting"),
    ("flight", lambda t: _add(t, "loop", "control_rate = 100.0"),
     r"loop\.control_rate: not set here: it is feedback\.control_rate of .*planner/settings\.toml"),
    ("flight", lambda t: _set(t, "speed", "-1"), r"targets\.speed: must be > 0, got -1"),
    ("flight", lambda t: _set(t, "hold", "0.3"), r"loop: hold \(0\.3 s\) must be shorter than the replan period"),
    ("flight", lambda t: _drop_section(t, "targets"), r"targets: section missing"),
    ("service", lambda t: _add(t, "zenoh", "port = 7447"), r"zenoh\.port: unknown setting"),
    ("service", lambda t: _add(t, "client", "timeout = 30.0"),
     r"client\.timeout: not set here: it is pool\.default_timeout of this file \(60\.0\)"),
    ("service", lambda t: _set(t, "queue", "-1"), r"pool\.queue: must be >= 0, got -1"),
    ("service", lambda t: _set(t, "prefix", '""'), r"zenoh\.prefix: must be a non-empty string"),
    ("service", lambda t: _drop_section(t, "pool"), r"pool: section missing"),
]


@pytest.mark.parametrize("name", sorted(FILES))
def test_every_settings_file_loads_as_shipped(name):
    path, loader = FILES[name]
    assert loader(path) is not None


@pytest.mark.parametrize("name, edit, message", BROKEN, ids=[f"{b[0]}-{i}" for i, b in enumerate(BROKEN)])
def test_a_broken_settings_file_is_refused_naming_file_section_and_key(tmp_path, name, edit, message):
    path, loader = FILES[name]
    broken = tmp_path / path.name
    broken.write_text(edit(path.read_text()))
    with pytest.raises(SettingsError, match=re.escape(f"{broken}: ") + message):
        loader(broken)


def test_not_toml_and_unreadable_are_refused_naming_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid\n")
    with pytest.raises(SettingsError, match=re.escape(f"{bad}: not a valid TOML settings file")):
        read_settings(bad, PLANNER_SCHEMA)
    with pytest.raises(SettingsError, match=re.escape(f"{tmp_path / 'none.toml'}: cannot read")):
        read_settings(tmp_path / "none.toml", PLANNER_SCHEMA)


def test_derived_values_equal_their_source_and_follow_it(tmp_path):
    raw = tomllib.loads(SERVICE_SETTINGS_FILE.read_text())
    s = service_settings()
    assert "timeout" not in raw["client"] and "connect" not in raw["client"]  # written once only
    assert s["client"]["timeout"] == raw["pool"]["default_timeout"]
    assert s["client"]["connect"] == raw["zenoh"]["default_listen"]
    edited = tmp_path / "settings.toml"
    edited.write_text(_set(SERVICE_SETTINGS_FILE.read_text(), "default_timeout", "42.5"))
    assert load_settings(edited, SERVICE_SCHEMA)["client"]["timeout"] == 42.5
    # A loaded object goes back and forth (to_dict, pickling) with its derived values.
    assert Settings(s.to_dict(), "copy", SERVICE_SCHEMA) == s == pickle.loads(pickle.dumps(s))
    planner_raw = tomllib.loads(PLANNER_SETTINGS_FILE.read_text())
    assert "control_rate" not in tomllib.loads(FLIGHT_FILE.read_text())["loop"]
    assert flight_settings().control_rate == planner_raw["feedback"]["control_rate"]


def test_planner_settings_are_read_only_comparable_and_cross_processes():
    d = default_settings().to_dict()
    d["grid"]["intervalz"] = 3
    with pytest.raises(SettingsError, match=r"<dict>: grid\.intervalz: unknown setting"):
        Settings(d)
    s = default_settings()
    with pytest.raises(TypeError):
        s["grid"]["method"] = "x"  # read-only
    with pytest.raises(AttributeError):
        s.source = "x"
    assert load_settings() == s and hash(load_settings()) == hash(s)
    assert pickle.loads(pickle.dumps(s)) == s  # crosses process boundaries
    # Ipopt's options are passed through: one left out takes Ipopt's default (not an error).
    d = s.to_dict()
    del d["ipopt"]["mumps_scaling"]
    assert "mumps_scaling" not in Settings(d)["ipopt"]


def test_the_schema_knows_the_planner_methods():
    """grid.method's choices are the transcriptions the planner has (planner.problem.METHODS)."""
    assert PLANNER_SCHEMA["grid"]["method"].options == METHODS


def test_axis_settings_share_the_file_rules():
    with pytest.raises(SettingsError, match=r"^tol: must be > 0, got 0\.0$"):
        AxisSettings(min=0.0, max=1.0, tol=0.0)
    with pytest.raises(SettingsError, match=r"^min: must be >= 0, got -1\.0$"):
        AxisSettings(min=-1.0, max=1.0, tol=0.1)


def test_reading_settings_changes_nothing_process_wide():
    env, cwd = dict(os.environ), os.getcwd()
    for name, (path, loader) in FILES.items():
        loader(path)
    assert dict(os.environ) == env and os.getcwd() == cwd
