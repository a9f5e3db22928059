"""Every figure an experiment writes has a caption, x and y labels on every axes (a label on
every colour bar), integer ticks on iteration, lap and time-step axes, and its math in
mathtext: checked on `<out>/figures.json`, which `save_figure` writes beside the PNGs
(schema: docs/RESULTS.md; the checks: `tests.helpers.figure_problems`).

One test per figure of the experiments no other end-to-end test runs (the CLI in a
subprocess, cheapest options, one run per experiment shared by all its figures and by both
xdist workers); the experiments the other e2e tests run are checked there, on their own
output folders (`figures_problems`)."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys

import pytest

from tests.helpers import figure_problems, figures_problems

pytestmark = pytest.mark.e2e

# experiment -> (cheapest options, the figures they write, slow)
RUNS = {
    "ch6-parking": (["--n", "19", "--R", "50", "--iterations", "2", "--seeds", "1"],
                    ["fig6_8_policy_value.png", "fig6_9_data_points.png"], False),
    "ch9-racing-oval": (["--laps", "1", "--plants", "bicycle"],
                        ["lap_times.png", "trajectories_bicycle.png",
                         "lateral_accel_bicycle.png", "points_used.png",
                         "computation_time.png"], False),
    "ch9-racing-lshape": (["--laps", "1", "--plants", "mjx"],
                          ["lap_times.png", "trajectories_mjx.png", "lateral_accel_mjx.png",
                           "points_used.png", "computation_time.png"], True),
    "car-demo": (["--quick", "--laps", "1"],
                 ["path_following_oval.png", "path_following_l_shape.png",
                  "bicycle_comparison.png"], True),
}
# written into the parking run's folder before it runs (an earlier run's outputs): a fresh
# run removes them, the figures they list included
SEEDED = [{"file": "from_an_earlier_run.png", "title": "stale", "axes": []},
          {"file": "fig6_9_data_points.png", "title": "stale", "axes": []}]


def _run(name, out):
    """Runs `jlmpc run name` once into `out` (a marker file records that it finished)."""
    done = out / "run.json"
    if not done.exists():
        out.mkdir(parents=True, exist_ok=True)
        if name == "ch6-parking":
            (out / "figures.json").write_text(json.dumps({"figures": SEEDED}))
            (out / "from_an_earlier_run.png").write_bytes(b"stale")
        proc = subprocess.run([sys.executable, "-m", "experiments.cli", "run", name,
                               *RUNS[name][0], "--out", str(out)],
                              capture_output=True, text=True, timeout=600)
        done.write_text(json.dumps({"rc": proc.returncode,
                                    "log": (proc.stdout + proc.stderr)[-3000:]}))
    res = json.loads(done.read_text())
    assert res["rc"] == 0, res["log"]
    return out


@pytest.fixture(scope="session")
def experiment_out(tmp_path_factory):
    """name -> the output folder of its run, shared by the xdist workers of this session
    (their base temporary folders have one parent) under a file lock."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base

    def get(name):
        with open(root / f"figures-{name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            return _run(name, root / f"figures-{name}")
    return get


def _cases():
    for name, (_, files, slow) in RUNS.items():
        marks = [pytest.mark.slow] if slow else []
        for f in files:
            yield pytest.param(name, f, id=f"{name}/{f}", marks=marks)


@pytest.mark.parametrize(("name", "file"), list(_cases()))
def test_figure_is_labelled(experiment_out, name, file):
    out = experiment_out(name)
    assert (out / file).stat().st_size > 0
    entries = {e["file"]: e for e in json.loads((out / "figures.json").read_text())["figures"]}
    assert file in entries, f"{file} not in figures.json"
    assert figure_problems(entries[file]) == []


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if RUNS[n][2] else [])
                                  for n in RUNS])
def test_figures_json_lists_every_figure(experiment_out, name):
    """Every PNG is listed (once), the file is 0644, and the run wrote what RUNS says."""
    out = experiment_out(name)
    assert figures_problems(out) == []
    assert {p.name for p in out.glob("*.png")} == set(RUNS[name][1])


def test_a_fresh_run_replaces_an_earlier_runs_figures(experiment_out):
    """The earlier run's figures.json and the figures it lists are removed at the start of a
    fresh run (`jlmpc run` without --resume); the entries carry the caption and per-axes
    fields the report reads. (Merging with entries already there, the --resume case, is
    tested in tests/experiments/test_output.py.)"""
    out = experiment_out("ch6-parking")
    entries = json.loads((out / "figures.json").read_text())["figures"]
    assert sorted(e["file"] for e in entries) == sorted(RUNS["ch6-parking"][1])
    assert not (out / "from_an_earlier_run.png").exists()
    new = next(e for e in entries if e["file"] == "fig6_9_data_points.png")
    assert new["title"] != "stale" and "Fig. 6.9" in new["title"]
    assert set(new) == {"file", "title", "suptitle", "axes"}
    assert set(new["axes"][0]) == {"title", "xlabel", "ylabel", "colorbar", "xticks", "yticks",
                                   "legend", "has_data"}


def test_the_figure_check_can_fail():
    """figure_problems flags each defect of issue 18 (the test above is not vacuous)."""
    ok = {"title": "Fig. 5.5", "suptitle": "", "axes": [
        {"title": "", "xlabel": "iteration $j$", "ylabel": "$T^j$ (steps to reach $x_F$)",
         "colorbar": False, "xticks": [0.0, 1.0, 2.0], "yticks": [16.0, 20.0],
         "legend": ["P=8, i=1", r"thesis: $\mu g$"], "has_data": True}]}
    assert figure_problems(ok) == []

    def bad(**change):
        entry = json.loads(json.dumps(ok))
        entry["axes"][0].update(change)
        return figure_problems(entry)

    assert any("no x label" in p for p in bad(xlabel=""))
    assert any("no y label" in p for p in bad(ylabel=""))
    assert any("fractional ticks" in p for p in bad(xticks=[0.0, 0.5, 1.0]))
    assert any("fractional ticks" in p for p in bad(xlabel="lap", xticks=[1.5, 2.0]))
    assert bad(xlabel="lap time [s]", xticks=[1.5, 2.0]) == []
    assert any("plain text" in p for p in bad(ylabel="T^j (steps)"))
    assert any("plain text" in p for p in bad(legend=["R~_t (R=20)"]))
    assert any("plain text" in p for p in bad(legend=["mu g"]))
    assert any("plain text" in p for p in bad(ylabel="x0^j"))
    assert any("plain text" in p for p in bad(ylabel="a_y [m/s^2]"))
    assert any("empty axes" in p for p in bad(has_data=False))
    assert any("colour bar" in p for p in bad(colorbar=True, xlabel="", ylabel=""))
    assert any("caption" in p for p in figure_problems({**ok, "title": ""}))
