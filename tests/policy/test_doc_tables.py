"""Every table in the README and the docs is the output of the `uavlink table` command its block names,
run on the committed eval JSON: regenerate each block and compare."""

import json
import re
from pathlib import Path

import pytest

from policy.table import BLOCK_END, TableError, doc_files, main, regenerate

REPO = Path(__file__).resolve().parents[2]
FILES = doc_files(REPO)


def test_the_readme_and_the_docs_have_generated_tables():
    names = {f.relative_to(REPO).as_posix() for f in FILES}
    assert "README.md" in names and any(n.startswith("docs/") for n in names)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_each_table_is_what_its_command_prints(path):
    text = path.read_text()
    assert regenerate(text, REPO, where=str(path)) == text, (
        f"{path}: a table differs from its JSON; run `python -m policy.table --write`"
    )


def test_a_number_typed_into_a_table_is_caught(tmp_path):
    text = (REPO / "README.md").read_text()
    start = text.index("<!-- uavlink table ")
    body_at = text.index("\n|", start)
    m = re.compile(r"0\.\d{3}").search(text, body_at)
    assert m and m.start() < text.index(BLOCK_END, start)
    typed = text[: m.start()] + "0.999" + text[m.end() :]
    assert typed != text and regenerate(typed, REPO) == text
    doc = tmp_path / "doc.md"
    doc.write_text(typed)
    # --check names the stale file and fails; --write restores the table the JSON gives
    assert main(["--check", "--root", str(REPO), str(doc)]) == 1
    assert main(["--write", "--root", str(REPO), str(doc)]) == 0
    assert doc.read_text() == text
    assert main(["--check", "--root", str(REPO), str(doc)]) == 0


def test_broken_blocks_are_named(tmp_path, capsys):
    with pytest.raises(TableError, match="needs its own"):
        regenerate("<!-- uavlink table results/evals/*_eval.json -->\n| a |\n", REPO, where="x.md")
    with pytest.raises(TableError, match=r"x\.md:2: results/evals/none_\*\.json: matches no file"):
        regenerate(f"# t\n<!-- uavlink table results/evals/none_*.json -->\n{BLOCK_END}\n", REPO, where="x.md")
    doc = tmp_path / "bad.md"
    doc.write_text(f"<!-- uavlink table README.md -->\n{BLOCK_END}\n")
    assert main(["--check", "--root", str(REPO), str(doc)]) == 2
    assert "README.md: cannot read an eval JSON" in capsys.readouterr().err


def test_a_json_table_is_its_rows_and_a_missing_field_is_named(tmp_path):
    from policy.table import JSON_END

    (tmp_path / "bench.json").write_text(
        json.dumps({"runs": [{"n": 5, "cpu": {"s": 1.234}, "ok": True}, {"n": 10, "cpu": {"s": 0.5}, "ok": False}]})
    )
    doc = f'<!-- json table bench.json runs n:"vehicles" cpu.s:"CPU (s)":.1f ok -->\n| typed |\n{JSON_END}\n'
    out = regenerate(doc, tmp_path)
    assert out.splitlines()[1:5] == [
        "| vehicles | CPU (s) | ok |",
        "|---|---|---|",
        "| 5 | 1.2 | True |",
        "| 10 | 0.5 | False |",
    ]
    assert regenerate(out, tmp_path) == out
    with pytest.raises(TableError, match=r"row 1: no field 'cpu.ms'"):
        (tmp_path / "bench.json").write_text(json.dumps({"runs": [{"cpu": {"ms": 1}}, {"cpu": {}}]}))
        regenerate(f"<!-- json table bench.json runs cpu.ms -->\n{JSON_END}\n", tmp_path)
