"""`experiments._checkpoint`: the round trip is bit for bit (arrays, scalars, the library's
NamedTuples and enums), a resume with other arguments is refused naming the argument, and a
crash while saving, or a leftover temporary file, never corrupts what is loaded."""

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import _checkpoint as ck
from jlmpc.costs import quadratic_cost
from jlmpc.memory import add_iteration, empty_memory
from jlmpc.solvers import Status
from jlmpc.terminals import PolyhedralTerminal


def _same(a, b) -> None:
    """a and b equal bit for bit, with the same types (and dtypes, JAX or NumPy)."""
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, (np.ndarray, jax.Array, np.generic)):
        assert a.dtype == b.dtype and np.shape(a) == np.shape(b)
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
        if isinstance(a, jax.Array):
            assert a.weak_type == b.weak_type
    elif isinstance(a, float):
        assert np.float64(a).tobytes() == np.float64(b).tobytes()
    elif isinstance(a, dict):
        assert list(a) == list(b)
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        assert a == b


def _tree():
    mem = empty_memory(3, 4, 2, 1)
    cost = quadratic_cost(np.eye(2), np.eye(1))
    mem = add_iteration(mem, cost, np.array([[1.0, 2.0], [0.5, 0.1], [0.0, 0.0]]),
                        np.array([[0.3], [-0.1]]))
    odd = np.array([np.nan, -0.0, np.inf, 5e-324, 1 / 3])
    term = PolyhedralTerminal(jnp.eye(2), jnp.ones(2), jnp.zeros((1, 2)), jnp.zeros(1),
                              jnp.array([True, False]), jnp.array([True]))
    return {
        "memory": mem, "terminal": term, "status": Status.MAX_ITER, "odd": odd,
        "f32": odd.astype(np.float32), "ints": np.arange(5, dtype=np.int32),
        "mask": np.array([True, False]), "scalar32": np.float32(0.1), "int64": np.int64(7),
        "weak": jnp.asarray(2.5), "key": jax.random.PRNGKey(3),
        "typed_key": jax.random.key(4),
        "py": [0.1, float("nan"), -0.0, 2**130, "s", None, True],
        "nested": ({3: (1, 2.0)}, [np.zeros((0, 2))]),
        "rng": np.random.default_rng(5).bit_generator.state,
    }


def test_round_trip_is_bit_exact(tmp_path):
    tree = _tree()
    ck.save_stage(tmp_path, "s", tree, done=False)
    got, done = ck.load_stage(tmp_path, "s")
    assert done is False
    typed = got.pop("typed_key")
    want_typed = tree.pop("typed_key")
    assert jax.random.key_data(typed).tobytes() == jax.random.key_data(want_typed).tobytes()
    _same(tree, got)
    # the JSON metadata holds no pickle and every array is in the npz (allow_pickle=False)
    meta = json.loads((tmp_path / "s.json").read_text())
    assert meta["arrays"] == "s.0.npz" and "pickle" not in json.dumps(meta)


def test_untrusted_type_is_refused():
    with pytest.raises(ValueError, match="refusing"):
        ck.decode({"$namedtuple": "os:stat_result", "fields": {}}, {})
    with pytest.raises(TypeError, match="cannot store"):
        ck.encode({"f": lambda: 0})


def _args(out, **kw):
    base = dict(out=Path(out), resume=False, quiet=True, iterations=3, seed=0, workers=None)
    return argparse.Namespace(**{**base, **kw})


def test_resume_with_other_arguments_is_refused(tmp_path):
    ck.Checkpoint.open(_args(tmp_path), "demo").save("loop", [1.0])
    # ignored arguments (output folder, quiet, workers) may differ
    c = ck.Checkpoint.open(_args(tmp_path, resume=True, workers=2, quiet=False), "demo",
                           log=lambda m: None)
    assert c.load("loop") == ([1.0], False)
    with pytest.raises(SystemExit) as e:
        ck.Checkpoint.open(_args(tmp_path, resume=True, iterations=4), "demo")
    msg = str(e.value)
    assert "--iterations 3" in msg and "4" in msg and "\n" not in msg
    with pytest.raises(SystemExit, match="experiment 'demo'"):
        ck.Checkpoint.open(_args(tmp_path, resume=True), "other")


def test_resume_without_checkpoint_starts_afresh_and_says_so(tmp_path):
    said = []
    c = ck.Checkpoint.open(_args(tmp_path / "new", resume=True), "demo", log=said.append)
    assert said and "starting afresh" in said[0]
    assert c.load("loop") is None
    c.save("loop", [2.0])
    # a run without --resume clears the old checkpoint
    c = ck.Checkpoint.open(_args(tmp_path / "new"), "demo")
    assert not (tmp_path / "new" / "checkpoint" / "loop.json").exists()


def test_stage_resumes_from_partial_and_skips_done(tmp_path):
    c = ck.Checkpoint.open(_args(tmp_path), "demo")
    c.save("a", {"partial": 1})
    c.save("b", "result", done=True)
    c = ck.Checkpoint.open(_args(tmp_path, resume=True), "demo", log=lambda m: None)
    seen = []
    assert c.stage("a", lambda start, save: seen.append(start) or "fresh") == "fresh"
    assert seen == [{"partial": 1}]
    assert c.stage("b", lambda start, save: pytest.fail("a done stage ran again")) == "result"
    assert ck.load_stage(c.folder, "a") == ("fresh", True)


@pytest.mark.parametrize("interval, saved", [("0", [0, 1, 2]), ("3600", [])])
def test_partial_saves_are_at_most_one_per_interval(tmp_path, monkeypatch, interval, saved):
    monkeypatch.setenv("JLMPC_CHECKPOINT_INTERVAL", interval)
    c = ck.Checkpoint.open(_args(tmp_path), "demo")
    seqs = []

    def loop(start, save):
        for k in range(3):
            save({"k": k})
            meta = ck.load_meta(c.folder, "a")
            if meta is not None and meta["seq"] not in seqs:
                seqs.append(meta["seq"])
        return "result"

    assert c.stage("a", loop) == "result"
    assert seqs == saved and ck.load_stage(c.folder, "a") == ("result", True)


@pytest.mark.parametrize("value", ["-1", "soon", "nan"])
def test_a_bad_interval_is_a_one_line_error(value):
    with pytest.raises(SystemExit) as e:
        ck.save_interval({"JLMPC_CHECKPOINT_INTERVAL": value})
    assert "JLMPC_CHECKPOINT_INTERVAL" in str(e.value) and "\n" not in str(e.value)


def test_unreadable_stage_is_a_one_line_error(tmp_path):
    c = ck.Checkpoint.open(_args(tmp_path), "demo")
    c.save("a", np.arange(2.0))
    meta = json.loads((c.folder / "a.json").read_text())
    meta["value"] = {"$namedtuple": "jlmpc.memory:Memory", "fields": {"x": 1}}  # old layout
    (c.folder / "a.json").write_text(json.dumps(meta))
    c = ck.Checkpoint.open(_args(tmp_path, resume=True), "demo", log=lambda m: None)
    with pytest.raises(SystemExit) as e:
        c.load("a")
    assert "cannot resume" in str(e.value) and "\n" not in str(e.value)


def test_leftovers_and_a_crash_while_saving_are_ignored(tmp_path, monkeypatch):
    ck.save_stage(tmp_path, "s", {"x": np.arange(3.0)}, done=False)
    # leftovers of a killed save: a temporary file, and an arrays file no metadata names
    (tmp_path / ".s.json.abc.tmp").write_text("{garbage")
    (tmp_path / ".s.1.npz.abc.tmp").write_bytes(b"garbage")
    (tmp_path / "s.1.npz").write_bytes(b"garbage")
    got, _ = ck.load_stage(tmp_path, "s")
    _same(got, {"x": np.arange(3.0)})

    # a crash after the new arrays were written but before their metadata: the old state stays
    def crash(path, payload):
        raise KeyboardInterrupt

    monkeypatch.setattr(ck, "_write_json", crash)
    with pytest.raises(KeyboardInterrupt):
        ck.save_stage(tmp_path, "s", {"x": np.arange(4.0)}, done=False)
    got, _ = ck.load_stage(tmp_path, "s")
    _same(got, {"x": np.arange(3.0)})
    monkeypatch.undo()
    ck.save_stage(tmp_path, "s", {"x": np.arange(5.0)}, done=True)
    got, done = ck.load_stage(tmp_path, "s")
    _same(got, {"x": np.arange(5.0)})
    assert done and sorted(p.name for p in tmp_path.glob("s.*.npz")) == ["s.1.npz"]
