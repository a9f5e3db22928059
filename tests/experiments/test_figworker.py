"""`experiments._figworker`: figures drawn by the child process equal those drawn here (same
PNG bytes, same figures.json), in submission order also when jobs are drawn in parallel; a
child that cannot start or fails leaves the drawing to this process (a plotting error is
raised here)."""

import json
import subprocess

import numpy as np
import pytest

from experiments import _figworker
from experiments._figworker import FigureWorker

RUNS = [{"x0": [-15.0, 1.0], "iteration_cost": [800.0, 600.0, 596.7],
         "optimal_cost": 596.6, "relative_gap": [0.34, 5e-3, 1e-4]}]
TRAJ = [np.array([[-3.0, 1.0], [-2.0, 0.5], [0.0, 0.0]])] * 3
X_OPT = np.array([[-3.0, 1.0], [-1.0, 0.2], [0.0, 0.0]])


def _draw(worker, out):
    worker.submit("experiments._clqr_figures:fig4_5", str(out), 0, [-3.0, 1.0], TRAJ, X_OPT)
    worker.submit("experiments._clqr_figures:fig4_6", str(out), RUNS, 1e-10)
    worker.close()


def test_the_child_draws_what_this_process_draws(tmp_path, monkeypatch, capfd):
    child = FigureWorker()
    _draw(child, tmp_path / "child")
    assert child.proc.returncode == 0 and "drawing here" not in capfd.readouterr().err
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: (_ for _ in ()).throw(OSError()))
    w = FigureWorker()
    assert w.proc is None
    _draw(w, tmp_path / "here")
    names = ["fig4_5_trajectories_run0.png", "fig4_6_iteration_cost.png"]
    for d in ("child", "here"):
        index = json.loads((tmp_path / d / "figures.json").read_text())["figures"]
        assert [e["file"] for e in index] == names
    assert (json.loads((tmp_path / "child" / "figures.json").read_text())
            == json.loads((tmp_path / "here" / "figures.json").read_text()))
    for name in names:
        assert (tmp_path / "child" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()


def test_a_failing_job_is_raised_here(tmp_path):
    w = FigureWorker()
    w.submit("experiments._clqr_figures:fig4_6", str(tmp_path), [{"x0": 1}], 1e-10)
    with pytest.raises(KeyError):
        w.close()


def test_only_functions_of_experiments_are_called():
    with pytest.raises(ValueError, match="not of experiments"):
        _figworker._call({"fn": "os:system", "args": ["true"]})


def _dubins_data(points: int = 4):
    t = np.linspace(0.0, 1.0, points)[:, None]
    x_first = np.column_stack([54.0 * t, 40.0 * np.sin(np.pi * t), 2.0 * t])
    x_last = np.column_stack([54.0 * t, 6.0 * np.sin(np.pi * t), 2.0 * t])
    return x_first, x_last, np.column_stack([0.5 * np.cos(7 * t[1:]), np.sin(5 * t[1:])])


def test_parallel_jobs_draw_and_record_what_one_at_a_time_draws(tmp_path, monkeypatch):
    """Four jobs drawn two at a time (a slow figure first, so a later job ends before it)
    give the PNG bytes and the figures.json of drawing them one after the other here."""
    from experiments._dubins_figures import figures, jobs
    from experiments.ch4_dubins import THESIS

    x_first = _dubins_data(80_000)[0]                  # only fig4_7 draws it
    _, x_last, u_last = _dubins_data(6)
    names = ["fig4_7_trajectories.png", "fig4_8_inputs.png", "fig4_9_speed.png",
             "table4_1_iteration_cost.png"]
    for where, n in (("parallel", "2"), ("serial", "1")):
        monkeypatch.setenv("JLMPC_FIGURE_JOBS", n)
        w = FigureWorker()
        for job in jobs(str(tmp_path / where), THESIS, x_first, x_last, u_last,
                        [39.0, 17.0, 16.0]):
            w.submit(*job)
        w.close()
        assert w.proc.returncode == 0
    figures(str(tmp_path / "here"), THESIS, x_first, x_last, u_last, [39.0, 17.0, 16.0])
    here = json.loads((tmp_path / "here" / "figures.json").read_text())
    assert [e["file"] for e in here["figures"]] == names
    for where in ("parallel", "serial"):
        assert json.loads((tmp_path / where / "figures.json").read_text()) == here
        for name in names:
            assert (tmp_path / where / name).read_bytes() == (tmp_path / "here" / name).read_bytes()


def test_the_number_of_parallel_jobs():
    assert _figworker.max_jobs({}, cpus=2) == 2
    assert _figworker.max_jobs({}, cpus=0) == 1
    assert _figworker.max_jobs({"JLMPC_FIGURE_JOBS": "3"}, cpus=2) == 3
    for bad in ("0", "two", "-1"):
        with pytest.raises(ValueError, match="JLMPC_FIGURE_JOBS: expected an int >= 1"):
            _figworker.max_jobs({"JLMPC_FIGURE_JOBS": bad}, cpus=2)


def test_a_bad_number_of_jobs_is_an_error_before_any_drawing(monkeypatch):
    monkeypatch.setenv("JLMPC_FIGURE_JOBS", "many")
    with pytest.raises(ValueError, match="JLMPC_FIGURE_JOBS: expected an int >= 1, got 'many'"):
        FigureWorker()


def test_the_dubins_figures_draw_from_plain_data(tmp_path):
    from experiments.ch4_dubins import THESIS
    from tests.helpers import figures_problems

    x_first = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [27.0, 40.0, 2.0], [54.0, 0.0, 0.0]])
    x_last = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [30.0, 6.0, 2.0], [54.0, 0.0, 0.0]])
    u_last = np.array([[0.5, 1.0], [0.2, 1.0], [-0.3, -1.0]])
    w = FigureWorker()
    w.submit("experiments._dubins_figures:figures", str(tmp_path), THESIS, x_first, x_last,
             u_last, [39.0, 17.0, 16.0])
    w.close()
    index = json.loads((tmp_path / "figures.json").read_text())["figures"]
    assert [e["file"] for e in index] == ["fig4_7_trajectories.png", "fig4_8_inputs.png",
                                          "fig4_9_speed.png", "table4_1_iteration_cost.png"]
    assert figures_problems(tmp_path) == []


def test_ch5_obstacle_figures_in_the_child(tmp_path, capfd):
    """ch5-obstacle's Figures 5.5-5.8 drawn by the worker from the plain data the command
    submits (`experiments.ch5_obstacle.FIGURE_KEYS` and the first run's trajectories), with
    the labels and ticks the figure checks ask for."""
    from experiments.ch5_obstacle import FIGURE_KEYS, THESIS
    from tests.helpers import figures_problems

    x = np.column_stack([np.linspace(0, 54, 17), np.zeros(17), np.ones(17)])
    runs = [{"P": P, "i": i, "steps": [39, 20, 16], "median_step_ms": [12.0, 10.0]}
            for P, i in ((8, 1), (40, 3))]
    assert set(runs[0]) == set(FIGURE_KEYS)
    runs[0].update(iterations_x=[x, x], x_final=x, u_final=np.zeros((16, 2)))
    w = FigureWorker()
    w.submit("experiments._ch5_figures:obstacle", str(tmp_path), THESIS, runs, x)
    w.close()
    assert w.proc.returncode == 0 and "drawing here" not in capfd.readouterr().err
    index = json.loads((tmp_path / "figures.json").read_text())["figures"]
    assert [e["file"] for e in index] == ["fig5_5_iteration_steps.png",
                                          "fig5_6_time_per_step.png",
                                          "fig5_7_trajectories.png",
                                          "fig5_8_acceleration_speed.png"]
    assert figures_problems(tmp_path) == []
