"""The user's documents cite only files that exist: every ``docs/results/...`` or ``pretrained/...`` path and every
relative Markdown link in the README, the current docs and the results folders' READMEs (HISTORY.md is the record
and may name removed runs)."""

import glob
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATH = re.compile(r"(?<![\w/.])((?:docs/results|pretrained)/[A-Za-z0-9_./-]*)")
LINK = re.compile(r"\]\(([^)\s#]+)\)")
PLACEHOLDER = re.compile(r"[A-Z]{3,}")  # pretrained/NAME, docs/results/PATH


def documents():
    names = ["README.md", "docs/RESULTS.md", "docs/DEVIATIONS.md", "docs/DESIGN.md"]
    names += glob.glob("pretrained/*/README.md", root_dir=ROOT)
    names += glob.glob("docs/results/**/*.md", root_dir=ROOT, recursive=True)
    return sorted(names)


def missing(doc: str) -> list[str]:
    with open(os.path.join(ROOT, doc)) as f:
        text = f.read()
    out = []
    for m in PATH.finditer(text):
        path = m.group(1).rstrip(".,;:")
        follows = text[m.end() : m.end() + 1]
        if PLACEHOLDER.search(path) or follows in "{<*":  # a pattern, not a file
            continue
        if not os.path.exists(os.path.join(ROOT, path)):
            out.append(path)
    for m in LINK.finditer(text):
        target = m.group(1)
        if not target.startswith("http") and not os.path.exists(os.path.join(ROOT, os.path.dirname(doc), target)):
            out.append(target)
    return out


def test_documents_cite_existing_files():
    docs = documents()
    assert "docs/results/bench.md" in docs and len(docs) > 8
    bad = {d: m for d in docs if (m := missing(d))}
    assert not bad, bad


def test_the_checker_finds_a_missing_file(tmp_path, monkeypatch):
    doc = tmp_path / "docs" / "x.md"
    doc.parent.mkdir()
    doc.write_text("see `docs/results/none/such.json`, [a](missing.png) and `pretrained/NAME`; [b](x.md)\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", str(tmp_path))
    assert missing("docs/x.md") == ["docs/results/none/such.json", "missing.png"]
