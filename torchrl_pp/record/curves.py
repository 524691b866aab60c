"""Learning curves of a run: grasp success and placement error over collected actions.

Reads the run's ``metrics.jsonl`` (written by the trainer whatever the logger), or, for runs
logged to wandb only, the offline ``.wandb`` file itself (a LevelDB-style log of protobuf
records; wandb 0.31 has no Python reader for it), and draws a PNG with OpenCV. Where the run
has them, the checkpoint-selection scores (``selection.jsonl``) join the collection's panels,
and the offline phase's losses (``offline_metrics.jsonl``) and selection scores
(``offline_selection.jsonl``) follow, over offline steps.

Examples:
    >>> import os, tempfile
    >>> pts = {"grasp_success": [(10, 0.5), (20, 0.7)]}
    >>> plot_curves(pts, os.path.join(tempfile.mkdtemp(), "curves.png")).endswith(".png")
    True
"""
from __future__ import annotations

import json
import struct
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_pp.errors import UserError

CURVES = (("grasp_success", "grasp success (last 200 actions)", 1.0),
          ("place_error_mm", "placement error vs goal [mm] (database goals, per batch)", None),
          ("loss_merge", "merge NCE loss", None),
          ("selection_mm", "checkpoint selection score [mm] (held-out isolation placements)", None))
OFFLINE_CURVES = (("loss_merge", "offline phase: merge NCE loss", None),
                  ("loss_place", "offline phase: place NCE loss", None),
                  ("bce_merge_other_grasp", "offline phase: merge BCE on other-grasp negatives", None),
                  ("selection_mm", "offline phase: selection score [mm] (held-out isolation placements)", None))


def _wandb_history(path: Path) -> list[dict]:
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    block, pos, chunks, buf = 32768, 7, [], b""
    while pos + 7 <= len(data):
        off = pos % block
        if block - off < 7:
            pos += block - off
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and length == 0:  # block padding
            pos += block - off
            continue
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 1:
            chunks.append(chunk)
        elif kind == 2:
            buf = chunk
        elif kind == 3:
            buf += chunk
        elif kind == 4:
            chunks.append(buf + chunk)
    rows = []
    for c in chunks:
        rec = pb.Record()
        try:
            rec.ParseFromString(c)
        except Exception:
            continue
        if rec.WhichOneof("record_type") == "history":
            rows.append({(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in rec.history.item})
    return rows


def read_history(run_dir) -> dict[str, list[tuple[int, float]]]:
    """``{metric: [(actions, value), ...]}`` of a run folder.

    Reads ``metrics.jsonl`` and the wandb offline files together: a run resumed by a newer
    version may have its first part only in wandb. Where both hold a metric at the same
    step, ``metrics.jsonl`` wins.
    """
    run_dir = Path(run_dir)
    sources = []  # (rows, step key), lowest priority first
    files = sorted(run_dir.glob("wandb/offline-run-*/run-*.wandb")) + sorted(run_dir.glob("wandb/run-*/run-*.wandb"))
    if files:
        sources.append(([row for f in files for row in _wandb_history(f)], "step"))
    if (run_dir / "metrics.jsonl").is_file():
        lines = (run_dir / "metrics.jsonl").read_text().splitlines()
        sources.append(([json.loads(line) for line in lines if line.strip()], "actions"))
    if not sources:
        raise UserError(f"'{run_dir}' has no metrics.jsonl and no wandb run file.", "give a run folder written by `torchrl-pp train`")
    merged = defaultdict(dict)  # metric -> {step: value}
    for rows, step_key in sources:
        for row in rows:
            step = row.get(step_key)
            if step is None:
                continue
            for k, v in row.items():
                if isinstance(v, (int, float)) and not k.startswith("_") and k not in ("actions", "step"):
                    merged[k][int(step)] = float(v)
    history = {k: sorted(v.items()) for k, v in merged.items()}
    selection = _jsonl_series(run_dir / "selection.jsonl", "actions")
    if selection.get("translation_mm"):
        history["selection_mm"] = selection["translation_mm"]
    return history


def read_offline_history(run_dir) -> dict[str, list[tuple[int, float]]]:
    """``{metric: [(offline step, value), ...]}`` of a run's offline phase (empty without one), with
    its selection scores as ``selection_mm`` where ``checkpoint.offline_select_every`` wrote them."""
    history = _jsonl_series(Path(run_dir) / "offline_metrics.jsonl", "offline_updates")
    selection = _jsonl_series(Path(run_dir) / "offline_selection.jsonl", "offline_updates")
    if history and selection.get("translation_mm"):
        history["selection_mm"] = selection["translation_mm"]
    return history


def _jsonl_series(path: Path, step_key: str) -> dict[str, list[tuple[int, float]]]:
    series = defaultdict(list)
    if path.is_file():
        for line in path.read_text().splitlines():
            row = json.loads(line) if line.strip() else {}
            if row.get(step_key) is None:
                continue
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != step_key:
                    series[k].append((int(row[step_key]), float(v)))
    return {k: sorted(v) for k, v in series.items()}


def plot_curves(series: dict, path, *, curves=CURVES, title: str = "", x_unit: str = "actions",
                more: tuple = ()) -> str:
    """Stacked line plots of the chosen metrics; returns the PNG path.

    Args:
        series: ``{metric: [(step, value), ...]}``.
        path: the PNG to write.
        curves: ``(metric, label, y top or None)`` panels, drawn where ``series`` has the metric.
        title: the figure's title.
        x_unit: what the steps count, for the x-axis label.
        more: further ``(series, curves, x_unit)`` groups stacked below (e.g. the offline phase).
    """
    import cv2

    panels = [(group[k], label, top, unit) for group, cs, unit in ((series, curves, x_unit), *more)
              for k, label, top in cs if group.get(k)]
    W, H, pad = 760, 200, 46
    img = np.full((max(1, len(panels)) * H + 30, W, 3), 255, np.uint8)
    cv2.putText(img, title, (pad, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (points, label, top, unit) in enumerate(panels):
        pts = np.array(points, dtype=np.float64)
        pts = pts[np.isfinite(pts[:, 1])]
        y0 = 30 + i * H
        x_max = max(1.0, pts[:, 0].max())
        v_top = top if top is not None else max(1e-6, np.percentile(pts[:, 1], 98) * 1.1)
        cv2.rectangle(img, (pad, y0 + 20), (W - 10, y0 + H - 25), (0, 0, 0), 1)
        cv2.putText(img, label, (pad, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for frac in (0.0, 0.5, 1.0):
            y = int(y0 + H - 25 - frac * (H - 45))
            cv2.putText(img, f"{frac * v_top:.2g}", (2, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        xs = pad + (pts[:, 0] / x_max) * (W - 10 - pad)
        ys = y0 + H - 25 - np.clip(pts[:, 1] / v_top, 0, 1) * (H - 45)
        cv2.polylines(img, [np.stack([xs, ys], 1).astype(np.int32)], False, (200, 90, 20), 2, cv2.LINE_AA)
        cv2.putText(img, f"{int(x_max)} {unit}", (W - 140, y0 + H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1)
    cv2.imwrite(str(path), img)
    return str(path)


def curves_cli(args) -> None:
    series = read_history(args.run_dir)
    out = args.out or str(Path(args.run_dir) / "curves.png")
    offline = read_offline_history(args.run_dir)
    more = ((offline, OFFLINE_CURVES, "offline steps"),) if offline else ()
    print(f"wrote {plot_curves(series, out, title=f'{Path(args.run_dir).name}', more=more)}")
