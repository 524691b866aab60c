"""The Merge NN's gain table (torchrl_pp.eval.merge_gain): read from reports, ratio and standard error, missing cells."""
import math

from torchrl_pp.eval.merge_gain import merge_gain, merge_gain_table


def _report(default_mm, separated_mm, sem=1.0, n=30):
    def cell(t):
        return {"translation_mm": {"mean": t, "sem": sem, "n": n}, "rotation_deg": {"mean": 20.0, "sem": 2.0, "n": n}}
    return {"placement": {"primitives": {"default/isolation": cell(default_mm), "separated/isolation": cell(separated_mm)}}}


def test_the_gain_is_separated_over_default_with_the_delta_methods_error():
    ratio, se = merge_gain(_report(4.0, 8.0))
    assert ratio == 2.0 and math.isclose(se, 2.0 * math.hypot(1 / 8, 1 / 4))
    assert merge_gain(_report(4.0, 8.0), "unknown") is None  # no such object set in the report
    assert merge_gain({"placement": {"primitives": {"default/isolation": {}}}}) is None


def test_the_table_says_which_model_the_merge_nn_helps_and_what_was_not_measured():
    table = merge_gain_table([("small run", 600, _report(8.0, 6.0)), ("models/general.pt", 4500, _report(4.0, 7.6)),
                              ("empty", None, {})])
    lines = table.splitlines()
    assert len(lines) == 5 and all(line.count("|") == 7 for line in lines)
    small, general, empty = lines[2:]
    assert small.startswith("| small run | 600 | 8.0 ± 1.0 mm / 20.0 ± 2.0° (30) | 6.0 ± 1.0 mm") and small.endswith("| 0.75 ± 0.16× | no |")
    assert general.startswith("| models/general.pt | 4,500 |") and general.endswith("| 1.90 ± 0.54× | yes |")
    assert empty == "| empty | – | not measured | not measured | not measured | – |"
