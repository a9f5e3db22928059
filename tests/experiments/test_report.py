"""`jlmpc report`: the self-contained HTML page and its Markdown twin from a results folder;
the page opened in a real headless Chromium, where installed (`chromium` marker)."""

import base64
import json
import re
import shutil
import subprocess

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from experiments._compare import Equal, row  # noqa: E402
from experiments.report import render_html, render_markdown, write_report  # noqa: E402


def _fake_run(folder, name, rows, figures):
    folder.mkdir(parents=True)
    for f in figures:
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        fig.savefig(folder / f)
        plt.close(fig)
    (folder / "results.json").write_text(json.dumps({
        "experiment": name, "wall_time_s": 1.5, "comparison": rows,
        "verdicts": {"match": 1, "within tolerance": 0, "differs": 1, "informational": 0},
        "machine": {"cpu_model": "test cpu", "python": "3.11"}}))


@pytest.fixture
def results(tmp_path):
    _fake_run(tmp_path / "exp-a", "exp-a",
              [row("steps", 16, 16, Equal()), row("cost", 1.0, 2.0, Equal(), "because")],
              ["fig_a1.png", "fig_a2.png"])
    _fake_run(tmp_path / "exp-b", "exp-b", [row("x", None, 3.0)], ["fig_b.png"])
    return tmp_path


def test_html_embeds_every_figure_and_every_row(results):
    page = render_html(results)
    images = re.findall(r"src='data:image/png;base64,([^']+)'", page)
    assert len(images) == 3
    for data in images:
        assert base64.b64decode(data).startswith(b"\x89PNG")
    for text in ("exp-a", "exp-b", "steps", "because", "differs", "match", "test cpu"):
        assert text in page
    assert "<td>-</td>" in page  # the missing value


def test_markdown_twin_links_figures_relative_to_the_folder(results):
    md = render_markdown(results)
    assert "(exp-a/fig_a1.png)" in md and "(exp-b/fig_b.png)" in md
    assert "| steps | 16 | 16 | match |" in md
    assert "| x | - | 3 | - |" in md


def test_write_report_writes_both_files_readable(results):
    html, md = write_report(results)
    assert html.stat().st_mode & 0o777 == 0o644 and md.stat().st_mode & 0o777 == 0o644
    assert html.read_text().startswith("<!doctype html>")


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.chromium
@pytest.mark.skipif(_chromium() is None, reason="Chromium not installed (.ci/run installs it "
                                                 "with apt where it can)")
def test_every_figure_loads_in_headless_chromium(results):
    html, _ = write_report(results)

    def loaded(path):
        dom = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                              "--dump-dom", "--virtual-time-budget=10000", path.as_uri()],
                             capture_output=True, text=True, timeout=120).stdout
        m = re.search(r'data-figures="(\d+)/(\d+)"', dom)
        assert m, dom[:500]
        return int(m.group(1)), int(m.group(2))

    assert loaded(html) == (3, 3)
    # the check can fail: a corrupt figure is counted as not loaded
    (results / "exp-b" / "fig_b.png").write_bytes(b"not a png")
    html, _ = write_report(results)
    assert loaded(html) == (2, 3)
