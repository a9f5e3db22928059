"""ch9-racing-oval: the racing LMPC of Chapter 9 on the oval (see experiments/ch9_racing.py)."""

from experiments.ch9_racing import add_arguments, run_track

DESCRIPTION = "Ch. 9 racing LMPC on the oval: bicycle + MJX car plants (Figs 9.2-9.6)"
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

__all__ = ["DESCRIPTION", "add_arguments", "run"]


def run(args) -> dict:
    return run_track(args, "oval")
