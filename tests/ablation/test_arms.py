"""``parkour compare``: arms of runs at an equal budget, on hand-written runs with
hand-computed numbers; the command writes only its files."""

import json

import pytest

from parkour.ablation.arms import beta_at_minute, compare_arms, compare_markdown, parse_arm
from parkour.cli.compare import FIGURES, JSON_FILE, TABLE_FILE, compare_main


def write_run(root, name, betas, step=100, dt_s=60.0, trained=None, success=None):
    """A run dir: row i at env_steps (i + 1) step, time_s (i + 1) dt_s; with ``success``, a
    full-DR height sweep of those rates whose policy was trained to ``trained`` env steps."""
    d = root / name
    d.mkdir(parents=True)
    rows = [{"iteration": i + 1, "env_steps": (i + 1) * step, "time_s": (i + 1) * dt_s,
             "curriculum/beta": b} for i, b in enumerate(betas)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if success is not None:
        (d / "eval").mkdir()
        sweep = {"protocol": {"env_steps_trained": trained},
                 "rows": [{"orientation": o, "height_m": 0.1 * (i + 1), "success_rate": s,
                           "successes": round(10 * s), "trials": 10}
                          for i, s in enumerate(success) for o in ("all", "0")]}
        (d / "eval" / "height_sweep.json").write_text(json.dumps(sweep))
    return d


def test_equal_budget_finals_reach_and_contrast(tmp_path):
    a = [write_run(tmp_path, "a0", [0.1, 0.2, 0.3, 0.4], trained=400, success=[0.5, 0.3]),
         write_run(tmp_path, "a1", [0.2, 0.3, 0.4, 0.5], trained=400, success=[0.7, 0.5])]
    b = [write_run(tmp_path, "b0", [0.3, 0.4, 0.5, 0.6]),
         # a fifth row past the common budget (400): not read, neither its beta nor its sweep
         write_run(tmp_path, "b1", [0.5, 0.6, 0.7, 0.8, 0.9], trained=500, success=[1.0, 1.0])]
    res = compare_arms({"A": a, "B": b}, thresholds=(0.25, 0.85), minutes=(2.5, 4.5),
                       last_rows=2)
    assert res["budget_env_steps"] == 400
    arm_a, arm_b = res["arms"]["A"], res["arms"]["B"]
    # finals: A (0.3 + 0.4) / 2, (0.4 + 0.5) / 2; B (0.5 + 0.6) / 2, (0.7 + 0.8) / 2
    assert [r["final_beta"] for r in arm_a["runs"].values()] == pytest.approx([0.35, 0.45])
    assert [r["final_beta"] for r in arm_b["runs"].values()] == pytest.approx([0.55, 0.75])
    assert arm_a["final_beta"]["mean"] == pytest.approx(0.40)
    # first row at beta >= 0.25: a0 at 0.3 (300), a1 at 0.3 (200); 0.85 only past the budget
    assert [r["reach_steps"]["0.25"] for r in arm_a["runs"].values()] == [300.0, 200.0]
    assert arm_b["runs"][str(b[1])]["reach_steps"]["0.85"] is None
    # minute 2.5 = 150 s, halfway between rows 2 and 3; 4.5 min is past a0's last row (240 s)
    assert arm_a["runs"][str(a[0])]["beta_at_minutes"]["2.5"] == pytest.approx(0.25)
    assert arm_a["runs"][str(a[0])]["beta_at_minutes"]["4.5"] is None
    # success: means over the 'all' rows, 0.4 and 0.6; b1's sweep is of a 500-step policy
    assert [r["mean_success"] for r in arm_a["runs"].values()] == pytest.approx([0.4, 0.6])
    assert arm_b["runs"][str(b[1])]["mean_success"] is None
    # B - A: 0.65 - 0.40, relative 0.65 / 0.40 - 1; Welch se^2 = 0.005 / 2 + 0.02 / 2
    c = arm_b["vs_reference"]["final_beta"]
    assert c["diff"] == pytest.approx(0.25)
    assert c["relative"] == pytest.approx(0.625)
    assert c["dof"] == pytest.approx(0.0125 ** 2 / (0.0025 ** 2 + 0.01 ** 2))
    assert c["low"] < 0 < c["high"] and c["verdict"] == "undecided"
    assert arm_b["vs_reference"]["mean_success"] is None  # one B run has a sweep at the budget
    md = compare_markdown(res)
    assert "| A | 2 | 0.400 ± 0.050 | 0.50 ± 0.10 | 250 | n/a | 0.300 | n/a | reference |" in md
    assert "| B | 2 | 0.650 ± 0.100 | n/a |" in md


def test_verdict_better_and_worse(tmp_path):
    low = [write_run(tmp_path, f"l{i}", [0.1, 0.1 + 0.01 * i]) for i in range(3)]
    high = [write_run(tmp_path, f"h{i}", [0.5, 0.5 + 0.01 * i]) for i in range(3)]
    res = compare_arms({"low": low, "high": high}, last_rows=1)
    assert res["arms"]["high"]["vs_reference"]["final_beta"]["verdict"] == "better"
    res = compare_arms({"high": high, "low": low}, last_rows=1)
    assert res["arms"]["low"]["vs_reference"]["final_beta"]["verdict"] == "worse"
    assert res["arms"]["low"]["vs_reference"]["final_beta"]["diff"] == pytest.approx(-0.4)


def test_max_env_steps_cuts_further(tmp_path):
    r = write_run(tmp_path, "r", [0.1, 0.2, 0.3, 0.4])
    res = compare_arms({"r": [r]}, last_rows=1, max_env_steps=250)
    assert res["budget_env_steps"] == 250
    assert res["arms"]["r"]["final_beta"]["mean"] == pytest.approx(0.2)


def test_beta_at_minute_interpolates():
    rows = [{"env_steps": 1, "time_s": 60.0, "curriculum/beta": 0.0},
            {"env_steps": 2, "time_s": 180.0, "curriculum/beta": 0.6}]
    assert beta_at_minute(rows, 2.0) == pytest.approx(0.3)
    assert beta_at_minute(rows, 3.5) is None


def test_parse_arm(tmp_path):
    for n in ("s1", "s0", "x"):
        write_run(tmp_path, f"run-{n}", [0.1])
    label, dirs = parse_arm(f" lever = {tmp_path}/run-s*,{tmp_path}/run-x")
    assert label == "lever"
    assert [d.name for d in dirs] == ["run-s0", "run-s1", "run-x"]
    for spec, msg in ((f"{tmp_path}/run-x", "LABEL="), ("a=", "LABEL="),
                      (f"a={tmp_path}/nope*", "matches no directory"),
                      (f"a={tmp_path}", "not a run directory"),
                      (f"a={tmp_path}/run-x,{tmp_path}/run-x", "twice")):
        with pytest.raises(ValueError, match=msg):
            parse_arm(spec)


def test_command_writes_only_its_files(tmp_path, capsys):
    a = write_run(tmp_path / "runs", "a", [0.1, 0.2], trained=200, success=[0.5])
    b = write_run(tmp_path / "runs", "b", [0.2, 0.3])
    out = tmp_path / "cmp"
    assert compare_main([f"A={a}", f"B={b}", "--out", str(out), "--minutes", "1"]) == 0
    first = (out / JSON_FILE).read_text()
    # the arms after a variadic flag, and an --out with '=' in it: the same comparison
    assert compare_main(["--out", str(out), "--minutes", "1", f"A={a}", f"B={b}"]) == 0
    assert (out / JSON_FILE).read_text() == first
    odd = tmp_path / "x=y"
    assert compare_main(["--minutes", "1", "--out", str(odd), f"A={a}", f"B={b}"]) == 0
    assert (odd / JSON_FILE).read_text() == first
    assert sorted(p.name for p in out.iterdir()) == sorted([TABLE_FILE, JSON_FILE,
                                                            *FIGURES.values()])
    assert json.loads((out / JSON_FILE).read_text())["arms"]["B"]["final_beta"]["mean"] == \
        pytest.approx(0.25)
    assert compare_main([f"A={tmp_path}/missing", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: arm 'A': {tmp_path}/missing is not a run directory (no "
                   "metrics.jsonl)"]
