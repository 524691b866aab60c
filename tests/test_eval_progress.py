"""`eval`'s progress bars: one per experiment on stderr, with its name and final count; none when asked."""
import json
import re

import pytest


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """An untrained tiny model (plumbing, not performance): 3 rotations, N = 8, width 0.25."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import save_model

    path = tmp_path_factory.mktemp("model") / "model.pt"
    recipe = {"policy": {"rotations": 3, "proposals": 8, "width": 0.25}, "env": {"object_set": "primitives"}}
    save_model(path, PickPlaceNets(NetConfig(width=0.25)), recipe=recipe)
    return path


def last_frames(err: str) -> dict:
    """Each bar's last drawing in a stderr text, by its label (tqdm redraws a line after ``\\r``)."""
    out = {}
    for frame in re.split(r"[\r\n]", err):
        m = re.match(r"(\w+): +\d+%\|", frame.strip())
        if m:
            out[m.group(1)] = frame.strip()
    return out


def without_timing(results: dict) -> str:
    return json.dumps({k: v for k, v in results.items() if k not in ("timing_s", "wall_time_s")}, sort_keys=True,
                      default=str)


def test_every_experiment_shows_a_bar_with_its_name_and_final_count(tiny_model, tmp_path, capsys):
    from torchrl_pp.eval.suite import EXPERIMENTS, evaluate_model

    evaluate_model(tiny_model, quick=True, objects="primitives", clutter=False, out_dir=tmp_path, log=None,
                   progress=True, pictures=0)
    cap = capsys.readouterr()
    assert cap.out == ""  # the bars go to stderr
    frames = last_frames(cap.err)
    assert set(frames) == set(EXPERIMENTS)
    # quick, primitives, isolation: 4 systems (3 models for insertion, multistep, sequence), 5 holes, 2 perturbations
    totals = {"placement": 4, "noise_off": 1, "selection": 8, "insertion": 15, "tolerance": 10, "multistep": 3,
              "sequence": 3}
    for name, total in totals.items():
        # done, labelled, counted, with the elapsed time and the ETA
        assert re.match(rf"{name}: 100%\|.*\| {total}/{total} \[\d\d:\d\d<\d\d:\d\d, ", frames[name]), frames[name]


def test_progress_off_writes_nothing_and_the_bars_change_no_result(tiny_model, tmp_path, capsys):
    from torchrl_pp.eval.suite import evaluate_model

    kw = dict(quick=True, experiments=["placement", "selection"], objects="primitives", clutter=False,
              counts={"placement": 2, "selection": 1}, log=None, pictures=0)
    on = evaluate_model(tiny_model, out_dir=tmp_path / "on", progress=True, **kw)
    assert set(last_frames(capsys.readouterr().err)) == {"placement", "selection"}
    off = evaluate_model(tiny_model, out_dir=tmp_path / "off", progress=False, **kw)
    assert capsys.readouterr().err == ""
    assert without_timing(on["results"]) == without_timing(off["results"])
    evaluate_model(tiny_model, out_dir=tmp_path / "default", **kw)  # a library call is quiet unless asked
    assert capsys.readouterr().err == ""


def test_the_cli_shows_bars_by_default_and_no_progress_silences_them(tiny_model, tmp_path, capsys):
    from torchrl_pp.cli.commands import main

    args = ["eval", str(tiny_model), "--quick", "--only", "noise_off", "--objects", "primitives", "--no-baselines"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    cap = capsys.readouterr()
    assert re.match(r"noise_off: 100%\|.*\| 1/1 ", last_frames(cap.err)["noise_off"])
    assert "eval: noise_off ..." in cap.out and "%|" not in cap.out  # the log's lines stay on stdout
    assert main(args + ["--out", str(tmp_path / "b"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_progress_none_follows_tqdm_a_bar_only_on_a_terminal(capsys):
    from torchrl_pp.eval.common import advance, progress_bar

    for enabled in (None, False):  # captured stderr is no terminal
        with progress_bar("placement", 2, enabled=enabled) as bar:
            advance(bar, 2)
        assert capsys.readouterr().err == ""
    with progress_bar("placement", 2, enabled=True) as bar:
        advance(bar, 2)
        advance(bar, 0)  # nothing, as for a cell that scored every placement
    assert re.match(r"placement: 100%\|.*\| 2/2 ", last_frames(capsys.readouterr().err)["placement"])
