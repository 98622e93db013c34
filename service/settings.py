"""The service's settings file (service/settings.toml), read once through the planner's strict reader.

:data:`SERVICE_SCHEMA` says what each key must be; :func:`settings` refuses an unknown, missing
or impossible key naming ``file: section.key`` (:class:`planner.config.SettingsError`). The
client's defaults that must equal the service's own are :class:`~planner.config.Derived` from
them, not written twice: ``client.timeout`` is ``pool.default_timeout`` and ``client.connect``
is ``zenoh.default_listen``.
"""
from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Sequence

import zenoh

from planner.config import (NON_NEGATIVE, POSITIVE, Derived, Number, Schema, Settings, Text, Vector,
                            load_settings)

__all__ = ["SERVICE_SETTINGS_FILE", "SERVICE_SCHEMA", "settings", "file_config"]

SERVICE_SETTINGS_FILE = Path(__file__).with_name("settings.toml")

SERVICE_SCHEMA: Schema = {
    "zenoh": {"prefix": Text(), "default_listen": Text(), "handover_timeout": POSITIVE,
              "handover_linger": NON_NEGATIVE, "discovery_timeout": POSITIVE,
              "inbox_max": Number(low=1, integer=True)},
    "pool": {"queue": Number(low=0, integer=True), "default_timeout": POSITIVE, "max_timeout": POSITIVE,
             "kill_grace": NON_NEGATIVE, "start_timeout": POSITIVE, "shutdown_grace": NON_NEGATIVE,
             "blas_threads": Number(low=1, integer=True), "library": Vector(Text(), optional=True)},
    "client": {"timeout": Derived("pool.default_timeout"), "connect": Derived("zenoh.default_listen"),
               "info_timeout": POSITIVE, "busy_retries": Number(low=0, integer=True), "busy_backoff": POSITIVE,
               "busy_backoff_max": POSITIVE},
}
"""service/settings.toml: its sections, keys and what each value must be."""


@functools.cache
def settings() -> Settings:
    """The sections of service/settings.toml (``zenoh``, ``pool``, ``client``), checked, read-only."""
    return load_settings(SERVICE_SETTINGS_FILE, SERVICE_SCHEMA)


def file_config(path: str | os.PathLike, *, mode: str | None = None, listen: Sequence[str] = (),
                connect: Sequence[str] = ()) -> zenoh.Config:
    """A Zenoh json5 file passed through, with only the flags given applied on top."""
    cfg = zenoh.Config.from_file(str(path))
    if mode is not None:
        cfg.insert_json5("mode", json.dumps(mode))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg
