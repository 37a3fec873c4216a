"""The install: the locked versions are the installed ones, the MuJoCo / MJX pins are one
release, and the version guard answers a mismatch with one line."""

import os
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from parkour.common import versions

ROOT = Path(__file__).resolve().parents[2]


def _lock() -> dict[str, str]:
    out = {}
    for line in (ROOT / versions.LOCK_FILE).read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, version = line.partition("==")
        assert sep and version, f"not an exact pin: {line!r}"
        out[name.lower().replace("_", "-")] = version
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_installed_packages_are_the_locked_ones() -> None:
    lock = {_norm(k): v for k, v in _lock().items()}
    installed = {_norm(d.metadata["Name"]): d.version for d in metadata.distributions()}
    wrong = {k: (installed[k], v) for k, v in lock.items() if k in installed and installed[k] != v}
    assert not wrong, f"installed != locked (installed, locked): {wrong}; reinstall with " \
                      f"pip install -c {versions.LOCK_FILE} -e '.[dev]'"
    # everything the project needs at run time is in the lock (and installed)
    needed = [_norm(re.split(r"[<>=\[;~! ]", r, maxsplit=1)[0])
              for r in metadata.requires(versions.DIST) or [] if "extra ==" not in r]
    assert needed and not [n for n in needed if n not in lock or n not in installed]


def test_mujoco_pins_are_one_release_in_pyproject_and_lock() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    train = project["optional-dependencies"][versions.TRAIN_EXTRA]
    pins = dict(re.match(r"([a-z\-]+)==(.+)", d).groups() for d in train
                if d.startswith("mujoco"))
    lock = _lock()
    assert pins["mujoco"] == pins["mujoco-mjx"] == lock["mujoco"] == lock["mujoco-mjx"]
    assert lock["mujoco-core"] == pins["mujoco"]
    assert project["optional-dependencies"]["warp"] == [f"mujoco-mjx[warp]=={pins['mujoco']}"]
    # requires-python agrees with what the pinned MuJoCo / MJX need (>= 3.11)
    for name in ("mujoco", "mujoco-mjx"):
        needs = metadata.metadata(name)["Requires-Python"]
        assert needs == project["requires-python"] == ">=3.11", (name, needs)
    assert versions.pinned_versions()["mujoco-mjx"] == pins["mujoco-mjx"]


def test_the_deploy_extra_is_light_and_dev_holds_everything() -> None:
    """The robot's install (``.[deploy]``, on top of the base) names no training package;
    the README's ``.[dev]`` install brings the training stack and the deploy extra."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    names = lambda reqs: {_norm(re.split(r"[<>=\[;~! ]", r, maxsplit=1)[0]) for r in reqs}
    robot = names(project["dependencies"]) | names(extras["deploy"])
    heavy = {"jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx"}
    assert not robot & heavy and {"numpy", "onnxruntime"} <= robot
    assert heavy - {"jaxlib"} <= names(extras[versions.TRAIN_EXTRA])
    assert f"curriculum-parkour[{versions.TRAIN_EXTRA},deploy]" in extras["dev"]


def test_the_deploy_extra_brings_the_dds_of_the_sdk_install() -> None:
    """The robot's install has the Cyclone DDS the SDK install command pins; the SDK itself is
    in no extra (it installs only with --no-deps, one command in docs/deployment.md)."""
    from parkour.deploy.dds import SDK_INSTALL

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    pin = re.search(r"cyclonedds==[0-9.]+", SDK_INSTALL)
    assert pin and pin.group(0) in extras["deploy"] and pin.group(0) in (
        ROOT / versions.LOCK_FILE).read_text().splitlines()
    assert not [r for reqs in extras.values() for r in reqs if "unitree" in r]
    assert SDK_INSTALL in (ROOT / "docs" / "deployment.md").read_text()


def test_guard_accepts_matched_pairs() -> None:
    versions.check_mujoco_versions("4.1.0", "4.1.0")
    versions.check_mujoco_versions("4.1.2", "4.1.0")  # patch releases may differ
    versions.check_mujoco_versions("4.0.1", "3.17.0")  # the measured pair of the 4.0 release
    versions.check_installed()  # what is installed here


@pytest.mark.parametrize("mj, mx", [("4.1.0", "3.17.0"), ("4.0.1", "4.1.0"), ("3.17.0", "4.1.0")])
def test_guard_names_both_versions_and_the_fix(mj, mx) -> None:
    with pytest.raises(versions.VersionMismatch) as err:
        versions.check_mujoco_versions(mj, mx)
    msg = str(err.value)
    assert f"mujoco {mj}" in msg and f"mujoco-mjx {mx}" in msg and "\n" not in msg
    pins = versions.pinned_versions()
    assert f"pip install 'mujoco=={pins['mujoco']}' 'mujoco-mjx=={pins['mujoco-mjx']}'" in msg
    with pytest.raises(versions.VersionMismatch, match="mujoco-mjx is not installed"):
        versions.check_mujoco_versions(mj, None)


def test_cli_prints_one_line_on_a_mismatch() -> None:
    """A real ``parkour train`` whose MuJoCo reports another version: one line, exit 2."""
    code = ("import mujoco; mujoco.__version__ = '3.17.0'\n"
            "import sys; from parkour.cli import main\n"
            "sys.exit(main(['train', '--preset', 'cpu', '--total-env-steps', '1']))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: mujoco 3.17.0 and mujoco-mjx ")
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_importing_the_simulation_prints_nothing_about_warp() -> None:
    code = "import parkour.physics.mjx, parkour.task.env; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr
    assert out.stdout == "ok\n" and "warp" not in out.stderr.lower()
