"""The tensordict keys every part of torchrl-pp reads and writes.

The learning side (nets, sample transforms, loss, policy) never imports SAPIEN: it consumes
TensorDicts with these keys, so a real robot or a recorded dataset can feed it as well as
:class:`torchrl_pp.envs.PickPlaceEnv`. Every key is configurable in the modules that use it;
these are the defaults. The README's key table is generated from :data:`KEY_TABLE`.

Conventions (see :mod:`torchrl_pp.geometry`): images are heightmaps in metres above the bin
floor, shape ``(C, 110, 110)`` float32, channel 0 the height (RGBD adds 3 colour channels in
[0, 1]); poses are ``(x, y, z, theta)`` in the bin frame (metres, radians).
"""
from __future__ import annotations

from enum import IntEnum

# --- observations (root and under "next") ---------------------------------------------------
GRASP_IMAGE = "grasp_image"      # (C, H, W) float32: grasp bin before the action
PLACE_IMAGE = "place_image"      # (C, H, W) float32: place bin before the action
GOAL_IMAGE = "goal_image"        # (C, H, W) float32: demonstrated goal of the place bin
PIXEL_SIZE = "pixel_size"        # (1,) float32: metres per pixel of the three images
# optional (PickPlaceEnv(fine_images=F)): the three images' heights F times finer over the same span,
# a camera's picture before it is scaled to the nets'; only the place alignment reads them
FINE_GRASP_IMAGE = "fine_grasp_image"  # (1, F H, F W) float32
FINE_PLACE_IMAGE = "fine_place_image"  # (1, F H, F W) float32
FINE_GOAL_IMAGE = "fine_goal_image"    # (1, F H, F W) float32

# --- action (nested under "action") ---------------------------------------------------------
ACTION = "action"
GRASP_POSE = (ACTION, "grasp_pose")            # (4,) float32: x, y, z, theta of the grasp
GRASP_PRIMITIVE = (ACTION, "grasp_primitive")  # () int64: pre-shaped opening index
PLACE_POSE = (ACTION, "place_pose")            # (4,) float32: x, y, z, theta of the place
# optional (PickPlacePolicy(align_place=True)): how much higher the goal shows the grasped object than
# the grasp image does (NaN: not known); a guarded place (PickPlaceEnv(place_search=R)) expects its TCP
# to stop that much higher than it closed, and searches where it stops well above
PLACE_RISE = (ACTION, "place_rise")            # (1,) float32

# --- ground truth the simulator offers (observation; used by the oracle and the bootstrap) -----
ORACLE_GRASP_POSE = "oracle_grasp_pose"            # (4,) float32: the oracle's grasp
ORACLE_GRASP_PRIMITIVE = "oracle_grasp_primitive"  # () int64
ORACLE_PLACE_POSE = "oracle_place_pose"            # (4,) float32: the oracle's place

# --- step results (under "next") ------------------------------------------------------------
REWARD = "reward"                # (1,) float32: grasp success (1/0), the env's reward
RESULT_IMAGE = "result_image"    # (C, H, W) float32: place bin after the action
GRASP_SUCCESS = "grasp_success"  # (1,) bool
PLACE_SUCCESS = "place_success"  # (1,) bool: object released resting inside the place bin
ACTION_SAFE = "action_safe"      # (1,) bool: False when the env refused an unsafe action
BIN_EPISODE = "bin_episode"      # () int64: id of the place bin's episode (unique across resets, envs and runs)
BIN_STEP = "bin_step"            # () int64: index of this action within that bin episode
PLACE_ERROR_MM = "place_error_mm"    # (1,) float32: ground-truth translation error to goal (nan: none)
PLACE_ERROR_DEG = "place_error_deg"  # (1,) float32: ground-truth, symmetry-aware rotation error
TOPPLED = "toppled"              # (1,) bool: placed object not resting flat
OBJECT_ID = "object_id"          # () int64: catalogue index of the grasped object (-1: none)
GRASP_REJECTED = "grasp_rejected"  # (1,) bool: the look under the hand saw another object than the goal's; set back

# --- training samples (made by the sample-type transforms at sample time) -------------------
GRASP_WINDOW = "grasp_window"    # (C, 32, 32) float32: grasp image around the grasp pose
PLACE_WINDOW = "place_window"    # (C, 32, 32) float32: place-before around the place pose
TARGET_WINDOW = "target_window"  # (C, 32, 32) float32: result (C=1) or noise (C=0) window
GRASP_LABEL = "grasp_label"      # (1,) float32: grasp success
CONTRASTIVE_LABEL = "contrastive_label"  # (1,) float32: C of the paper's NCE (1 real, 0 noise)
SAMPLE_TYPE = "sample_type"      # () int64: a SampleType
LOG_P = "log_p"                  # (1,) float32: log p(i) of the sample's type (NCE correction)
PRIMITIVE = "primitive"          # () int64: grasp primitive of the sample
PLACE_VALID = "place_valid"      # (1,) bool: the sample may train the Place and Merge NN
GRASP_VALID = "grasp_valid"      # (1,) bool: the sample may train the Grasp NN (a grasp was tried)

# --- network outputs -------------------------------------------------------------------------
GRASP_REWARD = "grasp_reward"        # (P,) logits of psi per primitive (training: windows)
GRASP_EMBEDDING = "grasp_embedding"  # (48,) z_g
PLACE_REWARD = "place_reward"        # (1,) logit of xi_p
PLACE_EMBEDDING = "place_embedding"  # (48,) z_p
MERGE_REWARD = "merge_reward"        # (1,) logit of xi
MATCH_REWARD = "match_reward"        # (1,) logit of xi_w (the Window Match NN; ours, optional)


class SampleType(IntEnum):
    """The paper's training-sample types (§III-C). C = 1 for the first two, 0 for the rest."""

    HINDSIGHT = 0
    FURTHER_HINDSIGHT = 1
    NEGATIVE_FORESIGHT = 2
    AUGMENTED_HINDSIGHT = 3
    GOAL = 4
    OTHER_HINDSIGHT = 5
    GRASP_ONLY = 6  # a grasp without a place: trains the Grasp NN only
    GRASP_JIGGLE = 7  # ours, not the paper's: hindsight with the grasp window moved; trains the Merge NN only
    OTHER_GRASP = 8  # hindsight with an independent action's grasp window; trains the Merge NN only
    TURN_JIGGLE = 9  # ours: augmented hindsight turned only (no move); trains the Merge NN only

    @property
    def label(self) -> float:
        return 1.0 if self in (SampleType.HINDSIGHT, SampleType.FURTHER_HINDSIGHT) else 0.0


KEY_TABLE = [
    # key, shape, dtype, unit, written by, read by
    (GRASP_IMAGE, "(C,110,110)", "float32", "m above bin floor", "env", "policy, buffer"),
    (PLACE_IMAGE, "(C,110,110)", "float32", "m above bin floor", "env", "policy, buffer"),
    (GOAL_IMAGE, "(C,110,110)", "float32", "m above bin floor", "env", "policy, buffer"),
    (PIXEL_SIZE, "(1,)", "float32", "m/px", "env", "policy"),
    (FINE_GRASP_IMAGE, "(1,F·110,F·110)", "float32", "m above bin floor", "env (fine_images=F)", "place alignment"),
    (FINE_PLACE_IMAGE, "(1,F·110,F·110)", "float32", "m above bin floor", "env (fine_images=F)", "place alignment"),
    (FINE_GOAL_IMAGE, "(1,F·110,F·110)", "float32", "m above bin floor", "env (fine_images=F)", "place alignment"),
    (GRASP_POSE, "(4,)", "float32", "m, m, m, rad", "policy", "env, buffer"),
    (GRASP_PRIMITIVE, "()", "int64", "index", "policy", "env, buffer"),
    (PLACE_POSE, "(4,)", "float32", "m, m, m, rad", "policy", "env, buffer"),
    (PLACE_RISE, "(1,)", "float32", "m (NaN: unknown)", "policy (align_place)", "env (place_search)"),
    (ORACLE_GRASP_POSE, "(4,)", "float32", "m, m, m, rad", "env (simulator only)", "oracle, bootstrap"),
    (ORACLE_GRASP_PRIMITIVE, "()", "int64", "index", "env (simulator only)", "oracle, bootstrap"),
    (ORACLE_PLACE_POSE, "(4,)", "float32", "m, m, m, rad", "env (simulator only)", "oracle"),
    (("next", REWARD), "(1,)", "float32", "grasp success", "env", "logs"),
    (("next", RESULT_IMAGE), "(C,110,110)", "float32", "m above bin floor", "env", "buffer"),
    (("next", GRASP_SUCCESS), "(1,)", "bool", "", "env", "buffer"),
    (("next", PLACE_SUCCESS), "(1,)", "bool", "", "env", "buffer"),
    (("next", ACTION_SAFE), "(1,)", "bool", "", "env", "buffer (grasp validity), logs"),
    (("next", BIN_EPISODE), "()", "int64", "id", "env", "further/other hindsight"),
    (("next", BIN_STEP), "()", "int64", "index", "env", "further hindsight"),
    (("next", PLACE_ERROR_MM), "(1,)", "float32", "mm", "env", "eval, logs"),
    (("next", PLACE_ERROR_DEG), "(1,)", "float32", "deg", "env", "eval, logs"),
    (("next", TOPPLED), "(1,)", "bool", "", "env", "eval, logs"),
    (("next", OBJECT_ID), "()", "int64", "index", "env", "eval"),
    (("next", GRASP_REJECTED), "(1,)", "bool", "", "env (reject_mismatch, reject_height)", "policy (avoid_failed_grasp), eval"),
    (GRASP_WINDOW, "(C,32,32)", "float32", "m", "sample transforms", "Grasp NN"),
    (PLACE_WINDOW, "(C,32,32)", "float32", "m", "sample transforms", "Place NN"),
    (TARGET_WINDOW, "(C,32,32)", "float32", "m", "sample transforms", "Place NN"),
    (GRASP_LABEL, "(1,)", "float32", "0/1", "sample transforms", "loss"),
    (CONTRASTIVE_LABEL, "(1,)", "float32", "0/1", "sample transforms", "loss"),
    (SAMPLE_TYPE, "()", "int64", "SampleType", "sample transforms", "loss, logs"),
    (LOG_P, "(1,)", "float32", "log prob", "sample transforms", "loss"),
    (PRIMITIVE, "()", "int64", "index", "sample transforms", "loss"),
    (PLACE_VALID, "(1,)", "bool", "", "sample transforms", "loss"),
    (GRASP_VALID, "(1,)", "bool", "", "sample transforms", "loss"),
    ("index", "()", "int64", "storage index", "sampler", "confident learning"),
    (GRASP_REWARD, "(P,)", "float32", "logit", "Grasp NN", "loss, policy"),
    (GRASP_EMBEDDING, "(48,)", "float32", "", "Grasp NN", "Merge NN"),
    (PLACE_REWARD, "(1,)", "float32", "logit", "Place NN", "loss, policy"),
    (PLACE_EMBEDDING, "(48,)", "float32", "", "Place NN", "Merge NN"),
    (MERGE_REWARD, "(1,)", "float32", "logit", "Merge NN", "loss, policy"),
    (MATCH_REWARD, "(1,)", "float32", "logit", "Window Match NN (optional)", "loss, policy"),
]


def key_table_markdown() -> str:
    """The README's key table, generated from :data:`KEY_TABLE` (a test keeps them in sync)."""
    rows = ["| key | shape | dtype | unit | written by | read by |", "|---|---|---|---|---|---|"]
    for key, shape, dtype, unit, writer, reader in KEY_TABLE:
        name = ".".join(key) if isinstance(key, tuple) else key
        rows.append(f"| `{name}` | {shape} | {dtype} | {unit} | {writer} | {reader} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(key_table_markdown())
