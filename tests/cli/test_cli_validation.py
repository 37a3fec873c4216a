"""Every command refuses a bad flag value before any work: exit code 2, one ``error:`` line that
names the flag, no traceback, nothing written anywhere (the working directory, the runs dir and
the run read stay as they were). ``parkour train``'s config table is in test_run_safety.py; this
one covers the other commands, ablate's options and the per-run overrides it forwards, and
train's multi-process flags."""

from pathlib import Path

import pytest

from tests.cli.test_run_safety import _cli, box_run  # noqa: F401  (box_run: a real run dir fixture)

POLICY = Path(__file__).resolve().parents[2] / "policies" / "climb-dr_rp"  # the shipped policy

# (command, flags, the flag the error line must name); RUN / POLICY are filled in below
CASES = [
    ("ablate", ["--eval-trials", "0"], "--eval-trials"),
    ("ablate", ["--eval-heights", "0"], "--eval-heights"),
    ("ablate", ["--eval-batch-size", "-5"], "--eval-batch-size"),
    ("ablate", ["--seeds", "0"], "--seeds"),
    ("ablate", ["--jobs", "0"], "--jobs"),
    ("ablate", ["--first-seed", "-1"], "--first-seed"),
    ("ablate", ["--eval-seed", "-1"], "--eval-seed"),
    ("ablate", ["--last-rows", "0"], "--last-rows"),
    ("ablate", ["--thresholds", "nan"], "--thresholds"),
    ("ablate", ["--thresholds", "1.5"], "--thresholds"),
    ("ablate", ["--thresholds", "0"], "--thresholds"),
    ("ablate", ["--variants", "none", "none"], "--variants"),
    ("ablate", ["--variants", "everything"], "variant"),
    ("ablate", ["--run-name", "mine"], "--run-name"),
    ("ablate", ["--ppo.seed", "3"], "--ppo.seed"),
    ("ablate", ["--env.curriculum.variant", "dr"], "--env.curriculum.variant"),
    ("ablate", ["--ppo.learning-rate", "nan"], "learning_rate"),  # forwarded to every run
    ("ablate", ["--num-envs", "0"], "num_envs"),
    ("ablate", ["--episode-length-s", "inf"], "episode_length_s"),
    ("eval", ["RUN", "--velocities", "nan"], "--velocities"),
    ("eval", ["RUN", "--velocities", "-0.5"], "--velocities"),
    ("eval", ["RUN", "--trials", "0"], "--trials"),
    ("eval", ["RUN", "--heights", "0"], "--heights"),
    ("eval", ["RUN", "--batch-size", "0"], "--batch-size"),
    ("eval", ["RUN", "--seed", "-1"], "--seed"),
    ("eval", ["RUN", "--height-max", "inf"], "--height-max"),
    ("eval", ["RUN", "--height-min", "nan"], "--height-min"),
    ("eval", ["RUN", "--height-min", "0.3", "--height-max", "0.1"], "--height-min"),
    ("eval", ["RUN", "--height-v-target", "nan"], "--height-v-target"),
    ("eval", ["RUN", "--velocity-height", "0"], "--velocity-height"),
    ("eval", ["RUN", "--dr-scale", "nan"], "--dr-scale"),
    ("eval", ["RUN", "--dr-scale", "1.5"], "--dr-scale"),
    ("eval", ["RUN", "--episode-length-s", "0"], "--episode-length-s"),
    ("eval", ["RUN", "--sweeps", "sideways"], "--sweeps"),
    ("rewards", ["RUN", "--envs", "0"], "--envs"),
    ("rewards", ["RUN", "--steps", "0"], "--steps"),
    ("rewards", ["RUN", "--dr-scale", "nan"], "--dr-scale"),
    ("rewards", ["RUN", "--level", "-1"], "--level"),
    ("play", ["POLICY", "--seconds", "0"], "--seconds"),
    ("play", ["POLICY", "--box-height", "nan"], "--box-height"),
    ("play", ["POLICY", "--fps", "inf"], "--fps"),
    ("play", ["POLICY", "--width", "0"], "--width"),
    ("play", ["POLICY", "--orientation", "diagonal"], "--orientation"),
    ("play", ["POLICY", "--height", "100000"], "--height"),
    ("play", ["POLICY", "--azimuth", "nan"], "--azimuth"),
    ("play", ["POLICY", "--seed", "-1"], "--seed"),
    ("sim2sim", ["POLICY", "--trials", "0"], "--trials"),
    ("sim2sim", ["POLICY", "--heights", "nan"], "--heights"),
    ("sim2sim", ["POLICY", "--velocities", "inf"], "--velocities"),
    ("sim2sim", ["POLICY", "--dr-scale", "-1"], "--dr-scale"),
    ("sim2sim", ["POLICY", "--episode-s", "0"], "--episode-s"),
    ("export", ["RUN", "--check-batch", "0"], "--check-batch"),
    ("plot", ["RUN", "--window", "0"], "--window"),
    ("train", ["--num-processes", "2"], "--coordinator-address"),
    ("train", ["--coordinator-address", "nohost"], "--coordinator-address"),
    ("train", ["--coordinator-address", "h:70000", "--num-processes", "2"],
     "--coordinator-address"),
    ("train", ["--coordinator-address", "h:1", "--num-processes", "2", "--process-id", "2"],
     "--process-id"),
    ("train", ["--coordinator-address", "h:1", "--num-processes", "0"], "--num-processes"),
    ("train", ["--coordinator-address", "h:1", "--dist-timeout-s", "0"], "--dist-timeout-s"),
    # nobody serves port 9 (discard) on this host: refused, one line after the 1 s wait
    ("train", ["--coordinator-address", "127.0.0.1:9", "--num-processes", "2", "--process-id",
               "1", "--dist-timeout-s", "1"], "--coordinator-address"),
    ("ablate", ["--num-processes", "2"], "--coordinator-address"),
    ("ablate", ["--coordinator-address", "h:1", "--num-processes", "2", "--process-id", "5"],
     "--process-id"),
    ("ablate", ["--coordinator-address", "h:1", "--num-processes", "2", "--jobs", "2"],
     "--jobs"),
]


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root``: (size, mtime_ns) by relative path."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command,flags,named", CASES,
                         ids=[f"{c} {' '.join(f)}" for c, f, _ in CASES])
def test_bad_flag_is_one_line_and_writes_nothing(command, flags, named, box_run, tmp_path,  # noqa: F811
                                                 monkeypatch, capsys) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    runs = tmp_path / "runs"
    argv = [str(box_run) if a == "RUN" else str(POLICY) if a == "POLICY" else a for a in flags]
    if command in ("ablate", "train"):
        argv += ["--runs-dir", str(runs)]
    elif command == "play":
        argv += ["--out", str(runs / "out.gif")]
    elif command != "plot":
        argv += ["--out", str(runs / "out")]
    before = {p: _tree(p) for p in (box_run, POLICY)}
    code, err = _cli([command, *argv], capsys)
    assert code == 2, (code, err)
    assert len(err) == 1 and err[0].startswith("error: ") and named in err[0], err
    assert "Traceback" not in err[0]
    assert list(cwd.iterdir()) == [] and not runs.exists()
    assert {p: _tree(p) for p in before} == before


@pytest.mark.parametrize("flags", [[], ["--workers", "2"]], ids=["one process", "--workers 2"])
def test_bad_heap_trim_period_is_one_line_and_writes_nothing(flags, tmp_path, monkeypatch,
                                                             capsys) -> None:
    """``PARKOUR_HEAP_TRIM_S`` (parkour.common.heap) is checked before any process starts."""
    monkeypatch.setenv("PARKOUR_HEAP_TRIM_S", "-3")
    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "runs"
    code, err = _cli(["train", *flags, "--runs-dir", str(runs)], capsys)
    assert code == 2 and len(err) == 1, (code, err)
    assert err[0].startswith("error: PARKOUR_HEAP_TRIM_S='-3'"), err
    assert list(tmp_path.iterdir()) == []
