"""Progress of long runs: tqdm bars and one-line notes on stderr, never on stdout.

Bars are drawn only when stderr is a terminal and `--quiet` is not given; notes (what a long
phase is about to do) are written to stderr unless `--quiet`. The library draws nothing: its
loops take callbacks, and the experiments tick these bars from them.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


def quiet(args) -> bool:
    return bool(getattr(args, "quiet", False))


def enabled(args) -> bool:
    """Whether bars are drawn: not `--quiet`, and stderr is a terminal."""
    return not quiet(args) and sys.stderr.isatty()


def bar(args, total: int | None, desc: str, initial: int = 0, unit: str = "it") -> tqdm:
    """A bar on stderr (a silent one when not `enabled`); `initial`: steps already done (a
    resumed run)."""
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                disable=not enabled(args), leave=False, dynamic_ncols=True)


def note(args, message: str) -> None:
    """One line on stderr (unless `--quiet`), above any bar."""
    if not quiet(args):
        tqdm.write(message, file=sys.stderr)
        sys.stderr.flush()


def log(message: str) -> None:
    """A result line on stdout that does not break a bar on stderr."""
    tqdm.write(message, file=sys.stdout)
    sys.stdout.flush()
