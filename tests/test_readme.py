"""The README's claims: its Quick start prints what the README shows (within stated tolerances), its test
command is the one `.ci/run` runs, and no document points outside the repository."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?%?")


def _section(text: str, heading: str) -> str:
    start = text.index(f"## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def _blocks(section: str, lang: str):
    return re.findall(rf"```{lang}\n(.*?)```", section, re.S)


def _check_number(got: str, want: str, line: str) -> None:
    if want.endswith("%"):
        assert got.endswith("%"), line
        assert abs(float(got[:-1]) - float(want[:-1])) <= 2.0, f"{got} vs README {want}: {line}"
        return
    g, w = float(got), float(want)
    if abs(w) < 1e-8:  # round-off level: must stay there
        assert abs(g) < 1e-8, f"{got} vs README {want} (round-off level, < 1e-8): {line}"
    elif abs(w) >= 1e-3:
        assert abs(g - w) <= 0.02 * abs(w), f"{got} vs README {want} (2 %): {line}"
    else:  # between 1e-8 and 1e-3 (the CG tolerance's level): within a factor of 2
        assert 0.5 * abs(w) <= abs(g) <= 2.0 * abs(w), f"{got} vs README {want} (factor 2): {line}"


def test_quick_start_prints_what_the_readme_shows():
    section = _section(README.read_text(encoding="utf-8"), "Quick start")
    (code,), (expected,) = _blocks(section, "python"), _blocks(section, "text")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md (Quick start)", "exec"), {"__name__": "__readme__"})
    got_lines, want_lines = out.getvalue().strip().splitlines(), expected.strip().splitlines()
    assert len(got_lines) == len(want_lines), out.getvalue()
    for got, want in zip(got_lines, want_lines):
        assert NUMBER.sub("#", got) == NUMBER.sub("#", want), f"{got!r} vs README {want!r}"
        for g, w in zip(NUMBER.findall(got), NUMBER.findall(want)):
            _check_number(g, w, got)


def test_readme_test_command_is_what_ci_runs():
    readme = README.read_text(encoding="utf-8")
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.lstrip().startswith("#")]
    test_cmd = 'pip install torch==2.13.0 && pip install -e ".[test]" && python -m pytest -q'
    assert f"    {test_cmd}\n" in readme
    assert test_cmd in ci
    assert "python -m pytest -q --doctest-modules torchsurf" in ci
    assert "`python -m pytest -q --doctest-modules torchsurf`" in readme


@pytest.mark.parametrize("path", ["README.md", "CHANGELOG.md"] + sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")))
def test_documents_point_inside_the_repository(path):
    text = (ROOT / path).read_text(encoding="utf-8")
    assert "../shared" not in text and "/work/" not in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert ((ROOT / path).parent / target).exists(), f"{path} links to missing {target}"
