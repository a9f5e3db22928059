"""`save_figure`'s figures.json: entries merged with those already there (a resumed run keeps
the figures of the stages it skipped), a figure saved again replaced in place; atomic, 0644."""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from experiments._output import save_figure  # noqa: E402


def _fig(title):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 2])
    ax.set(xlabel="x", ylabel="y", title=title)
    return fig


def test_figures_json_merges_and_replaces_in_place(tmp_path):
    (tmp_path / "figures.json").write_text(json.dumps({"figures": [
        {"file": "kept.png", "title": "kept", "axes": []},
        {"file": "b.png", "title": "stale", "axes": []}]}))
    save_figure(_fig("first"), tmp_path, "a")
    save_figure(_fig("second"), tmp_path, "b")
    index = tmp_path / "figures.json"
    entries = json.loads(index.read_text())["figures"]
    assert [e["file"] for e in entries] == ["kept.png", "b.png", "a.png"]
    assert entries[0]["title"] == "kept" and entries[1]["title"] == "second"
    assert entries[1]["axes"][0]["xlabel"] == "x"
    assert index.stat().st_mode & 0o777 == 0o644
    assert not list(tmp_path.glob("*.tmp"))
