"""`jlmpc report [DIR]`: one self-contained HTML page (figures embedded as data URIs) and a
Markdown twin from a results folder: per experiment its comparison table with verdicts, its
figures (captions from `figures.json` where present), the machine and the run time.

DIR is either one experiment's folder (it holds results.json) or a folder of them
(`jlmpc run all` writes DIR/<name>/results.json).
"""

from __future__ import annotations

import base64
import html
import json
import os
import tempfile
from pathlib import Path

VERDICT_COLOURS = {"match": "#1a7f37", "within tolerance": "#9a6700", "differs": "#cf222e"}


def _runs(folder: Path) -> list[tuple[Path, dict]]:
    paths = [folder / "results.json"] if (folder / "results.json").is_file() else \
        sorted(folder.glob("*/results.json"))
    out = []
    for p in paths:
        try:
            out.append((p.parent, json.loads(p.read_text())))
        except ValueError:
            continue  # a half-written file cannot exist (atomic writes); a foreign one can
    return out


def _figures(run_dir: Path) -> list[tuple[Path, str]]:
    """(png path, caption) of a run's figures: figures.json's order and titles, else every
    PNG in the folder."""
    index = run_dir / "figures.json"
    found = []
    if index.is_file():
        try:
            data = json.loads(index.read_text())
        except ValueError:
            data = []
        entries = data.get("figures", []) if isinstance(data, dict) else data
        for e in entries:
            name = e.get("file") if isinstance(e, dict) else e
            if isinstance(name, str) and (run_dir / name).is_file():
                cap = (e.get("title") or e.get("suptitle")) if isinstance(e, dict) else None
                found.append((run_dir / name, cap or name))
    listed = {p.name for p, _ in found}
    found += [(p, p.name) for p in sorted(run_dir.glob("*.png")) if p.name not in listed]
    return found


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        inner = ", ".join(_fmt(x) for x in v[:12])
        return f"[{inner}{', ...' if len(v) > 12 else ''}]"
    if isinstance(v, dict):
        return json.dumps(v)[:120]
    return str(v)


def _machine(res: dict) -> str:
    m = res.get("machine") or {}
    if not m:
        return "not recorded"
    return ", ".join(str(m[k]) for k in ("cpu_model", "cpu_count", "python", "jax", "devices")
                     if k in m)


def _write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def render_html(folder: Path) -> str:
    runs = _runs(folder)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>jlmpc report</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;font-size:13px;margin:0.5em 0}"
             "td,th{border:1px solid #ccc;padding:3px 6px;vertical-align:top}"
             "th{background:#f4f4f4}figure{display:inline-block;margin:0.5em;max-width:100%}"
             "img{max-width:100%;border:1px solid #eee}figcaption{font-size:12px}</style>",
             "</head><body><h1>jlmpc: our numbers beside the thesis'</h1>"]
    parts.append("<table><tr><th>experiment</th><th>wall time [s]</th><th>match</th>"
                 "<th>within tolerance</th><th>differs</th><th>informational</th></tr>")
    for run_dir, res in runs:
        v = res.get("verdicts") or {}
        parts.append(f"<tr><td><a href='#{html.escape(res.get('experiment', run_dir.name))}'>"
                     f"{html.escape(res.get('experiment', run_dir.name))}</a></td>"
                     f"<td>{_fmt(res.get('wall_time_s'))}</td>"
                     + "".join(f"<td>{v.get(k, '-')}</td>" for k in
                               ("match", "within tolerance", "differs", "informational"))
                     + "</tr>")
    parts.append("</table>")
    for run_dir, res in runs:
        name = res.get("experiment", run_dir.name)
        parts.append(f"<h2 id='{html.escape(name)}'>{html.escape(name)}</h2>")
        parts.append(f"<p>wall time {_fmt(res.get('wall_time_s'))} s; machine: "
                     f"{html.escape(_machine(res))}; folder {html.escape(str(run_dir))}</p>")
        rows = res.get("comparison") or []
        if rows:
            parts.append("<table><tr><th>quantity</th><th>ours</th><th>thesis</th>"
                         "<th>verdict</th><th>criterion</th><th>note</th></tr>")
            for r in rows:
                verdict = r.get("verdict")
                colour = VERDICT_COLOURS.get(verdict, "#555")
                parts.append(
                    "<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(k)))}</td>"
                                     for k in ("quantity", "ours", "thesis"))
                    + f"<td style='color:{colour};font-weight:bold'>"
                    f"{html.escape(_fmt(verdict))}</td>"
                    + "".join(f"<td>{html.escape(_fmt(r.get(k)) if r.get(k) else '')}</td>"
                              for k in ("criterion", "note")) + "</tr>")
            parts.append("</table>")
        for png, caption in _figures(run_dir):
            data = base64.b64encode(png.read_bytes()).decode("ascii")
            parts.append(f"<figure><img alt='{html.escape(png.name)}' "
                         f"src='data:image/png;base64,{data}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    # After load, the page records how many figures decoded (`data-figures` on <body>, k/n):
    # what the headless-browser test reads.
    parts.append("<script>window.addEventListener('load',function(){var im=document.images,"
                 "k=0;for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)k++}"
                 "document.body.setAttribute('data-figures',k+'/'+im.length)});</script>")
    parts.append("</body></html>")
    return "\n".join(parts)


def render_markdown(folder: Path) -> str:
    lines = ["# jlmpc: our numbers beside the thesis'", "",
             "| experiment | wall time [s] | match | within tolerance | differs | informational |",
             "|---|---|---|---|---|---|"]
    runs = _runs(folder)
    for run_dir, res in runs:
        v = res.get("verdicts") or {}
        lines.append(f"| {res.get('experiment', run_dir.name)} | {_fmt(res.get('wall_time_s'))} | "
                     + " | ".join(str(v.get(k, "-")) for k in
                                  ("match", "within tolerance", "differs", "informational"))
                     + " |")
    for run_dir, res in runs:
        name = res.get("experiment", run_dir.name)
        lines += ["", f"## {name}", "",
                  f"wall time {_fmt(res.get('wall_time_s'))} s; machine: {_machine(res)}", ""]
        rows = res.get("comparison") or []
        if rows:
            lines += ["| quantity | ours | thesis | verdict | criterion | note |",
                      "|---|---|---|---|---|---|"]
            for r in rows:
                cells = [_fmt(r.get(k)) for k in ("quantity", "ours", "thesis", "verdict")]
                cells += [str(r.get(k) or "") for k in ("criterion", "note")]
                lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        for png, caption in _figures(run_dir):
            rel = os.path.relpath(png, folder)
            lines += ["", f"![{caption}]({rel})"]
    return "\n".join(lines) + "\n"


def write_report(folder: Path) -> tuple[Path, Path]:
    """Writes folder/report.html and folder/report.md; returns their paths."""
    folder = Path(folder)
    html_path, md_path = folder / "report.html", folder / "report.md"
    _write(html_path, render_html(folder))
    _write(md_path, render_markdown(folder))
    return html_path, md_path
