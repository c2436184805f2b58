"""The README and the docs pages: every ``excavator-jax`` command and flag they show exists in
the parser (which imports no JAX), the README stays a front door, and every page it links
exists."""

import pathlib
import re

import pytest

from excavator_jax.apps.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]

#: The README's length, lines: the history lives in docs/performance.md and in git.
MAX_README_LINES = 400

#: Words that end a command inside a line of shell.
SEPARATORS = {"&&", "||", "|", ";"}

_FENCED = re.compile(r"^```[^\n]*\n(.*?)^```", re.M | re.S)
_INLINE = re.compile(r"`([^`]+)`")
_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _snippets(text: str) -> list[str]:
    """Where a page writes code: each line of its fenced blocks, and each inline code span (a
    span may wrap over lines)."""
    out = [line for block in _FENCED.findall(text) for line in block.splitlines()]
    out += [" ".join(span.split()) for span in _INLINE.findall(_FENCED.sub("", text))]
    return out


def commands_in(snippet: str, names) -> list[tuple[str | None, list[str]]]:
    """``(subcommand, flags)`` for each command a snippet writes: ``excavator-jax SUB --flag ...``
    (``SUB`` is ``None`` for the top level's own flags), or a snippet that starts with a
    subcommand's name and a flag, as prose writes ``evaluate --draws S``."""
    words = snippet.replace("\\|", "|").split()
    starts = [i for i, word in enumerate(words) if word == "excavator-jax"]
    if not starts and len(words) > 1 and words[0] in names and words[1].startswith("--"):
        words, starts = ["excavator-jax", *words], [0]
    found = []
    for i in starts:
        rest = []
        for word in words[i + 1 :]:
            if word in SEPARATORS or word == "excavator-jax":
                break
            rest.append(word)
        if not rest:
            continue  # the program's name alone
        sub = None if rest[0].startswith("-") else rest[0]
        flags = [flag for word in rest[sub is not None :] for flag in _FLAG.findall(word)]
        found.append((sub, flags))
    return found


def _options(parser) -> dict[str | None, set[str]]:
    choices = parser._subparsers._group_actions[0].choices
    options = {
        name: {s for a in sub._actions for s in a.option_strings} for name, sub in choices.items()
    }
    options[None] = {s for a in parser._actions for s in a.option_strings}
    return options


def problems(text: str, options) -> list[str]:
    """What a page writes that the command line does not have."""
    names = {name for name in options if name is not None}
    common = set.intersection(*(options[name] for name in names))
    out = []
    for snippet in _snippets(text):
        for sub, flags in commands_in(snippet, names):
            if sub is not None and sub.isupper():
                known = common  # a placeholder such as COMMAND: any command's options
            elif sub in options:
                known = options[sub]
            else:
                out.append(f"no command {sub!r}: {snippet!r}")
                continue
            out += [
                f"{sub or 'excavator-jax'} has no {flag}: {snippet!r}"
                for flag in flags
                if flag not in known
            ]
    return out


OPTIONS = _options(build_parser())


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_command_and_flag_a_page_shows_exists(page):
    assert problems(page.read_text(), OPTIONS) == []


def test_the_check_finds_a_flag_or_a_command_that_does_not_exist():
    text = (
        "Run `excavator-jax fit --demos D.npz --out F.json --sample-eta`, then\n"
        "```bash\nexcavator-jax scenarios --n 3 --out s.npz && excavator-jax fitt --demos d\n```\n"
        "and `evaluate --draws 4 --greedy --best`; `excavator-jax COMMAND --help` is fine."
    )
    found = problems(text, OPTIONS)
    assert len(found) == 3, found
    for wrong in ("fit has no --sample-eta", "no command 'fitt'", "evaluate has no --best"):
        assert any(line.startswith(wrong) for line in found), (wrong, found)


def test_the_readme_shows_every_command():
    text = README.read_text()
    shown = {sub for s in _snippets(text) for sub, _ in commands_in(s, OPTIONS)}
    assert {name for name in OPTIONS if name is not None} <= shown


def test_the_readme_is_a_front_door():
    assert len(README.read_text().splitlines()) <= MAX_README_LINES


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_page_a_page_links_exists(page):
    links = re.findall(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)", page.read_text())
    if page == README:
        assert any(link.startswith("docs/") for link in links)
    missing = [link for link in links if not (page.parent / link).is_file()]
    assert missing == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_module_set_a_page_names_exists(page):
    from excavator_jax.irl.modules import modules_by_name

    for names in re.findall(r"--modules ([\w,]+)", page.read_text()):
        if not names.startswith("NAME"):  # the usage lines: --modules NAME,...
            modules_by_name(names)  # raises InputError naming an unknown module
