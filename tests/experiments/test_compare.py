"""The comparison rows' verdicts (`experiments/_compare.py`) and the printed table."""

import pytest

from experiments._compare import (
    AtMost,
    Close,
    Equal,
    Holds,
    InInterval,
    check_rows,
    row,
    tally,
)
from experiments._output import format_comparison


@pytest.mark.parametrize("ours, thesis, check, verdict", [
    (16, 16, Equal(), "match"),
    (17, 16, Equal(), "differs"),
    ([39, 19, 17], [39, 19, 17], Equal(), "match"),
    ([39, 19, 17], [39, 19, 16], Equal(), "differs"),
    ([39, 19], [39, 19, 17], Equal(), "differs"),
    (True, True, Equal(), "match"),
    ("none", "none", Equal(), "match"),
    ([2, 3], "none", Equal(), "differs"),
    (596.6824260001, 596.682426, Equal(), "match"),        # 1e-9 relative: printed precision
    (596.69, 596.682426, Equal(), "differs"),
    (-2.004, -2.00, Close(atol=0.01), "within tolerance"),
    (-2.02, -2.00, Close(atol=0.01), "differs"),
    (1.05, 1.0, Close(rtol=0.1), "within tolerance"),
    ([1.0, 1.2], [1.0, 1.0], Close(rtol=0.1), "differs"),   # element-wise
    (3.6e-10, 1e-10, AtMost(), "differs"),
    (5e-11, 1e-10, AtMost(), "match"),
    (7.4, 20, AtMost(), "match"),
    (0.0223, 0.036, InInterval(0.0133, 0.0371), "within tolerance"),
    (0.0358, 0.101, InInterval(0.0238, 0.0537), "differs"),
    ("x", "words", Holds(True, "checked"), "match"),
    ("x", "words", Holds(False, "checked"), "differs"),
])
def test_verdicts(ours, thesis, check, verdict):
    r = row("q", ours, thesis, check, "why")
    assert r["verdict"] == verdict
    assert r["criterion"] == check.text(thesis)


def test_missing_values_are_none_and_print_as_dash():
    r = row("q", 1.0, None, Equal())
    assert r["thesis"] is None and r["verdict"] is None and r["criterion"] is None
    r = row("q", float("nan"), 2.0, Equal())
    assert r["ours"] is None and r["verdict"] is None
    assert row("q", 1.0, "-")["thesis"] is None
    line = format_comparison([row("q", 1.0)]).splitlines()[-1]
    assert line.split()[:4] == ["q", "1", "-", "-"]


def test_a_differing_row_needs_a_note():
    check_rows([row("q", 1, 1, Equal())])
    with pytest.raises(ValueError, match="without a note"):
        check_rows([row("q", 1, 2, Equal())])
    with pytest.raises(ValueError, match="lacks"):
        check_rows([{"quantity": "q", "ours": 1, "thesis": 1}])


def test_tally_counts_each_verdict():
    rows = [row("a", 1, 1, Equal()), row("b", 1, 2, Equal(), "n"), row("c", 1.05, 1.0,
            Close(rtol=0.1)), row("d", 3)]
    assert tally(rows) == {"match": 1, "within tolerance": 1, "differs": 1,
                           "informational": 1}
