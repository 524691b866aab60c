"""The training data: the transition store and the sampler that draws batches with a mix of the paper's sample
types (:mod:`.buffer`), the sample-type transforms themselves (:mod:`.samples`) and a plain mix of them
(:mod:`.sample_mix`), the sampler a recipe describes (:mod:`.recipe_sampler`), heightmap image files
(:mod:`.images`), and the audit of a store's samples against the paper's definitions (:mod:`.audit`).
"""
from torchrl_pp.data.audit import audit_cli, audit_store, format_audit, sample_sheet
from torchrl_pp.data.buffer import (
    DEFAULT_MIX,
    TrainingSampler,
    TransitionStore,
    make_transition_buffer,
    save_transition_buffer,
    successful_rows,
)
from torchrl_pp.data.images import PNG_UNIT, load_heightmap, save_heightmap_png
from torchrl_pp.data.recipe_sampler import make_training_sampler, sample_options
from torchrl_pp.data.sample_mix import SampleMix
from torchrl_pp.data.samples import (
    PLACE_VALID,
    SAMPLE_TRANSFORMS,
    TRAINING_KEYS,
    AugmentedHindsightSample,
    FurtherHindsightSample,
    GoalSample,
    GraspJiggleSample,
    GraspOnlySample,
    HindsightSample,
    NegativeForesightSample,
    OtherGraspSample,
    OtherHindsightSample,
    PartneredSample,
    SampleTransform,
    TransitionIndex,
    TurnJiggleSample,
    make_generator,
    placed_footprint,
    placed_object_kept,
    require,
    sample_jiggle,
    scalars,
    transition_key,
    type_log_p,
)

__all__ = [
    "TransitionStore", "TrainingSampler", "DEFAULT_MIX", "make_transition_buffer", "save_transition_buffer",
    "successful_rows", "SampleMix", "make_training_sampler", "sample_options",
    "PLACE_VALID", "TRAINING_KEYS", "SAMPLE_TRANSFORMS", "SampleTransform", "HindsightSample",
    "FurtherHindsightSample", "NegativeForesightSample", "AugmentedHindsightSample", "GoalSample",
    "OtherHindsightSample", "OtherGraspSample", "PartneredSample", "GraspOnlySample", "GraspJiggleSample",
    "TurnJiggleSample", "TransitionIndex", "sample_jiggle", "placed_footprint", "placed_object_kept",
    "transition_key", "type_log_p", "require", "scalars", "make_generator",
    "PNG_UNIT", "save_heightmap_png", "load_heightmap",
    "audit_store", "audit_cli", "format_audit", "sample_sheet",
]
