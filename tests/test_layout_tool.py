"""tools/layout.py: the closing note's layout (one line per module) and the core's line counts,
read from git at any revision."""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

TOOL = Path(__file__).resolve().parent.parent / "tools" / "layout.py"


def _tool():
    spec = importlib.util.spec_from_file_location("layout_tool", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _repo(tmp_path: Path) -> Path:
    """A git repository with a package of three modules: two in the core, one outside it."""
    files = {"hpea_analysis/__init__.py": '"""The package. More."""\n',
             "hpea_analysis/model/plant.py": '"""The plant: states and a step. Details follow."""\nX = 1\nY = 2\n',
             "hpea_analysis/report/render.py": "X = 1\n",
             "README.md": "not a module\n"}
    for p, s in files.items():
        (tmp_path / p).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / p).write_text(s, encoding="utf-8")
    for cmd in (["init", "-q"], ["add", "-A"],
                ["-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one"]):
        subprocess.run(["git", *cmd], cwd=tmp_path, check=True)
    return tmp_path


def test_counts_split_the_core_from_the_rest(tmp_path):
    tool = _tool()
    files = tool.modules("HEAD", _repo(tmp_path))
    assert sorted(files) == ["hpea_analysis/__init__.py", "hpea_analysis/model/plant.py",
                             "hpea_analysis/report/render.py"]  # README.md is no module
    c = tool.counts(files)
    # model/plant.py: 3 lines; __init__.py 1 and report/render.py 1 (as wc -l counts them)
    assert c["core"] == {"modules": 1, "lines": 3}
    assert c["rest"] == {"modules": 2, "lines": 2} and c["total"] == {"modules": 3, "lines": 5}


def test_first_sentence_names_a_missing_docstring_and_cuts_a_long_one():
    tool = _tool()
    assert tool.first_sentence('"""The plant: states and a step. Details follow."""') == "The plant: states and a step."
    assert tool.first_sentence("X = 1\n") == "(no docstring)"
    assert tool.first_sentence("def (:\n") == "(does not parse)"
    long = tool.first_sentence('"""' + "word " * 40 + '"""', width=20)
    assert len(long) == 20 and long.endswith("\u2026")


def test_the_command_prints_both_revisions(tmp_path, capsys):
    tool = _tool()
    repo = _repo(tmp_path)
    assert tool.main(["--repo", str(repo), "--before", "HEAD"]) == 0
    out = capsys.readouterr().out
    assert "(no docstring)" in out and "model/plant.py" in out and "lines HEAD" in out
    assert tool.main(["--repo", str(repo), "--rev", "nosuchrev"]) == 2
