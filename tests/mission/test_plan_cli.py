"""``mission plan`` end to end: real files, the README command, one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from mission.cli import main

ROOT = Path(__file__).resolve().parents[2]
PLAN_KEYS = {
    "scenario",
    "algorithm",
    "seed",
    "iterations",
    "evaluations",
    "wall_time_s",
    "convergence",
    "uavs",
    "scenario_ref",
}
UAV_KEYS = {
    "id",
    "waypoints",
    "trajectory",
    "length",
    "cost",
    "cost_terms",
    "feasible",
    "margins",
    "departure_s",
}


def run_cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "mission", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def check_plan_file(path: Path, uavs: int) -> dict:
    data = json.loads(path.read_text())
    assert set(data) >= PLAN_KEYS
    assert data["algorithm"] == "hho-pd" and data["seed"] == 1
    assert len(data["convergence"]) == data["iterations"]
    assert data["scenario"]["name"] == "Paper static case I"
    assert data["scenario"]["uavs"]["count"] == uavs
    assert [u["id"] for u in data["uavs"]] == list(range(1, uavs + 1))
    for u in data["uavs"]:
        assert set(u) >= UAV_KEYS
        traj = np.array(u["trajectory"])
        assert traj.shape[1] == 3
        assert np.linalg.norm(np.diff(traj, axis=0), axis=1).max() <= 1.0 + 1e-12
        wps = np.array(u["waypoints"])
        assert np.allclose(traj[0], wps[0]) and np.allclose(traj[-1], wps[-1])
        assert set(u["cost_terms"]) == {"length", "height", "threat"}
        assert set(u["margins"]) == {
            "terrain",
            "threat",
            "separation",
            "length",
            "climb_deg",
            "space",
        }
        assert u["feasible"] is True
    return data


def check_png(path: Path) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 900
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_readme_command_writes_plan_and_figure(tmp_path: Path):
    args = [
        "plan",
        "--scenario",
        "paper:static-1",
        "--algorithm",
        "hho-pd",
        "--seed",
        "1",
        "--out",
        "out/plan.json",
        "--plot",
        "out/plan.png",
    ]
    done = run_cli(args, tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no progress bar when stderr is not a terminal
    assert "feasible" in done.stdout and "out/plan.json" in done.stdout
    data = check_plan_file(tmp_path / "out" / "plan.json", uavs=1)
    assert data["iterations"] == 200
    check_png(tmp_path / "out" / "plan.png")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["plan.json", "plan.png"]


def test_several_uavs_in_process(tmp_path: Path, capsys):
    out = tmp_path / "p.json"
    code = main(
        [
            "plan",
            "--scenario",
            "paper:static-1",
            "--uavs",
            "2",
            "--iterations",
            "40",
            "--population",
            "20",
            "--out",
            str(out),
            "--plot",
            str(tmp_path / "p.png"),
            "--quiet",
        ]
    )
    assert code == 0
    data = check_plan_file(out, uavs=2)
    assert data["iterations"] == 40 and data["min_separation"] > 2.0
    check_png(tmp_path / "p.png")
    assert "2 UAVs" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algorithm", "gwo"], "--algorithm: must be one of hho-pd, hho, pso, ssa"),
        (["--seed", "x"], "--seed: expected an integer, got 'x'"),
        (["--seed", "-3"], "--seed: must be at least 0"),
        (["--uavs", "0"], "--uavs: must be at least 1"),
        (["--iterations", "0"], "--iterations: must be at least 1"),
        (["--population", "1"], "--population: must be at least 2"),
        (["--encoding", "spline"], "--encoding: must be one of axis, free, sorted"),
        (["--stagger", "-1"], "--stagger: must be a non-negative number"),
        (["--scenario", "nope.toml"], "nope.toml: no such scenario file"),
        (["--scenario", "paper:static-9"], "unknown built-in scenario 'paper:static-9'"),
        (["--out", "plan.txt"], "--out: expected a .json file name"),
        (["--plot", "plan.jpg"], "--plot: expected a .png file name"),
    ],
)
def test_bad_arguments_give_one_line_and_touch_nothing(tmp_path: Path, capsys, args, message):
    out = tmp_path / "plan.json"
    out.write_text("previous plan")
    base = {"--scenario": "paper:static-1", "--out": str(out), "--iterations": "2"}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        base[flag] = value
    argv = ["plan", "--quiet"] + [x for kv in base.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mission: error: ") and message in err
    assert err.count("\n") == 1
    assert out.read_text() == "previous plan"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


def test_bad_argument_in_a_real_process_has_no_traceback(tmp_path: Path):
    done = run_cli(
        [
            "plan",
            "--scenario",
            "paper:static-1",
            "--uavs",
            "many",
            "--out",
            str(tmp_path / "p.json"),
        ],
        tmp_path,
    )
    assert done.returncode == 2
    assert done.stderr == "mission: error: --uavs: expected an integer, got 'many'\n"
    assert not (tmp_path / "p.json").exists()


def test_out_that_is_a_directory_is_refused(tmp_path: Path, capsys):
    target = tmp_path / "taken.json"
    target.mkdir()
    assert main(["plan", "--scenario", "paper:static-1", "--out", str(target), "--quiet"]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_sigterm_stops_planning_and_writes_nothing(tmp_path: Path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    args = [
        "plan",
        "--scenario",
        "paper:static-1",
        "--uavs",
        "6",
        "--iterations",
        "2000",
        "--out",
        "p.json",
        "--plot",
        "p.png",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", *args],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(2.0)  # imports done, planning under way (a six-UAV plan of 2000 iterations)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "mission: terminated" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
