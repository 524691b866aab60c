"""The README's example runs, and its key table matches torchrl_pp.keys."""
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _section(title: str) -> str:
    text = README.read_text()
    start = text.index(f"## {title}")
    nxt = text.find("\n## ", start + 3)
    return text[start: nxt if nxt > 0 else None]


def test_key_table_is_current():
    from torchrl_pp.keys import key_table_markdown

    text = README.read_text()
    block = text[text.index("<!-- key-table:start -->") + len("<!-- key-table:start -->"): text.index("<!-- key-table:end -->")]
    assert block.strip() == key_table_markdown().strip(), "run scripts/update_readme_keys.py"


def test_composing_example_runs(tmp_path, monkeypatch):
    pytest.importorskip("sapien")
    code = re.search(r"```python\n(.*?)```", _section("Composing it yourself"), re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(compile(code, "README.md", "exec"), namespace)
    assert not [w for w in caught if "InitTracker" in str(w.message)], "TorchRL's InitTracker warning"
    assert len(namespace["store"]) == 32
    assert namespace["loss"].isfinite()
