"""The MuJoCo / MJX version guard and the project's pinned versions.

MuJoCo (the C library, ``mujoco`` / ``mujoco-core``) and MJX (``mujoco-mjx``) are released
together; an MJX of one release reads model fields of that release only (e.g. MJX 3.17 on
MuJoCo 4.1 fails in ``mjx.put_model`` on ``geom_solmix``). The guard compares the installed
pair before MJX is imported and, on a mismatch, raises one :class:`VersionMismatch` whose text
names both versions and the command that installs the pinned pair. The pins themselves have
one owner, ``pyproject.toml``; they are read back here from the installed package metadata.
"""

from __future__ import annotations

import re
from importlib import metadata

DIST = "curriculum-parkour"
"""This project's distribution name (pyproject ``[project] name``)."""
TRAIN_EXTRA = "train"
"""The extra of pyproject.toml that holds the training stack (JAX, MuJoCo, MJX, ...); the base
install is JAX-free, for the robot's computer (extra ``deploy``)."""
LOCK_FILE = "requirements-lock.txt"
"""The pip constraints file with every package of the resolved environment (repository root)."""


EXTRA_OF_MODULE: dict[str, str] = {
    **dict.fromkeys(("jax", "jaxlib", "flax", "optax", "orbax", "mujoco", "mujoco_mjx", "rich",
                     "matplotlib", "tensorboardX"), TRAIN_EXTRA),
    **dict.fromkeys(("onnx", "onnxruntime", "cyclonedds"), "deploy"),
    "jax2onnx": "export",
    "warp": "warp",
}
"""A third-party module a command imports -> the extra of pyproject.toml that installs it (the
base install is numpy + tyro only)."""
COMMAND_EXTRA: dict[str, str] = {"export": "export"}
"""Commands with an extra of their own that holds every package they import."""


def missing_extra(command: str, err: ModuleNotFoundError) -> str | None:
    """The one line ``parkour COMMAND`` answers a missing optional package with (which extra,
    the pip command), or None where ``err`` is not a package of an extra (a bug: not hidden)."""
    module = (err.name or "").split(".")[0]
    if module not in EXTRA_OF_MODULE:
        return None
    extra = COMMAND_EXTRA.get(command, EXTRA_OF_MODULE[module])
    return (f"parkour {command} needs {module}, which is not installed: it comes with the "
            f"'{extra}' extra, pip install '{DIST}[{extra}]' (from a clone: pip install -c "
            f"{LOCK_FILE} -e '.[{extra}]')")


KNOWN_PAIRS: dict[tuple[int, int], tuple[int, int]] = {(3, 17): (4, 0)}
"""MJX major.minor -> the MuJoCo major.minor it was measured to work with, besides its own
(MJX 3.17 was the MJX of MuJoCo 4.0: no mujoco-mjx 4.0 was released; docs/choices.md)."""


class VersionMismatch(ImportError):
    """The installed MuJoCo and MJX are not one release (the message is one line)."""


def installed_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def major_minor(version: str) -> tuple[int, int]:
    """'4.1.0' -> (4, 1); '4.1.0.dev3' -> (4, 1). Raises ValueError on anything else."""
    m = re.match(r"^(\d+)\.(\d+)", version)
    if m is None:
        raise ValueError(f"not a version: {version!r}")
    return int(m.group(1)), int(m.group(2))


def pinned_versions() -> dict[str, str]:
    """{name: version} of the ``==`` pins among this project's own requirements and its
    :data:`TRAIN_EXTRA` (where MuJoCo / MJX are pinned; from the installed metadata of
    pyproject.toml; {} when the project is not installed)."""
    try:
        reqs = metadata.requires(DIST) or []
    except metadata.PackageNotFoundError:
        return {}
    out = {}
    for req in reqs:
        if "extra ==" in req and f'extra == "{TRAIN_EXTRA}"' not in req:
            continue
        m = re.match(r"^\s*([A-Za-z0-9_.\-]+)(?:\[[^\]]*\])?\s*==\s*([^\s;,]+)", req)
        if m:
            out[m.group(1).lower().replace("_", "-")] = m.group(2)
    return out


def fix_command() -> str:
    """The pip command that installs the pinned MuJoCo / MJX pair."""
    pins = pinned_versions()
    parts = [f"'{name}=={pins[name]}'" for name in ("mujoco", "mujoco-mjx") if name in pins]
    if not parts:
        return f"pip install -c {LOCK_FILE} -e ."
    return "pip install " + " ".join(parts)


def check_mujoco_versions(mujoco_version: str | None, mjx_version: str | None) -> None:
    """Raise :class:`VersionMismatch` unless both are installed and are one release: the same
    major.minor, or a pair of :data:`KNOWN_PAIRS`."""
    if mujoco_version is None or mjx_version is None:
        missing = "mujoco" if mujoco_version is None else "mujoco-mjx"
        raise VersionMismatch(f"{missing} is not installed; fix: {fix_command()}")
    mj, mx = major_minor(mujoco_version), major_minor(mjx_version)
    if mj != mx and KNOWN_PAIRS.get(mx) != mj:
        raise VersionMismatch(
            f"mujoco {mujoco_version} and mujoco-mjx {mjx_version} are not one release (MJX "
            f"reads the model of its own MuJoCo release only); fix: {fix_command()}"
        )


def check_installed() -> None:
    """:func:`check_mujoco_versions` on the installed MuJoCo (its compiled module's version)
    and MJX (its distribution's)."""
    import mujoco

    check_mujoco_versions(getattr(mujoco, "__version__", None), installed_version("mujoco-mjx"))
