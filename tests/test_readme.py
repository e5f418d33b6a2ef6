"""The README works as written: its Python example runs and prints what its comments say,
its two commands are the ones CI runs, and its links (and the docs' links into it) resolve."""

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.quick

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"


def code_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)


def anchors(markdown: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to hyphens."""
    out = set()
    for heading in re.findall(r"^#{1,6} (.+)$", markdown, flags=re.M):
        out.add(re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-"))
    return out


def test_readme_python_example_runs_and_prints_what_its_comments_say(tmp_path, monkeypatch, capsys):
    block = code_blocks(README.read_text(), "python")[0]
    assert len(block.splitlines()) <= 15, "the front page's example stays about 10 lines"
    expected = [
        line.split("#", 1)[1].strip() for line in block.splitlines() if line.startswith("print(") and "#" in line
    ]
    assert expected, "the example's print lines say what they print"
    monkeypatch.chdir(tmp_path)
    exec(compile(block, str(README), "exec"), {"__name__": "__readme__"})
    printed = [line.strip() for line in capsys.readouterr().out.splitlines()]
    assert printed[-len(expected) :] == expected
    assert (tmp_path / "run.h5").exists()


def test_readme_commands_are_the_ones_ci_runs():
    first = code_blocks(README.read_text(), "bash")[0].splitlines()
    assert first == [
        "python3 -m pip install . && warpsheet run --out run.h5",
        'python3 -m pip install ".[test]" && python3 -m pytest -q',
    ]
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert 'python3 -m pip install ".[test]"' in ci and "python3 -m pytest -q" in ci


def links(path: Path) -> list[tuple[str, str]]:
    """(file, anchor) of each relative Markdown link or image of a page, outside code blocks."""
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)
    found = re.findall(r"\]\(([^)\s]+)\)", text) + re.findall(r'<img src="([^"]+)"', text)
    out = []
    for target in found:
        if re.match(r"[a-z]+:", target):
            continue  # http:, https:, mailto:
        file, _, anchor = target.partition("#")
        out.append((file, anchor))
    return out


def test_readme_links_resolve():
    for file, anchor in links(README):
        target = (REPO / file) if file else README
        assert target.exists(), f"README links to {file}, which does not exist"
        if anchor:
            assert anchor in anchors(target.read_text()), f"README links to {file}#{anchor}: no such heading"


def test_links_from_the_docs_into_the_readme_resolve():
    headings = anchors(README.read_text())
    for page in sorted((REPO / "docs").rglob("*.md")):
        for file, anchor in links(page):
            if (page.parent / file).resolve() == README.resolve() and anchor:
                assert anchor in headings, f"{page.relative_to(REPO)} links to README.md#{anchor}: no such heading"


def glob_regex(pattern: str) -> str:
    """A not_in_nav pattern (gitignore style: `**/` any folders, `*` within one) as a regex."""
    parts = re.split(r"(\*\*/|\*)", pattern)
    return "".join("(?:.*/)?" if part == "**/" else "[^/]*" if part == "*" else re.escape(part) for part in parts)


def test_the_docs_site_lists_every_page():
    """mkdocs.yml's nav names every page of docs/ but the data notes it leaves out (not_in_nav),
    and names no page that is not there (`mkdocs build --strict` builds it)."""
    config = (REPO / "mkdocs.yml").read_text()
    listed = set(re.findall(r"^\s+- (?:[^:\n]+: )?([\w./-]+\.md)$", config, flags=re.M))
    left_out = re.search(r"^not_in_nav: \|\n((?:  .+\n)+)", config, flags=re.M).group(1).split()
    docs = REPO / "docs"
    pages = {p.relative_to(docs).as_posix() for p in docs.rglob("*.md")}
    pages = {page for page in pages if not any(re.fullmatch(glob_regex(pattern), page) for pattern in left_out)}
    assert listed == pages
    for name in re.findall(r"^::: ([\w.]+)$", (docs / "api.md").read_text(), flags=re.M):
        module, _, attr = name.rpartition(".")
        source = (REPO / (module.replace(".", "/") + ".py")).read_text()
        assert re.search(rf"^(class|def) {attr}\b", source, flags=re.M), f"docs/api.md: {name} is not defined there"


def test_ci_builds_the_docs_with_warnings_as_errors():
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert 'python3 -m pip install ".[docs]"' in ci and any(line.startswith("mkdocs build --strict") for line in ci)
    config = (REPO / "mkdocs.yml").read_text()
    assert re.search(r"^strict: true$", config, flags=re.M)
    assert re.search(r"^\s+not_found: warn$", config, flags=re.M), "a broken link must fail the strict build"


def test_license_and_citation_are_there_and_agree():
    """The licence named in pyproject.toml is the text in LICENSE, and CITATION.cff names the
    software, its version and licence, and the study it follows."""
    from warpsheet._version import __version__

    license_text = (REPO / "LICENSE").read_text()
    assert "Apache License" in license_text and "Version 2.0, January 2004" in license_text
    assert 'license = "Apache-2.0"' in (REPO / "pyproject.toml").read_text()
    cff = (REPO / "CITATION.cff").read_text()
    for line in ("cff-version: 1.2.0", "type: software", f"version: {__version__}", "license: Apache-2.0"):
        assert line in cff.splitlines(), line
    assert "references:" in cff and "type: article" in cff
