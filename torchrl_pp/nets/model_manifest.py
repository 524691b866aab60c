"""The shipped models' manifest (``models/manifest.yaml``) and ``torchrl-pp models``.

Each entry names a model file in ``models/`` and says what it is for, the recipe that made it, the profile it
acts with by default (:mod:`torchrl_pp.config.profile`), its headline figures (each with the report it comes from),
its size in bytes and its sha256. ``torchrl-pp models`` prints them and checks each file's size and sha256
against the manifest; ``--json`` prints the same as JSON.

Examples:
    >>> [m["file"] for m in load_manifest()]  # doctest: +SKIP
    ['general.pt', 'screws.pt']
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from torchrl_pp.errors import UserError

if TYPE_CHECKING:
    import argparse

__all__ = ["manifest_path", "load_manifest", "shipped_paths", "file_sha256", "check_files", "models_cli",
           "MANIFEST_FIELDS"]

# What every entry holds.
MANIFEST_FIELDS = ("file", "purpose", "use", "recipe", "made_by", "profile", "figures", "size_bytes", "sha256")


def manifest_path() -> Path:
    """``models/manifest.yaml`` of the folder the command runs in, else of the repository this package is in."""
    for root in (Path.cwd(), Path(__file__).resolve().parents[2]):
        p = root / "models" / "manifest.yaml"
        if p.is_file():
            return p
    raise UserError("no models/manifest.yaml here or beside this package (the models ship with the repository).",
                    "run from a clone of the repository, or `git clone` it to get models/")


def load_manifest(path: Path | str | None = None) -> list[dict]:
    """The manifest's entries, in order (the first is the general model); a one-line error where one lacks a field."""
    p = Path(path) if path else manifest_path()
    try:
        tree = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise UserError(f"'{p}' is not valid YAML ({str(e).splitlines()[0]}).", "fix the file's syntax")
    models = tree.get("models") if isinstance(tree, dict) else None
    if not isinstance(models, list):
        raise UserError(f"'{p}' has no list of models.", "start it with `models:` and one entry per model file")
    for m in models:
        missing = [k for k in MANIFEST_FIELDS if k not in (m or {})]
        if missing:
            raise UserError(f"'{p}': the entry {m.get('file', '?')!r} lacks {', '.join(missing)}.",
                            "give every entry " + ", ".join(MANIFEST_FIELDS))
        m["path"] = str(p.parent / m["file"])
    return models


def shipped_paths() -> set:
    """The resolved paths of the shipped model files."""
    return {Path(m["path"]).resolve() for m in load_manifest()}


def file_sha256(path: Path | str) -> str:
    """The sha256 of a file, in hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_files(models: list[dict]) -> list[dict]:
    """Each entry with ``ok``: its file exists with the manifest's size and sha256 (``problem`` says what differs)."""
    out = []
    for m in models:
        p = Path(m["path"])
        problem = ""
        if not p.is_file():
            problem = "missing"
        elif p.stat().st_size != int(m["size_bytes"]):
            problem = f"size {p.stat().st_size} bytes, the manifest says {m['size_bytes']}"
        elif file_sha256(p) != m["sha256"]:
            problem = "sha256 differs from the manifest's"
        out.append({**m, "ok": not problem, **({"problem": problem} if problem else {})})
    return out


def _text(models: list[dict]) -> str:
    lines = []
    for m in models:
        state = "ok" if m["ok"] else f"NOT AS SHIPPED: {m['problem']}"
        lines += [f"models/{m['file']}  ({m['size_bytes'] / 2**20:.1f} MB, sha256 {m['sha256'][:12]}..., {state})",
                  f"  purpose: {m['purpose']}",
                  f"  use:     {m['use']}",
                  f"  profile: {m['profile']} (eval and infer act with it unless --profile NAME|FILE)",
                  f"  recipe:  {m['recipe']}; made by: {m['made_by']}"]
        for fig in m["figures"]:
            lines.append(f"  - {fig['what']}: {fig['value']} ({fig['report']})")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def models_cli(args: argparse.Namespace) -> None:
    """``torchrl-pp models [--json]``: the shipped models, their files checked against the manifest."""
    models = check_files(load_manifest())
    if getattr(args, "json", False):
        print(json.dumps([{k: v for k, v in m.items() if k != "path"} for m in models], indent=2, ensure_ascii=False))
    else:
        print(_text(models), end="")
