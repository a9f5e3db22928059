"""The compatibility edits of experiments/bench/reference.py on a stand-in clone."""

import pytest

from experiments.bench.reference import (
    EditError,
    environments,
    prepare,
    python3_prints,
    tv_steps,
)


def test_python3_prints_and_tabs():
    src = "def f():\n\tprint \"a\", 1\n\tprint\n\tprint(2)\n        x = 1 # print y\n"
    out = python3_prints(src)
    assert out == ("def f():\n        print(\"a\", 1)\n        print()\n        print(2)\n"
                   "        x = 1 # print y\n")
    compile(out, "f", "exec")


def test_prepare_patches_a_copy_only(tmp_path):
    clone = tmp_path / "LMPC"
    (clone / "LinearLMPC").mkdir(parents=True)
    main = ("import matplotlib\nmatplotlib.use('TkAgg')\ndef main():\n"
            "\tprint(\"Starting LMPC\")\n\tN = 100 # Set a very long horizon to fake\n")
    (clone / "LinearLMPC" / "main.py").write_text(main)
    dst = prepare(clone, tmp_path / "tmp", "clqr")
    text = (dst / "main.py").read_text()
    assert "matplotlib.use('Agg')" in text and "JLMPC_BENCH loop_s" in text
    compile(text, "main.py", "exec")
    assert (clone / "LinearLMPC" / "main.py").read_text() == main      # the clone untouched
    (clone / "LinearLMPC" / "main.py").write_text("print(1)\n")        # another version
    with pytest.raises(EditError, match="TkAgg"):
        prepare(clone, tmp_path / "tmp2", "clqr")


def test_prepare_racing_edits(tmp_path):
    src = tmp_path / "RacingLMPC" / "src"
    (src / "fnc" / "controller").mkdir(parents=True)
    (src / "fnc" / "simulator").mkdir(parents=True)
    (src / "main.py").write_text("import numpy as np\nclass LMPC:\n    def solve(self):\n"
                                 "        pass\ndef main():\n    print(\"===== Start Plotting\")\n")
    (src / "initControllerParameters.py").write_text("Laps       = 40+numSS_it\n")
    (src / "fnc" / "controller" / "PredictiveControllers.py").write_text(
        "Q: np.array = field(default=np.array((n, n)))\nif self.xPred == []:\n")
    (src / "fnc" / "simulator" / "Track.py").write_text(
        "i = int(np.where(np.squeeze(index))[0])\n")
    dst = prepare(tmp_path / "RacingLMPC", tmp_path / "tmp", "racing", racing_laps=2)
    assert "Laps = 2+numSS_it" in (dst / "initControllerParameters.py").read_text()
    main = (dst / "main.py").read_text()
    assert "LMPC.solve = _jt_timed" in main and "JLMPC_BENCH lmpc_step_s" in main
    compile(main, "main.py", "exec")
    assert "[0][0])" in (dst / "fnc" / "simulator" / "Track.py").read_text()


def test_prepare_obstacle_python3_copy(tmp_path):
    src = tmp_path / "LMPC" / "NonlinearLMPC" / "DubinsObstacleAvoidance_SampledSafeSet"
    src.mkdir(parents=True)
    main = ("import datetime\ndef main():\n\tfor t in range(2):\n"
            "\t\tprint \"State trajectory at time \", t\n\tprint\n")
    (src / "main.py").write_text(main)
    (src / "LMPC.py").write_text("class LMPC(object):\n\tdef solve(self):\n"
                                 "\t\tprint \"Open Loop Cost:\", 1\n")
    (src / "readmeFigures").mkdir()
    (src / "readmeFigures" / "a.png").write_bytes(b"png")
    dst = prepare(tmp_path / "LMPC", tmp_path / "tmp", "obstacle")
    assert dst.name == "obstacle" and not (dst / "readmeFigures" / "a.png").exists()
    for f in ("main.py", "LMPC.py"):
        text = (dst / f).read_text()
        assert "\t" not in text and "print \"" not in text
        compile(text, f, "exec")
    assert (src / "main.py").read_text() == main                      # the clone untouched
    with pytest.raises(SystemExit, match="urosolia/LMPC"):
        prepare(tmp_path / "elsewhere", tmp_path / "tmp2", "obstacle")


def test_tv_steps_of_ch5_results():
    def run(P, i, steps, mean_ms, median_ms):
        return {"P": P, "i": i, "steps": steps, "mean_step_ms": mean_ms,
                "median_step_ms": median_ms, "wall_s": 1.0}

    runs = [run(8, 1, [39, 20, 17], [10.0, 10.0], [9.0, 9.0]),
            run(40, 3, [39, 17, 16], [100.0, 50.0], [90.0, 40.0])]
    r = tv_steps(runs)
    assert r["policy"] == [40, 3] and r["steps"] == 33 and r["durations"] == [17, 16]
    assert r["per_step_s"] == pytest.approx((17 * 0.1 + 16 * 0.05) / 33)
    assert r["last_median_step_s"] == pytest.approx(0.04)
    assert r["steps_all"] == 70
    assert r["per_step_all_s"] == pytest.approx((37 * 0.01 + 17 * 0.1 + 16 * 0.05) / 70)
    assert tv_steps(runs[:1])["policy"] == [8, 1]             # no P=40, i=3: the last one


def test_both_sides_get_the_same_bytecode_setting(tmp_path):
    base = {"PYTHONDONTWRITEBYTECODE": "1", "JAX_COMPILATION_CACHE_DIR": "/x", "PATH": "/bin"}
    theirs, ours = environments(base, tmp_path / "jc")
    for env in (theirs, ours):
        assert "PYTHONDONTWRITEBYTECODE" not in env and env["PATH"] == "/bin"
        assert env["MPLBACKEND"] == "Agg" and "OMP_NUM_THREADS" not in env
    assert ours["JLMPC_JAX_CACHE"] == str(tmp_path / "jc")
    assert "JAX_COMPILATION_CACHE_DIR" not in ours and "JLMPC_JAX_CACHE" not in theirs
    theirs, ours = environments(base, tmp_path / "jc", bytecode_cache=False, single_thread=True)
    for env in (theirs, ours):
        assert env["PYTHONDONTWRITEBYTECODE"] == "1" and env["OMP_NUM_THREADS"] == "1"
    assert base["PYTHONDONTWRITEBYTECODE"] == "1"          # the caller's mapping untouched
