"""Validation helpers for the config dataclasses (JAX-free): every field is checked where it is
defined, and a bad value raises one ``ValueError`` that names the field and the value.

The rule of every config in ``parkour``: a config checks its own values on construction, in
``__post_init__``, so an invalid config cannot exist (tyro, ``dataclasses.replace`` and
``parkour.common.runs.config_from_dict`` all construct, so all are checked). A check that
needs context the config does not hold (the number of devices, what the command was given to
act on, a file on disk) is a named function or method taking that context
(``PPOConfig.check_devices(num_devices)``, ``EvalConfig.check_run_given()``), called where
that context is known. No config has a ``validate()`` method."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

INT32_MAX = 2**31 - 1
"""Largest count that still fits a JAX int32 (env batch sizes, step counters)."""


def _numbers(value: Any) -> list[float]:
    if isinstance(value, bool):
        return []
    if isinstance(value, (int, float)):
        return [float(value)]
    if isinstance(value, (tuple, list)):
        return [float(v) for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return []


def require_finite(cfg: Any, skip: tuple[str, ...] = ()) -> None:
    """Every number (and number in a tuple) among ``cfg``'s own dataclass fields is finite."""
    owner = type(cfg).__name__
    for f in dataclasses.fields(cfg):
        if f.name in skip:
            continue
        value = getattr(cfg, f.name)
        if any(not math.isfinite(x) for x in _numbers(value)):
            raise ValueError(f"{owner}.{f.name} must be finite, got {value!r}")


def require(cfg: Any, name: str, ok: bool, rule: str) -> None:
    """Raise ``ValueError('<Owner>.<name> must <rule>, got <value>')`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{type(cfg).__name__}.{name} must {rule}, got {getattr(cfg, name)!r}")


def non_negative(cfg: Any, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        require(cfg, name, isinstance(v, (int, float)) and v >= 0, "be >= 0")


def positive(cfg: Any, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        require(cfg, name, isinstance(v, (int, float)) and v > 0, "be > 0")


def int_between(cfg: Any, name: str, lo: int, hi: int = INT32_MAX) -> None:
    v = getattr(cfg, name)
    ok = isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi
    require(cfg, name, ok, f"be an integer in [{lo}, {hi}]")


def unit_interval(cfg: Any, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        require(cfg, name, isinstance(v, (int, float)) and 0.0 <= v <= 1.0, "lie in [0, 1]")
