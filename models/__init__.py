"""models: the 6-RUPU docking manipulator as a CasADi model (kinematics and dynamics, (3.14)).

Public surface: :class:`Params` and :func:`load` (parameter files), :class:`Model` (named
CasADi Functions and numeric wrappers), :func:`payload_from_request`, a floating base
(:class:`Base`, :func:`base_from_request`), the exceptions :class:`ParameterError` and
:class:`KinematicsError`, and the expression builders in :mod:`models.kinematics`,
:mod:`models.dynamics` and :mod:`models.two_body` (the base as a second free body).

Names are imported on first use (PEP 562): ``models.Params``, ``models.default``,
``models.payload_from_request`` and ``models.base_from_request`` need numpy only; CasADi is
loaded by the first use of ``Model``, ``KinematicsError``, ``dynamics``, ``kinematics`` or
``two_body``, so that request validation does not pay for it.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Params", "ParameterError", "KinematicsError", "Model", "DEFAULT_FILE", "PAYLOAD_SIZE",
    "default", "load", "payload_from_request", "payload_vector", "dynamics", "kinematics",
    "BASE_SIZE", "Base", "base_from_request", "two_body",
]

# name -> the submodule that defines it ("" when the name is the submodule itself)
_WHERE = {
    "Params": "params", "ParameterError": "params", "DEFAULT_FILE": "params", "default": "params",
    "load": "params",
    "PAYLOAD_SIZE": "payload", "payload_vector": "payload", "payload_from_request": "payload",
    "BASE_SIZE": "base", "Base": "base", "base_from_request": "base",
    "KinematicsError": "model", "Model": "model",
    "dynamics": "", "kinematics": "", "two_body": "",
}


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(f".{where or name}", __name__)
    value = module if not where else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
