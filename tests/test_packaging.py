"""A normal (non-editable) install maps envs/ to torchrl_pp.envs and ships the recipes; no top-level `envs`."""
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_layout(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(tmp_path.glob("torchrl_pp-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "torchrl_pp/envs/pick_place_env.py" in names
    assert "torchrl_pp/recipes/quickstart.yaml" in names and "torchrl_pp/recipes/general.yaml" in names
    assert {f"torchrl_pp/config/profiles/{n}.yaml" for n in ("paper", "aligned", "full")} <= set(names)
    # every subpackage and module of the source tree ships (pyproject's `packages` is an explicit list)
    sources = {f"torchrl_pp/{p.relative_to(ROOT / 'torchrl_pp').as_posix()}" for p in (ROOT / "torchrl_pp").rglob("*.py")}
    assert sources <= set(names), sorted(sources - set(names))
    tops = {n.split("/")[0] for n in names}
    assert tops <= {"torchrl_pp"} | {t for t in tops if t.endswith(".dist-info")}, tops


def test_import_torchrl_pp_does_not_import_sapien():
    code = "import sys, torchrl_pp, torchrl_pp.nets, torchrl_pp.policy.inference, torchrl_pp.objectives.loss, torchrl_pp.data.buffer; " \
           "print('sapien' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_every_shipped_model_loads_fits_20_mb_and_is_documented():
    from torchrl_pp.nets.model_io import load_model

    doc = (ROOT / "models" / "README.md").read_text()
    models = sorted((ROOT / "models").glob("*.pt"))
    assert {m.name for m in models} == {"general.pt", "screws.pt"}  # named by purpose; models/manifest.yaml lists them
    for m in models:
        assert m.stat().st_size <= 20 * 2**20, m
        assert f"## `{m.name}`" in doc, f"{m.name} has no entry in models/README.md"
        assert sum(p.numel() for p in load_model(m).nets.parameters()) > 0
