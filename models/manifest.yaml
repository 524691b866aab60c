# The shipped models. `torchrl-pp models` prints this and checks every file's size and sha256 against it
# (tests/test_profiles.py does too); `torchrl-pp models --json` prints the same as JSON. Figures: simulation with
# the depth-noise model on, mean placement error (translation / rotation) at the object's centre, each with the
# profile it was measured with and its report; models/README.md and docs/results/ have the rest.
models:
  - file: general.pt
    purpose: >-
      The general model: pick-and-place of the trained primitives and of unknown objects, alone or picked from a
      25-object pile, towards any goal image. Grasp, Place and Merge NN at the paper's sizes, and our Window Match
      NN, which re-ranks the 200 best pairs.
    use: trained and unknown objects, isolation and clutter, insertion into a peg board
    recipe: recipes/general.yaml
    made_by: >-
      the paper_fullbin collection (torchrl-pp train paper_fullbin --no-eval, about 87 min) and the offline phase
      of recipes/general.yaml on a copy of it (torchrl-pp resume with the overrides in the recipe's header, about
      39 min)
    profile: full
    figures:
      - what: placement, trained objects, isolation (profile paper, 162 placements)
        value: 2.34 mm / 10.3°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, trained objects, isolation (profile aligned, 162 placements)
        value: 1.50 mm / 2.8°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, trained objects, isolation (aligned with the look under the hand, 135 placements)
        value: 1.50 mm / 2.1°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, trained objects, 25-object clutter (aligned with the look under the hand, 79 placements)
        value: 2.38 mm / 4.0°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, unknown objects, isolation (aligned with the look under the hand, 54 placements)
        value: 3.63 mm / 3.8°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: selection 1 of 5, trained / unknown (profile aligned, 90 scenes each)
        value: 92 / 91 %
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: insertion into a peg board at 1 mm clearance, isolation / clutter (profile full, 50 tries each)
        value: 92 / 54 %
        report: docs/experiments/2026-12-18-model-reports/paper_fullbin_match_goal_prior_insertion_report.md
    size_bytes: 6201922
    sha256: ce1631cf0ebf4dfd8ae14e040fabca384e091da3d903a0ae551e0bc0b9017097
  - file: screws.pt
    purpose: >-
      M10×60 screws, alone or picked from a pile: the paper's specialised screws model (RGBD, half-width nets,
      18 rotations, N = 100).
    use: screws (`--objects screws`)
    recipe: recipes/screws.yaml
    made_by: torchrl-pp train screws --no-eval (about 19 min)
    profile: aligned
    figures:
      - what: placement, screws, isolation (profile paper, 54 placements)
        value: 5.94 mm / 70°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, screws, isolation (profile paper with align_place, 54 placements)
        value: 1.36 mm / 4.5°
        report: docs/experiments/2026-12-18-model-reports/results.md
      - what: placement, screws, 80-screw pile (profile aligned, 24 placements; grasp rate 31 %)
        value: 17.7 mm / 79°
        report: docs/experiments/2026-12-18-model-reports/results.md
    size_bytes: 1449419
    sha256: 2f19e7b36eefabd83f156f5fe4fc2ac2c7b1118544258d0004504507bc00b09c
