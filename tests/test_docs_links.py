"""Every relative link in README.md and docs/*.md resolves to a file inside the repository (and an anchor to a
heading of that file); nothing points outside it (users have the repository, nothing beside it)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / "README.md", ROOT / "sim_vehicle" / "README.md", *(ROOT / "docs").glob("*.md")])

_INLINE = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")  # [text](target "title")
_REFDEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", re.M)  # [label]: target
_HTML = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']""")
_CODE_BLOCK = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
_CODE_SPAN = re.compile(r"`[^`\n]*`")


def _strip_code(text: str) -> str:
    return _CODE_SPAN.sub("", _CODE_BLOCK.sub("", text))


def links(text: str) -> list[str]:
    body = _strip_code(text)
    return [m.group(1) for rx in (_INLINE, _REFDEF, _HTML) for m in rx.finditer(body)]


def _slug(heading: str) -> str:
    # GitHub's rule: lower case, drop punctuation except '-' and '_', spaces to '-'
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def anchors(md: Path) -> set[str]:
    body = _CODE_BLOCK.sub("", md.read_text())
    return {_slug(re.sub(r"[`*_]", "", m.group(1))) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", body, re.M)}


def check(doc: Path) -> list[str]:
    problems = []
    for target in links(doc.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        dest = doc if not path_part else (doc.parent / path_part).resolve()
        rel = f"{doc.relative_to(ROOT)}: {target}"
        if not dest.is_relative_to(ROOT):
            problems.append(f"{rel}: points outside the repository ({dest})")
        elif not dest.exists():
            problems.append(f"{rel}: {dest.relative_to(ROOT)} does not exist")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{rel}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    return problems


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(doc):
    assert check(doc) == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_document_refers_to_paths_beside_the_repository(doc):
    # also in code spans: a reader cannot open ../shared/... or ../reference/... either
    hits = [m.group(0) for m in re.finditer(r"\.\./(?:shared|reference|design|sitl)\b[^\s`)]*", doc.read_text())]
    assert hits == []


def test_the_checker_catches_bad_links(tmp_path, monkeypatch):
    doc = ROOT / "docs" / "_probe.md"  # never written: check() reads only through Path.read_text
    text = ("[ok](math.md) [ok2](math.md#errata-of-the-paper) [out](../../etc/passwd) [gone](nothere.md) "
            "[anchor](math.md#no-such-heading) ![img](img/none.png) [web](https://example.org) "
            "`[code](../x.md)`\n[ref]: ../../outside.md\n")
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: text if self == doc else Path.read_bytes(self).decode())
    problems = check(doc)
    assert len(problems) == 5, problems
    joined = "\n".join(problems)
    for bad in ("../../etc/passwd", "nothere.md", "no-such-heading", "img/none.png", "../../outside.md"):
        assert bad in joined


def test_readme_is_one_page_for_a_newcomer():
    # issue 17: at most about 200 lines; dated tables live in docs/, linked
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200: move detail to docs/)"
    assert any("docs/first-hour.md" in ln for ln in lines)
