"""Notebooks are tests: each jupytext notebook in notebooks/ executes headless without error."""

from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_executes(path, tmp_path):
    import jupytext
    from nbclient import NotebookClient

    nb = jupytext.read(path)
    text = path.read_text(encoding="utf-8")
    assert "plt.show()" not in text and "input(" not in text  # headless
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert errors == []
    assert sum(c.cell_type == "code" for c in nb.cells) >= 5


def test_there_are_three_notebooks():
    # issue 6: model/derivation, Appendix A audit and linear analysis, closed-loop comparison
    names = [p.name for p in NOTEBOOKS]
    assert names == ["01_model_and_derivation.py", "02_appendix_a_and_linear_analysis.py",
                     "03_closed_loop_comparison.py"]
