# The shipped models. `torchrl-pp models` prints this and checks every file's size and sha256 against it
# (tests/test_profiles.py does too); `torchrl-pp models --json` prints the same as JSON. Figures: made from
# docs/results/ by `python scripts/make_results.py table`, never typed: simulation with the depth-noise model on,
# mean ± standard error (n), each read from the results folder (MODEL-PROFILE) it names.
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
      - what: placement, trained, isolation
        results: general-paper
        value: 4.0 ± 0.9 mm / 35.7 ± 8.5° (30)
        report: docs/results/general-paper/placement-primitives.md
      - what: separated ÷ default, translation
        results: general-paper
        value: 1.9×
        report: docs/results/general-paper/placement-primitives.md
      - what: selection 1 of 5, trained / unknown
        results: general-paper
        value: 40 ± 7 % (50) / 24 ± 6 % (50)
        report: docs/results/general-paper/selection-primitives.md
      - what: placement, trained, isolation
        results: general-full
        value: 1.3 ± 0.1 mm / 1.0 ± 0.2° (30)
        report: docs/results/general-full/placement-primitives.md
      - what: placement, trained, clutter
        results: general-full
        value: 4.6 ± 2.0 mm / 10.5 ± 6.8° (13)
        report: docs/results/general-full/placement-primitives.md
      - what: placement, unknown, isolation
        results: general-full
        value: 7.0 ± 4.8 mm / 2.1 ± 0.7° (30)
        report: docs/results/general-full/placement-unknown.md
      - what: selection 1 of 5, trained / unknown
        results: general-full
        value: 100 ± 0 % (50) / 94 ± 3 % (50)
        report: docs/results/general-full/selection-primitives.md
      - what: insertion, isolation / clutter
        results: general-full
        value: 94 ± 2 % (100) / 53 ± 5 % (100)
        report: docs/results/general-full/insertion.md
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
      - what: placement, screws, isolation
        results: screws-paper
        value: 6.2 ± 0.8 mm / 83.7 ± 15.9° (30)
        report: docs/results/screws-paper/placement-screws.md
      - what: placement, screws, isolation
        results: screws-aligned
        value: 1.8 ± 0.3 mm / 4.9 ± 0.7° (30)
        report: docs/results/screws-aligned/placement-screws.md
      - what: placement, screws, pile
        results: screws-aligned
        value: 17.2 ± 2.6 mm / 69.1 ± 16.7° (21)
        report: docs/results/screws-aligned/placement-screws.md
      - what: grasp rate in the screw pile
        results: screws-aligned
        value: 23 ± 4 % (90)
        report: docs/results/screws-aligned/placement-screws.md
    size_bytes: 1449419
    sha256: 2f19e7b36eefabd83f156f5fe4fc2ac2c7b1118544258d0004504507bc00b09c
