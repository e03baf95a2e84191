"""Every `markercli gen` command of README.md, and every default of `gen`, prints on A4 and on US letter at 100 %.

Each README line is run as written (its page must fit both papers, either way round) and again with
`--page a4` and `--page letter` (gen refuses what does not fit inside the margins). And every option of the
README's init / gen / calibrate / geolocate / sim examples exists (a rename must not leave the README behind)."""

from __future__ import annotations

import re
import shlex

import pytest
from pypdf import PdfReader

from markercli.gen_markers import PAGE_SIZES_MM, fits_common_paper

from tests.conftest import REPO_ROOT

PT_MM = 25.4 / 72.0


def readme_gen_commands() -> list[list[str]]:
    """The argument lists of every `markercli gen ...` line in README's bash blocks."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0].endswith("markercli") and words[1:2] == ["gen"]:
                commands.append(words[1:])
    return commands


COMMANDS = readme_gen_commands()
DEFAULTS = [["gen", "chessboard"], ["gen", "charuco"]]


def test_the_readme_has_gen_examples():
    kinds = {c[1] for c in COMMANDS}
    assert kinds == {"marker", "chessboard", "charuco"}, COMMANDS


def _without_page(args: list[str]) -> list[str]:
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a == "--page":
            skip = True
        elif not a.startswith("--page="):
            out.append(a)
    return out


def _pages_mm(pdf) -> list[tuple[float, float]]:
    return [(float(p.mediabox.width) * PT_MM, float(p.mediabox.height) * PT_MM) for p in PdfReader(pdf).pages]


@pytest.mark.parametrize("args", COMMANDS + DEFAULTS, ids=lambda a: " ".join(a))
@pytest.mark.parametrize("paper", [None, "a4", "letter"], ids=["as-written", "a4", "letter"])
def test_prints_on_a4_and_letter(args, paper, tmp_path, monkeypatch, run_cli):
    monkeypatch.chdir(tmp_path)
    argv = _without_page(args) + ["--page", paper] if paper else list(args)  # None: as the README writes it
    if paper is None and "--page" in args:
        paper = args[args.index("--page") + 1]
    if "--output" not in argv and "-o" not in argv:
        argv += ["--output", "out.pdf"]
    r = run_cli(*argv)
    assert r.code == 0, r.err
    assert "larger than A4" not in r.err
    pdf = argv[argv.index("--output") + 1]
    for w, h in _pages_mm(pdf):
        if paper is None:
            assert fits_common_paper(w, h), (w, h)
        else:
            assert sorted((w, h)) == pytest.approx(sorted(PAGE_SIZES_MM[paper]), abs=0.1)


def test_a_page_larger_than_both_papers_gets_a_note(tmp_path, monkeypatch, run_cli):
    monkeypatch.chdir(tmp_path)
    r = run_cli("gen", "marker", "--id", "7", "--size-mm", "200", "-o", "big.pdf")
    assert r.code == 0
    assert "larger than A4 and US letter" in r.err
    r = run_cli("gen", "marker", "--id", "7", "--size-mm", "148.8", "--page", "a4", "-o", "a4.pdf")
    assert r.code == 0, r.err
    r = run_cli("gen", "marker", "--id", "7", "--size-mm", "149", "--page", "a4", "-o", "a4.pdf")
    assert r.code == 2 and "--size-mm 148.8 or less" in r.err


def readme_commands(names: tuple[str, ...]) -> list[list[str]]:
    """Every `markercli NAME ...` line of README's bash blocks for the given subcommands."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if len(words) > 1 and words[0].endswith("markercli") and words[1] in names:
                commands.append(words[1:])
    return commands


@pytest.mark.parametrize("args", readme_commands(("init", "gen", "calibrate", "geolocate", "sim")),
                         ids=lambda a: " ".join(a)[:60])
def test_readme_commands_use_options_that_exist(args, run_cli):
    """A renamed option must not leave the README behind (every --flag of an example is in the command's help)."""
    path = args[:2] if args[0] in ("gen", "calibrate") and len(args) > 1 and not args[1].startswith("-") \
        and args[1] in ("marker", "chessboard", "charuco", "run", "rescale") else args[:1]
    if path == ["calibrate"]:
        path = ["calibrate", "run"]
    help_text = run_cli(*path, "--help").out
    flags = {re.sub(r"=.*", "", a) for a in args if re.match(r"-[a-zA-Z-]", a)}  # not -35.36
    for flag in flags:
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_text), (flag, path)
