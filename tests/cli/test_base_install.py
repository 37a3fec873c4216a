"""The base install (numpy + tyro, no extra): ``parkour --help`` lists the commands, and a
command whose extra is missing answers with one line naming the extra and the pip command."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from parkour.common import versions

ROOT = Path(__file__).resolve().parents[2]

TRAINING_STACK = ("jax", "jaxlib", "flax", "optax", "orbax", "mujoco", "mujoco_mjx",
                  "tensorboardX", "matplotlib", "rich", "jax2onnx", "warp")
"""What the base install lacks (the train, export and warp extras)."""


def absent(*modules: str) -> str:
    """Python code that makes ``modules`` (and their submodules) absent from a fresh
    interpreter as an uninstalled package is: importing one raises ModuleNotFoundError naming
    it (tests/deploy runs the robot's runtime this way without JAX / MuJoCo or the SDK)."""
    return ("import sys\n"
            f"ABSENT = {modules!r}\n"
            "class Absent:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ABSENT:\n"
            "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
            "sys.meta_path.insert(0, Absent())\n")


def _base_only(*argv: str, missing: tuple[str, ...] = TRAINING_STACK
               ) -> subprocess.CompletedProcess[str]:
    code = absent(*missing) + "from parkour.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def test_help_runs_without_the_training_stack() -> None:
    out = _base_only("--help")
    assert out.returncode == 0, out.stderr
    assert "train" in out.stdout and "deploy" in out.stdout and out.stderr == ""


@pytest.mark.parametrize("argv", [("train", "--preset", "cpu"),
                                  ("eval", "policies/climb-dr_rp")])
def test_a_training_command_names_the_missing_extra_in_one_line(argv) -> None:
    out = _base_only(*argv)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert lines[0].startswith(f"error: parkour {argv[0]} needs jax, which is not installed")
    assert "pip install 'curriculum-parkour[train]'" in lines[0]
    assert out.stdout == ""


def test_deploy_without_its_extra_names_it_in_one_line() -> None:
    """``parkour deploy`` answers its own ImportErrors (the SDK's line); a package of the
    ``deploy`` extra that is missing still gets the extra and the pip command."""
    out = _base_only("deploy", "policies/climb-dr_rp", "--sim", "--box", "0", "0", "0.8", "1.4",
                     "0.1", "0", missing=(*TRAINING_STACK, "onnx", "onnxruntime"))
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'curriculum-parkour[deploy]'" in lines[0], lines


def test_the_extras_named_are_extras_of_pyproject() -> None:
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert set(versions.EXTRA_OF_MODULE.values()) | set(versions.COMMAND_EXTRA.values()) <= set(
        extras)
    err = ModuleNotFoundError("No module named 'onnxruntime'", name="onnxruntime")
    assert "'deploy' extra" in str(versions.missing_extra("deploy", err))
    assert "'export' extra" in str(versions.missing_extra("export", err))


def test_a_missing_module_of_no_extra_is_not_hidden() -> None:
    """Only the packages of an extra get the one line; any other missing module is a bug and
    keeps its traceback."""
    err = ModuleNotFoundError("No module named 'parkour.nope'", name="parkour.nope")
    assert versions.missing_extra("train", err) is None
    assert versions.missing_extra("train", ModuleNotFoundError("no name")) is None
