"""models: the 6-RUPU docking manipulator as a CasADi model (kinematics and dynamics, (3.14)).

Public surface: :class:`Params` and :func:`load` (parameter files), :class:`Model` (named
CasADi Functions and numeric wrappers), :func:`payload_from_request`, the exceptions
:class:`ParameterError` and :class:`KinematicsError`, and the expression builders in
:mod:`models.kinematics` and :mod:`models.dynamics`.

Names are imported on first use (PEP 562): ``models.Params``, ``models.default`` and
``models.payload_from_request`` need numpy only; CasADi is loaded by the first use of
``Model``, ``KinematicsError``, ``dynamics`` or ``kinematics``, so that request validation
does not pay for it.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Params", "ParameterError", "KinematicsError", "Model", "DEFAULT_FILE", "PAYLOAD_SIZE",
    "default", "load", "payload_from_request", "payload_vector", "dynamics", "kinematics",
]

# name -> the submodule that defines it ("" when the name is the submodule itself)
_WHERE = {
    "Params": "params", "ParameterError": "params", "DEFAULT_FILE": "params", "default": "params",
    "load": "params",
    "PAYLOAD_SIZE": "payload", "payload_vector": "payload", "payload_from_request": "payload",
    "KinematicsError": "model", "Model": "model",
    "dynamics": "", "kinematics": "",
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
