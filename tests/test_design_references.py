"""Every place the package sends a reader to ``docs/design.md, "Title"`` names a heading or a
bold item of that file: the rationale moved out of the code stays findable."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = re.compile(r'docs/design\.md,\s+"([^"]+)"')


def _targets(text: str) -> list[str]:
    heads = [m.group(1) for m in re.finditer(r"^#{2,4} (.+)$", text, re.M)]
    bold = [m.group(1) for m in re.finditer(r"^\* \*\*(.+?)\*\*", text, re.M)]
    return heads + bold


def test_every_reference_names_a_section():
    targets = _targets((ROOT / "docs" / "design.md").read_text(encoding="utf-8"))
    refs = {(str(p.relative_to(ROOT)), m.group(1))
            for p in (ROOT / "hpea_analysis").rglob("*.py")
            for m in REFERENCE.finditer(re.sub(r"\s*\n\s*(#:?\s*)?", " ", p.read_text(encoding="utf-8")))}
    assert len(refs) >= 8  # the MPC, offset-free MPC and achievable-reference pointers at least
    missing = sorted((f, t) for f, t in refs if not any(h.startswith(t) for h in targets))
    assert missing == []


def test_a_missing_section_is_caught():
    assert not any(h.startswith("No such section") for h in _targets("## A\n* **B.** text\n"))
    assert _targets("## A title\n* **Bold item.** x\n") == ["A title", "Bold item."]
