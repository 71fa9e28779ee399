"""The documentation: the CLI reference is generated from the real parsers, every page the MkDocs nav
names exists, and every relative link in the README and the Markdown docs points at a file that does."""

import argparse
import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _hook():
    spec = importlib.util.spec_from_file_location("cli_reference", REPO / "docs" / "hooks" / "cli_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_cli_reference_has_every_command_and_option():
    from uavlink.cli import build_parser

    text = _hook().cli_reference()
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in subs.items():
        assert f"## `uavlink {name}`" in text, name
        for action in sub._actions:
            for opt in action.option_strings:
                assert opt in text, f"uavlink {name} {opt}"
    assert "## `autopilot-sim`" in text and "### `autopilot-sim bench`" in text and "--processes" in text
    page = _hook().on_page_markdown("# CLI\n\n<!-- cli-reference -->\n", None, None, None)
    assert "<!-- cli-reference -->" not in page and "uavlink launch" in page


def test_every_nav_page_exists():
    nav = re.findall(r"^\s+- [^:]+: (\S+\.md)$", (REPO / "mkdocs.yml").read_text(), re.MULTILINE)
    assert len(nav) > 20
    missing = [p for p in nav if not (REPO / "docs" / p).is_file()]
    assert not missing


MARKDOWN = [
    REPO / "README.md",
    REPO / "results" / "README.md",
    REPO / "experiments" / "README.md",
    *sorted((REPO / "docs").rglob("*.md")),
]


@pytest.mark.parametrize("path", MARKDOWN, ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve(path):
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.DOTALL)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://|#|mailto:", target):
            continue
        if not (path.parent / target.split("#")[0]).exists():
            broken.append(target)
    assert not broken, f"{path.name}: {broken}"
