"""The documentation site's Python examples run as written (each ``python`` block of every page
under ``docs/``, in a fresh namespace); blocks that include a file (``--8<--``) are the examples
under ``examples/``, run by ``test_examples.py``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
BLOCKS = [
    (page, i, code)
    for page in sorted(DOCS.rglob("*.md"))
    for i, code in enumerate(re.findall(r"```python\n(.*?)```", page.read_text("utf-8"), re.S))
    if "--8<--" not in code and page.name != "DESIGN.md"  # DESIGN §5 is a sketch, not a script
]


def test_docs_have_examples():
    assert len(BLOCKS) >= 5


@pytest.mark.parametrize(
    ("page", "i", "code"), BLOCKS, ids=[f"{p.relative_to(DOCS)}:{i}" for p, i, _ in BLOCKS]
)
def test_docs_example_runs(page, i, code, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything an example writes lands here, not in the repository
    exec(compile(code, str(page), "exec"), {"__name__": "docs"})
    out = capsys.readouterr().out
    assert out  # every example prints what it computed
    # ... rounded: no binary round-off on the page's reader's screen (0.020000000000000004)
    noise = re.findall(r"\d\.\d*(?:0{6,}|9{6,})[1-9]\d*", out)
    assert not noise, f"an example prints round-off: {noise}"


def test_api_pages_get_the_constructor_signatures_from_the_stub():
    """The mkdocs extension (docs/api/griffe_new_signature.py) turns the stub's ``__new__``
    into the class signature the API pages show (CI also greps the built site)."""
    griffe = pytest.importorskip("griffe")  # the docs extra
    root = DOCS.parent
    ext = griffe.load_extensions(str(root / "docs" / "api" / "griffe_new_signature.py"))
    pkg = griffe.load(
        "mpctune", search_paths=[str(root / "python")], extensions=ext, allow_inspection=False
    )
    sig = pkg["Controller"].final_target.signature()
    assert sig.startswith("Controller(model: ") and ", horizon: int, ts: float, " in sig
    assert "self" not in sig and "cls" not in sig
    lin = pkg["LinearModel"].final_target.signature()
    assert lin == "LinearModel(a: ArrayLike, b: ArrayLike, c: ArrayLike)"
    # a class with its own __init__ keeps it
    ref = pkg["reference"]["Controller"].final_target.signature()
    assert ref.startswith("Controller(") and "self" not in ref
