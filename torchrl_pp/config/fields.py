"""The documented dataclass field the recipes, the profiles and the policy's options are made of.

Each field carries a one-line doc in its ``help`` metadata: ``train RECIPE --help``, ``eval --help`` and the
options' docstrings print it.

Examples:
    >>> from dataclasses import dataclass, fields
    >>> @dataclass
    ... class Example:
    ...     depth_mm: float = doc_field(3.0, "How deep, mm.")
    >>> fields(Example)[0].metadata["help"]
    'How deep, mm.'
"""
from __future__ import annotations

from dataclasses import field
from typing import Any

__all__ = ["doc_field"]


def doc_field(default: Any, help: str, **kw: Any) -> Any:
    """A dataclass field with a one-line doc; a list or dict default is copied for every instance."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help}, **kw)
    return field(default=default, metadata={"help": help}, **kw)
