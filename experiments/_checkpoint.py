"""Checkpoints of multi-iteration runs under `<out>/checkpoint/` (`--resume`).

A run's loops are named stages; each stage's state (what the library loop hands to its
`checkpoint` callback, or its final result once done) is stored as

    <stage>.json        metadata: the structure, plain scalars, `done`, the arrays file
    <stage>.<seq>.npz   the arrays (no pickle)

and the run's arguments as `args.json` (a resume with other arguments is refused). Every file
is written to a temporary file in the same folder and `os.replace`d, the arrays before the
metadata that names them: a killed run leaves the previous state or the new one, never half
of one; leftover temporary or unnamed files are ignored.

Values are trees of None, bool, int, float, str, lists, tuples, dicts, NumPy and JAX arrays,
NumPy scalars, and the NamedTuples, enums and dataclasses of `jlmpc`, `rollouts` and
`experiments` (found again by name on loading). Arrays come back bit for bit, JAX arrays as
JAX arrays.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import importlib
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = 1
#: arguments that do not change results: a resume may differ in these
IGNORED_ARGUMENTS = ("out", "resume", "quiet", "workers")
_TRUSTED = ("jlmpc", "rollouts", "experiments")
_STAGE = re.compile(r"[A-Za-z0-9_-]+")


# ----------------------------------------------------------------------------- codec

def _type_name(cls) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _find_type(name: str):
    module, _, qualname = name.partition(":")
    if module.split(".")[0] not in _TRUSTED:
        raise ValueError(f"checkpoint: refusing to load type {name!r} (not of {_TRUSTED})")
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _is_namedtuple(v) -> bool:
    return isinstance(v, tuple) and hasattr(type(v), "_fields")


def encode(value) -> tuple[Any, dict[str, np.ndarray]]:
    """(JSON-able structure, arrays by name) of a tree `value` (module docstring)."""
    import jax

    arrays: dict[str, np.ndarray] = {}

    def array(a, **tags):
        key = f"a{len(arrays)}"
        arrays[key] = a
        return {"$array": key, **tags}

    def enc(v):
        if v is None or isinstance(v, (bool, str)):
            return v
        if isinstance(v, enum.Enum):
            return {"$enum": _type_name(type(v)), "value": enc(v.value)}
        if isinstance(v, (int, float)) and not isinstance(v, np.generic):
            return v if isinstance(v, float) else int(v)
        if isinstance(v, np.generic):
            return array(np.asarray(v), scalar=True)
        if isinstance(v, jax.Array):
            if jax.dtypes.issubdtype(v.dtype, jax.dtypes.prng_key):
                return array(np.asarray(jax.random.key_data(v)), jax="key",
                             impl=str(jax.random.key_impl(v)))
            return array(np.asarray(v), jax="array", weak=bool(getattr(v, "weak_type", False)))
        if isinstance(v, np.ndarray):
            if v.dtype.hasobject:
                raise TypeError("checkpoint: cannot store an object array")
            return array(v)
        if _is_namedtuple(v):
            return {"$namedtuple": _type_name(type(v)),
                    "fields": {f: enc(getattr(v, f)) for f in v._fields}}
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {"$dataclass": _type_name(type(v)),
                    "fields": {f.name: enc(getattr(v, f.name))
                               for f in dataclasses.fields(v) if f.init}}
        if isinstance(v, tuple):
            return {"$tuple": [enc(x) for x in v]}
        if isinstance(v, list):
            return [enc(x) for x in v]
        if isinstance(v, dict):
            return {"$dict": [[enc(k), enc(x)] for k, x in v.items()]}
        raise TypeError(f"checkpoint: cannot store a value of type {type(v).__name__}")

    return enc(value), arrays


def decode(meta, arrays: dict[str, np.ndarray]):
    """The inverse of `encode`."""
    import jax
    import jax.numpy as jnp

    def dec(v):
        if isinstance(v, list):
            return [dec(x) for x in v]
        if not isinstance(v, dict):
            return v
        if "$array" in v:
            a = arrays[v["$array"]]
            if v.get("scalar"):
                return a[()]
            if v.get("jax") == "key":
                return jax.random.wrap_key_data(jnp.asarray(a), impl=v["impl"])
            if v.get("jax"):
                return jnp.asarray(a.item()) if v.get("weak") and a.ndim == 0 \
                    else jnp.asarray(a)
            return a
        if "$enum" in v:
            return _find_type(v["$enum"])(dec(v["value"]))
        for tag in ("$namedtuple", "$dataclass"):
            if tag in v:
                cls = _find_type(v[tag])
                return cls(**{k: dec(x) for k, x in v["fields"].items()})
        if "$tuple" in v:
            return tuple(dec(x) for x in v["$tuple"])
        if "$dict" in v:
            return {dec(k): dec(x) for k, x in v["$dict"]}
        raise ValueError(f"checkpoint: unknown entry {sorted(v)}")

    return dec(meta)


# ----------------------------------------------------------------------------- files

def _replace_into(path: Path, write: Callable) -> None:
    """write(file) into a temporary file next to `path`, then os.replace it onto `path`."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _write_json(path: Path, payload) -> None:
    text = json.dumps(payload, allow_nan=True) + "\n"
    _replace_into(path, lambda f: f.write(text.encode()))


def save_stage(folder: Path, stage: str, value, done: bool) -> None:
    """Stores `value` as stage `stage` in `folder` (arrays first, then the metadata naming
    them, each atomically); removes the stage's older arrays files."""
    if not _STAGE.fullmatch(stage):
        raise ValueError(f"checkpoint: stage name {stage!r} must match {_STAGE.pattern}")
    folder.mkdir(parents=True, exist_ok=True)
    meta, arrays = encode(value)
    old = load_meta(folder, stage)
    seq = 0 if old is None else int(old["seq"]) + 1
    name = f"{stage}.{seq}.npz"
    _replace_into(folder / name, lambda f: np.savez(f, **arrays))
    _write_json(folder / f"{stage}.json", {"format": FORMAT, "seq": seq, "arrays": name,
                                           "done": done, "value": meta})
    for p in folder.glob(f"{stage}.*.npz"):
        if p.name != name:
            p.unlink(missing_ok=True)


def load_meta(folder: Path, stage: str):
    path = folder / f"{stage}.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())


def load_stage(folder: Path, stage: str):
    """(value, done) of stage `stage`, or None when the folder has none."""
    meta = load_meta(folder, stage)
    if meta is None:
        return None
    if meta.get("format") != FORMAT:
        raise ValueError(f"checkpoint format {meta.get('format')!r}, this code reads {FORMAT}")
    with np.load(folder / meta["arrays"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return decode(meta["value"], arrays), bool(meta["done"])


def argument_record(args, experiment: str) -> dict:
    """The arguments a checkpoint must agree on (JSON values), and the experiment."""
    vals = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
            if k not in IGNORED_ARGUMENTS}
    return json.loads(json.dumps({"experiment": experiment, "arguments": vals}))


def differing_argument(saved: dict, current: dict) -> str | None:
    """None if the records agree, else a phrase naming the first difference."""
    if saved.get("experiment") != current["experiment"]:
        return f"it belongs to experiment {saved.get('experiment')!r}"
    a, b = saved.get("arguments", {}), current["arguments"]
    for k in sorted(set(a) | set(b)):
        if a.get(k, "<absent>") != b.get(k, "<absent>"):
            flag = "--" + k.replace("_", "-")
            return f"it was written with {flag} {a.get(k, '<absent>')!r}, this run has " \
                   f"{b.get(k, '<absent>')!r}"
    return None


# ----------------------------------------------------------------------------- a run's checkpoint

def save_interval(environ=None) -> float:
    """Seconds between two partial saves of a stage: `$JLMPC_CHECKPOINT_INTERVAL`, default 1
    (a kill loses at most that much work; a save costs milliseconds, more than one iteration
    of the fast loops, e.g. ch4-clqr's 5 ms); 0 saves after every iteration."""
    env = os.environ if environ is None else environ
    raw = env.get("JLMPC_CHECKPOINT_INTERVAL", "1")
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise SystemExit(f"jlmpc: JLMPC_CHECKPOINT_INTERVAL must be a number of seconds >= 0, "
                         f"got {raw!r}")
    return value


class Checkpoint:
    """The checkpoint of one run: `open` it at the start of `run(args)`, then run each loop
    through `stage(name, fn)`."""

    def __init__(self, folder: Path, resume: bool):
        self.folder, self.resume = folder, resume
        self.interval = save_interval()

    @classmethod
    def open(cls, args, experiment: str, log=None) -> Checkpoint:
        """`<args.out>/checkpoint`: with `--resume`, continued (SystemExit with one line when
        it was written with other arguments; a fresh start, said on stderr, when there is
        none); without, cleared and started afresh."""
        log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        folder = Path(args.out) / "checkpoint"
        record = argument_record(args, experiment)
        resume = bool(getattr(args, "resume", False))
        saved = folder / "args.json"
        if resume and saved.exists():
            why = differing_argument(json.loads(saved.read_text()), record)
            if why is not None:
                raise SystemExit(f"jlmpc: {experiment}: cannot resume from {folder}: {why}; "
                                 "run without --resume to start afresh")
            log(f"{experiment}: resuming from {folder}")
            return cls(folder, True)
        if resume:
            log(f"{experiment}: no checkpoint in {folder}; starting afresh")
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        _write_json(saved, record)
        return cls(folder, False)

    def load(self, name: str):
        """(value, done) of stage `name`, or None; SystemExit with one line when it cannot be
        read (e.g. written by another version of the code)."""
        if not self.resume:
            return None
        try:
            return load_stage(self.folder, name)
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
            raise SystemExit(f"jlmpc: cannot resume from {self.folder / name}.json: "
                             f"{type(e).__name__}: {e}; run without --resume to start "
                             "afresh") from e

    def save(self, name: str, value, done: bool = False) -> None:
        save_stage(self.folder, name, value, done)

    def stage(self, name: str, fn: Callable):
        """Runs one loop: fn(start, save) -> result, with `start` the stage's saved state
        (None on a fresh start) and `save(state)` its per-iteration checkpoint, written when
        `interval` seconds have passed since the stage started or last saved
        (`save_interval`); a stage done before is not run again: its stored result is
        returned."""
        got = self.load(name)
        if got is not None and got[1]:
            return got[0]
        last = [time.monotonic()]

        def save(state):
            now = time.monotonic()
            if now - last[0] >= self.interval:
                self.save(name, state)
                last[0] = time.monotonic()

        result = fn(None if got is None else got[0], save)
        self.save(name, result, done=True)
        return result
