"""ch10-racing-oval: the local data-based policy after the racing LMPC on the oval (see
experiments/ch10_racing.py)."""

from experiments.ch10_racing import add_arguments, run_track

DESCRIPTION = ("Sec. 10.4.2: local data-based policy on the oval, MJX car "
               "(Table 10.3, Figs 10.2-10.5)")
HOST_LOOP = True   # a sequential loop of small JAX calls: run on one CPU (_dispatch.py)

__all__ = ["DESCRIPTION", "add_arguments", "run"]


def run(args) -> dict:
    return run_track(args, "oval")
