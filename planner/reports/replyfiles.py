"""Reply files: a plan reply written to and read back from ``.json``, ``.npz`` or ``.csv``.

``.json`` is the reply as sent; ``.npz`` holds one array per per-sample field and
``reply_json``, the JSON text of every other field; ``.csv`` is a table (a header line
``name [unit]`` and one row per sample) with every other field in ``<stem>.meta.json``
beside it. :func:`read_reply` reads all three back (a ``.csv`` with its ``.meta.json``).
:func:`check_output_path` and :func:`make_output_folder` refuse, before any work, an output
that cannot be written.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import zipfile
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..json_input import read_json

__all__ = ["REPLY_FORMATS", "write_reply", "read_reply", "csv_meta_path", "reply_columns",
           "check_output_path", "make_output_folder"]

REPLY_FORMATS = (".json", ".npz", ".csv")
"""The file formats of a reply, by suffix (what ``plan -o`` writes and ``check`` reads)."""

_ARRAY_LABELS = {
    "t": ["t"],
    "phase": ["phase"],
    "alpha": [f"alpha_{i}" for i in range(1, 7)],
    "alpha_dot": [f"alpha_dot_{i}" for i in range(1, 7)],
    "tau": [f"tau_{i}" for i in range(1, 7)],
    "pose": ["x_c", "y_c", "z_c", "psi", "theta", "phi"],
    "velocity": ["v_x", "v_y", "v_z", "omega_x", "omega_y", "omega_z"],
    "leg_length": [f"leg_length_{i}" for i in range(1, 7)],
    "interface_load": ["axial", "lateral", "bending", "torsion"],
    # a floating base: B in I, and its twist in I
    "base_pose": ["x_B", "y_B", "z_B", "psi_B", "theta_B", "phi_B"],
    "base_velocity": ["v_x_B", "v_y_B", "v_z_B", "omega_x_B", "omega_y_B", "omega_z_B"],
    # gain (N x 6 x 12): drive i's gain on state error coordinate j, row by row
    "gain": [f"gain_{i}_{j}" for i in range(1, 7) for j in range(1, 13)],
}
# "-": dimensionless (phase is an index into the reply's phases).
_ARRAY_UNITS = {
    "t": ["s"], "phase": ["-"], "alpha": ["rad"] * 6, "alpha_dot": ["rad/s"] * 6,
    "tau": ["N m"] * 6, "pose": ["m"] * 3 + ["rad"] * 3, "velocity": ["m/s"] * 3 + ["rad/s"] * 3,
    "leg_length": ["m"] * 6, "interface_load": ["N", "N", "N m", "N m"],
    "base_pose": ["m"] * 3 + ["rad"] * 3, "base_velocity": ["m/s"] * 3 + ["rad/s"] * 3,
    "gain": ["N m/m"] * 3 + ["N m/rad"] * 3 + ["N m/(m/s)"] * 3 + ["N m/(rad/s)"] * 3,
}
_ARRAY_UNITS["gain"] = _ARRAY_UNITS["gain"] * 6
_INTEGER_ARRAYS = ("phase",)
_MAX_COLUMNS = max(len(v) for v in _ARRAY_LABELS.values())  # the widest sample of a reply array (gain: 72)
# What reading a damaged .npz raises, from numpy, zipfile (a corrupt directory: BadZipFile,
# NotImplementedError for an impossible version, RuntimeError for an "encrypted" entry) and zlib.
_DAMAGED = (OSError, EOFError, ValueError, KeyError, RuntimeError, NotImplementedError, zipfile.BadZipFile, zlib.error)
_HEADER = re.compile(r"^\s*(?P<name>[^\[\]]*?)\s*(\[(?P<unit>[^\]]*)\])?\s*$")


def _array_fields(reply: Mapping[str, Any]) -> list[str]:
    """The names of the reply's per-sample arrays (same length as ``t``), t first."""
    t = reply.get("t")
    if not isinstance(t, list) or not t:
        return []
    n = len(t)
    names = ["t"]
    for k, v in reply.items():
        if k == "t" or not isinstance(v, list) or len(v) != n:
            continue
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            continue
        if a.ndim in (1, 2, 3):  # 3: gain, N x 6 x 12
            names.append(k)
    return names


def reply_columns(reply: Mapping[str, Any]) -> tuple[list[str], list[str], np.ndarray]:
    """The reply's arrays as one table.

    Returns
    -------
    names : list of str
        Column names (``t``, ``alpha_1`` ... ``torsion``, ``phase``, in the reply's order).
    units : list of str
        Their units ("" when unknown, "-" dimensionless).
    data : ndarray, shape (N, columns)
    """
    names, units, cols = [], [], []
    for k in _array_fields(reply):
        a = np.asarray(reply[k], dtype=float)
        a = a.reshape(len(a), -1)
        labels = _ARRAY_LABELS.get(k)
        if labels is None or len(labels) != a.shape[1]:
            labels = [k] if a.shape[1] == 1 else [f"{k}_{i}" for i in range(1, a.shape[1] + 1)]
            u = [""] * a.shape[1]
        else:
            u = _ARRAY_UNITS[k]
        names += labels
        units += u
        cols.append(a)
    data = np.hstack(cols) if cols else np.zeros((0, 0))
    return names, units, data


def csv_meta_path(path: str | os.PathLike) -> Path:
    """Where :func:`write_reply` puts the non-array fields of a .csv reply: ``<stem>.meta.json``."""
    p = Path(path)
    return p.with_name(p.stem + ".meta.json")


def check_output_path(path: str | os.PathLike, formats: tuple[str, ...] = REPLY_FORMATS) -> Path:
    """Refuse, before any work, an output file that cannot be written.

    Raises
    ------
    ValueError
        The suffix is not one of ``formats``, or the folder (or its nearest existing parent)
        is not a writable folder.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError("is a folder, not a file")
    if p.suffix.lower() not in formats:
        raise ValueError(f"unknown format {p.suffix or '(no suffix)'!r}: use {', '.join(formats)}")
    parent = p.parent.resolve()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{str(parent)!r} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"the folder {str(parent)!r} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError("the file exists and is not writable")
    return p


def make_output_folder(path: str | os.PathLike) -> Path:
    """The results folder of a batch or a study, made if needed.

    Raises
    ------
    ValueError
        It cannot be made (a file is in the way, no permission), or it is not writable.
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot make the results folder ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError("the results folder is not writable")
    return p


def write_reply(reply: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write a reply by the file's suffix: ``.json`` (the whole reply), ``.npz`` or ``.csv``.

    ``.npz``: one array per per-sample field (``t``, ``alpha``, ... with their reply shapes)
    and ``reply_json``, the JSON text of every other field (``np.load(f)["reply_json"].item()``).
    ``.csv``: a plain table, a header line ``name [unit]`` (``t [s]``, ``alpha_1 [rad]`` ...
    ``tau_1 [N m]`` ... ``axial [N]`` ... ``phase [-]``) and one row per sample, readable by
    any CSV reader; every other field, with the columns' names and units, goes to
    ``<stem>.meta.json`` beside it.

    Raises
    ------
    ValueError
        For any other suffix.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in REPLY_FORMATS:
        raise ValueError(f"unknown output extension {ext!r} for {str(p)!r}: use {', '.join(REPLY_FORMATS)}")
    arrays = _array_fields(reply)
    rest = {k: v for k, v in reply.items() if k not in arrays}
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    if ext == ".json":
        tmp.write_text(json.dumps(reply, separators=(",", ":")) + "\n", encoding="utf-8")
    elif ext == ".npz":
        data = {k: np.asarray(reply[k], dtype=float) for k in arrays}
        for k in _INTEGER_ARRAYS:
            if k in data:
                data[k] = data[k].astype(np.int64)
        data["reply_json"] = np.array(json.dumps(rest))
        with tmp.open("wb") as fh:
            np.savez_compressed(fh, **data)
    else:
        names, units, table = reply_columns(reply)
        shapes = {k: np.asarray(reply[k]).shape for k in arrays}
        meta = {**rest, "columns": names, "units": dict(zip(names, units)),
                "arrays": {k: {"ndim": len(shapes[k]), **({"shape": list(shapes[k][1:])} if len(shapes[k]) > 2 else {})}
                           for k in arrays}}
        meta_path = csv_meta_path(p)
        meta_tmp = meta_path.with_name(meta_path.name + ".part")
        meta_tmp.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        os.replace(meta_tmp, meta_path)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([f"{n} [{u}]" if u else n for n, u in zip(names, units)])
        for row in table:
            w.writerow([repr(float(x)) if math.isfinite(x) else "nan" for x in row])
        tmp.write_text(buf.getvalue(), encoding="utf-8")
    os.replace(tmp, p)
    return p


def _read_csv(p: Path) -> dict[str, Any]:
    meta_path = csv_meta_path(p)
    try:
        meta = read_json(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{str(p)!r}: a .csv reply needs its {meta_path.name} beside it "
                         f"(written with it by plan -o)") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{str(meta_path)!r}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("columns"), list):
        raise ValueError(f"{str(meta_path)!r}: not the metadata of a dockplan .csv reply")
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        header = [_HEADER.match(h).group("name") for h in rows[0]]
        table = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float).reshape(len(rows) - 1, len(header))
    except (IndexError, ValueError, AttributeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{str(p)!r}: not a dockplan .csv reply ({exc})") from None
    if header != meta["columns"]:
        raise ValueError(f"{str(p)!r}: its columns do not match {meta_path.name}")
    arrays = meta.pop("arrays", None)
    meta.pop("columns"), meta.pop("units", None)
    if arrays is None:  # written before the array shapes were kept
        arrays = {k: {"ndim": 1 if len(v) == 1 else 2} for k, v in _ARRAY_LABELS.items()}
    col = {name: i for i, name in enumerate(header)}
    reply = dict(meta)
    for k, spec in _array_specs(arrays, meta_path.name).items():
        labels = _ARRAY_LABELS.get(k, [k])
        if not all(c in col for c in labels):
            labels = sorted((c for c in header if re.fullmatch(rf"{re.escape(k)}_\d+", c)),
                            key=lambda c: int(c.rsplit("_", 1)[1]))
        if not labels:
            continue
        a = table[:, [col[c] for c in labels]]
        a = a[:, 0] if spec["ndim"] == 1 else a
        if spec["ndim"] > 2:
            if math.prod(spec["shape"]) != a.shape[1]:
                raise ValueError(f"{meta_path.name}: arrays.{k}.shape {spec['shape']} does not hold its "
                                 f"{a.shape[1]} columns")
            a = a.reshape(len(a), *spec["shape"])
        reply[k] = a.astype(np.int64).tolist() if k in _INTEGER_ARRAYS else a.tolist()
    return reply


def _array_specs(arrays: Any, where: str) -> dict[str, dict[str, Any]]:
    """The ``arrays`` of a .csv reply's metadata, checked: {name: {"ndim": 1, 2 or 3, "shape":
    [positive integers] (ndim 3)}}; a ValueError naming ``where`` and the entry otherwise."""
    if not isinstance(arrays, dict):
        raise ValueError(f"{where}: arrays must be an object {{name: {{ndim, shape}}}}, got {type(arrays).__name__}")
    out = {}
    for k, spec in arrays.items():
        ndim = spec.get("ndim", 2) if isinstance(spec, dict) else None
        if isinstance(ndim, bool) or ndim not in (1, 2, 3):
            raise ValueError(f"{where}: arrays.{k} must be {{ndim: 1, 2 or 3}}, got {spec!r}"[:200])
        shape = spec.get("shape") if ndim == 3 else None
        if ndim == 3 and not (isinstance(shape, list) and shape and all(
                isinstance(n, int) and not isinstance(n, bool) and 0 < n <= _MAX_COLUMNS for n in shape)):
            raise ValueError(f"{where}: arrays.{k}.shape must list the sizes of a sample, got {shape!r}"[:200])
        out[k] = {"ndim": ndim, "shape": shape}
    return out


def read_reply(path: str | os.PathLike) -> dict[str, Any]:
    """Read a reply written by :func:`write_reply` (.json, .npz, or .csv with its .meta.json)
    or received from anywhere (.json). NaN and Infinity are refused, as JSON does.

    Raises
    ------
    ValueError
        When the file is not a reply (not an object with a ``status``), or of another format.
    OSError
        When it cannot be read.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".npz":
        try:
            z = np.load(p, allow_pickle=False)
        except FileNotFoundError:
            raise
        except _DAMAGED as exc:
            raise ValueError(f"{str(p)!r}: not a readable .npz file ({exc})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError(f"{str(p)!r}: not a dockplan reply (a .npy array, not an .npz archive)")
        with z:
            if "reply_json" not in z.files:
                raise ValueError(f"{str(p)!r}: not a dockplan reply (.npz without reply_json)")
            try:
                reply = read_json(str(z["reply_json"].item()))
                if not isinstance(reply, dict):
                    raise ValueError(f"reply_json holds {type(reply).__name__}, not an object")
                for k in z.files:
                    if k != "reply_json":
                        reply[k] = z[k].tolist()
            except _DAMAGED as exc:
                raise ValueError(f"{str(p)!r}: not a readable dockplan .npz reply ({exc})") from None
    elif ext == ".csv":
        reply = _read_csv(p)
    else:
        formats = "a reply is read from .json, .npz, or .csv with its .meta.json"
        try:
            reply = read_json(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise ValueError(f"{str(p)!r}: not a JSON text ({formats})") from None
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"{str(p)!r}: not valid JSON ({exc}; {formats})") from None
    if not isinstance(reply, dict) or "status" not in reply:
        raise ValueError(f"{str(p)!r}: not a reply (a JSON object with a 'status')")
    return reply
