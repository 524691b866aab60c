"""Regenerate the README's tensordict key table from torchrl_pp.keys."""
from pathlib import Path

from torchrl_pp.keys import key_table_markdown

readme = Path(__file__).resolve().parents[1] / "README.md"
text = readme.read_text()
a, b = "<!-- key-table:start -->", "<!-- key-table:end -->"
head, rest = text.split(a, 1)
_, tail = rest.split(b, 1)
readme.write_text(head + a + "\n" + key_table_markdown() + "\n" + b + tail)
print(f"updated {readme}")
