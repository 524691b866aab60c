"""The training loss of Berscheid et al. 2020 (§III-C, eq. 1) as a TorchRL ``LossModule``.

Three terms, each a binary cross-entropy on logits:

* **grasp**: the Grasp NN's logit of the sample's primitive vs the grasp success, on every
  grasp (successful or not) of the sample types in ``grasp_types`` (default hindsight and
  grasp-only, so each stored grasp is counted once per draw, as in the authors' code where the
  grasp loss came from the positive-goal samples);
* **place** (``xi_p``) and **merge** (``xi``): the NCE contrastive loss vs the class ``C``,
  on successful grasps only (:data:`~torchrl_pp.data.samples.PLACE_VALID`), with eq. 1's corrected
  logits ``y_i = z_i - log p(i)`` where ``log p(i)`` is the sample's
  :data:`~torchrl_pp.keys.LOG_P` (the share of its type in the batch, see
  :mod:`torchrl_pp.data.buffer`). The correction applies to the loss only: the nets output ``z``
  and inference reads ``sigmoid(z)``.

Per-sample weights ``1 + positive_weight * C`` (authors' code: 3) balance the few positives;
per-type weights let a type train only one head (other hindsight: place weight 0 by default,
as in the authors' code, because its target shows another grasp's object).

Optimiser: Adam, lr 2e-4 (the paper; the authors' code used 1e-4 and L2 1e-3), e.g.
``torch.optim.Adam(loss.parameters(), lr=2e-4)``; see :data:`DEFAULT_LR`.

Examples:
    >>> import torch
    >>> from torchrl_pp.nets import NetConfig, make_training_graph
    >>> from torchrl_pp.data.buffer import TrainingSampler
    >>> from torchrl_pp.objectives.loss import PickPlaceLoss, DEFAULT_LR
    >>> loss = PickPlaceLoss(make_training_graph(config=NetConfig(width=0.25)))
    >>> optim = torch.optim.Adam(loss.parameters(), lr=DEFAULT_LR)
    >>> from tensordict import TensorDict
    >>> n = 16  # transitions, bin episodes of 4 actions: each grasps a box and puts it at the place pose (the centre)
    >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
    >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
    >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
    ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
    ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
    ...              "bin_episode": torch.arange(n) // 4, "bin_step": torch.arange(n) % 4}}, [n])
    >>> sampler = TrainingSampler(data, seed=0)
    >>> out = loss(sampler.sample(16))
    >>> (out["loss_grasp"] + out["loss_place"] + out["loss_merge"]).backward()
    >>> optim.step()
    >>> sorted(k for k in out.keys() if k.startswith("loss_"))
    ['loss_grasp', 'loss_merge', 'loss_place']
    >>> "bce_merge_augmented_hindsight" in out.keys()
    True
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_pp import keys as K
from torchrl_pp.data.samples import PLACE_VALID, type_log_p
from torchrl_pp.data.samples import require as _req
from torchrl_pp.data.samples import scalars as _col
from torchrl_pp.keys import SampleType

__all__ = ["PickPlaceLoss", "DEFAULT_LR", "nce_logits"]

#: The paper's Adam learning rate.
DEFAULT_LR = 2e-4


def nce_logits(logits: torch.Tensor, log_p: torch.Tensor) -> torch.Tensor:
    """Eq. 1's corrected logits ``y = z - log p(i)``.

    Examples:
        >>> import math, torch
        >>> nce_logits(torch.zeros(2, 1), torch.full((2, 1), math.log(0.5))).flatten().tolist()
        [0.6931471824645996, 0.6931471824645996]
    """
    return logits - log_p.reshape(logits.shape)


class PickPlaceLoss(LossModule):
    """Grasp BCE plus the NCE place losses on ``xi_p`` and ``xi`` (paper §III-C, eq. 1).

    Args:
        training_graph: a TensorDict module (e.g. :func:`torchrl_pp.nets.make_training_graph`)
            reading the three windows and writing the grasp logits ``(B, P)``, the place
            logit ``(B, 1)`` and the merge logit ``(B, 1)``.
        grasp_weight, place_weight, merge_weight: term weights. Defaults: 1, 1, 2 (the paper
            doubles the final place reward); the authors' code used 1, 1, 4.
        match_weight: weight of ``loss_match``, the Window Match NN's term (ours), written when
            the graph writes the ``match_reward`` logit: the merge term's NCE on the same
            samples, labels and type weights.
        positive_weight: per-sample weight ``1 + positive_weight * C`` on the place and merge
            terms (authors' code: 3; 0 disables).
        nce_correction: subtract ``log p(i)`` from the place and merge logits (eq. 1).
        grasp_types: sample types whose grasp window trains the Grasp NN.
        place_type_weights, merge_type_weights: ``{SampleType: weight}`` multiplying a type's
            samples in the place / merge term (missing types: 1). Default place weight 0 for
            other hindsight, grasp jiggle and other grasp (all about the grasp/place match).
        log_types: write per-type diagnostics (``bce_place_<type>``, ``bce_merge_<type>``:
            unweighted mean BCE on the corrected logits, detached; ``xi_<type>``: mean
            ``sigmoid(z)`` of the merge logit). They do not start with ``loss`` on purpose:
            TorchRL trainers sum every ``loss*`` entry.

    Keys are set with :meth:`set_keys` (see :class:`_AcceptedKeys`).

    Returns (``forward``): a TensorDict with the differentiable ``loss_grasp``,
    ``loss_place``, ``loss_merge`` and, with a Window Match NN, ``loss_match`` (their sum is
    the objective: :meth:`total`) and detached diagnostics.

    Examples:
        >>> import math, torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_pp.objectives.loss import PickPlaceLoss
        >>> class Fixed(torch.nn.Module):  # a stand-in graph with fixed logits
        ...     def forward(self, w):
        ...         n = w.shape[0]
        ...         return torch.zeros(n, 4), torch.zeros(n, 1), torch.zeros(n, 1)
        >>> g = TensorDictModule(Fixed(), in_keys=["grasp_window"], out_keys=["grasp_reward", "place_reward", "merge_reward"])
        >>> loss = PickPlaceLoss(g, positive_weight=0.0)
        >>> td = TensorDict({"grasp_window": torch.zeros(2, 1, 32, 32), "grasp_label": torch.ones(2, 1),
        ...                  "contrastive_label": torch.ones(2, 1), "sample_type": torch.zeros(2, dtype=torch.long),
        ...                  "log_p": torch.zeros(2, 1), "primitive": torch.zeros(2, dtype=torch.long),
        ...                  "place_valid": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> round(float(loss(td)["loss_place"]), 4) == round(math.log(2), 4)
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (defaults from :mod:`torchrl_pp.keys`)."""

        grasp_reward: NestedKey = K.GRASP_REWARD
        place_reward: NestedKey = K.PLACE_REWARD
        merge_reward: NestedKey = K.MERGE_REWARD
        match_reward: NestedKey = K.MATCH_REWARD
        grasp_label: NestedKey = K.GRASP_LABEL
        contrastive_label: NestedKey = K.CONTRASTIVE_LABEL
        sample_type: NestedKey = K.SAMPLE_TYPE
        log_p: NestedKey = K.LOG_P
        primitive: NestedKey = K.PRIMITIVE
        place_valid: NestedKey = PLACE_VALID
        grasp_valid: NestedKey = K.GRASP_VALID

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        training_graph: TensorDictModuleBase,
        *,
        grasp_weight: float = 1.0,
        place_weight: float = 1.0,
        merge_weight: float = 2.0,
        match_weight: float = 1.0,
        positive_weight: float = 3.0,
        nce_correction: bool = True,
        grasp_types: Iterable[SampleType] = (SampleType.HINDSIGHT, SampleType.GRASP_ONLY),
        place_type_weights: Mapping[SampleType, float] | None = None,
        merge_type_weights: Mapping[SampleType, float] | None = None,
        log_types: bool = True,
    ):
        super().__init__()
        self.training_graph = training_graph
        self.grasp_weight = float(grasp_weight)
        self.place_weight = float(place_weight)
        self.merge_weight = float(merge_weight)
        self.match_weight = float(match_weight)
        self.positive_weight = float(positive_weight)
        self.nce_correction = bool(nce_correction)
        self.log_types = log_types
        n = len(SampleType)
        self.register_buffer("_grasp_types", torch.zeros(n, dtype=torch.bool))
        for t in grasp_types:
            self._grasp_types[int(t)] = True
        # xi_p sees no grasp: these types are about the grasp/place match, so Merge NN only
        ptw = ({SampleType.OTHER_HINDSIGHT: 0.0, SampleType.GRASP_JIGGLE: 0.0, SampleType.OTHER_GRASP: 0.0,
                SampleType.TURN_JIGGLE: 0.0}
               if place_type_weights is None
               else dict(place_type_weights))
        self.register_buffer("_place_type_w", torch.ones(n))
        self.register_buffer("_merge_type_w", torch.ones(n))
        for t, w in ptw.items():
            self._place_type_w[int(t)] = float(w)
        for t, w in dict(merge_type_weights or {}).items():
            self._merge_type_w[int(t)] = float(w)

    @staticmethod
    def total(loss_td: TensorDictBase) -> torch.Tensor:
        """The objective: the sum of the ``loss_*`` terms of :meth:`forward`'s output."""
        return sum(v for k, v in loss_td.items() if isinstance(k, str) and k.startswith("loss_"))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self) -> list[NestedKey]:
        tk = self.tensor_keys
        graph_in = list(getattr(self.training_graph, "in_keys", []))
        return graph_in + [tk.grasp_label, tk.contrastive_label, tk.sample_type, tk.log_p, tk.primitive,
                           tk.place_valid, tk.grasp_valid]

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_grasp", "loss_place", "loss_merge"]

    def corrected_logits(self, logits: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """The logits the contrastive BCE sees: ``z - log p(i)`` (or ``z`` without correction)."""
        if not self.nce_correction:
            return logits
        log_p = _req(tensordict, self.tensor_keys.log_p).to(logits.dtype).reshape(logits.shape)
        missing = torch.isnan(log_p)
        if bool(missing.any()):  # a transform without a fixed log_p: the type's share among the place-valid
            batch = type_log_p(_req(tensordict, self.tensor_keys.sample_type),
                               _req(tensordict, self.tensor_keys.place_valid)).to(logits.dtype).reshape(logits.shape)
            log_p = torch.where(missing, batch, log_p)
        return nce_logits(logits, log_p)

    def _nce_term(self, logits, label, weight, valid):
        """Weighted BCE mean over the valid samples (Keras-like: divided by their count)."""
        bce = F.binary_cross_entropy_with_logits(logits, label, reduction="none")
        w = weight * valid
        return (bce * w).sum() / valid.sum().clamp_min(1.0), bce

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tk = self.tensor_keys
        td = self.training_graph(tensordict.copy())
        stype = _col(_req(td, tk.sample_type)).long()
        label = _col(_req(td, tk.contrastive_label)).float()
        valid = _col(_req(td, tk.place_valid)).float()

        # grasp: logit of the executed primitive vs success
        glogits = _req(td, tk.grasp_reward)
        prim = _col(_req(td, tk.primitive)).long()
        gz = glogits.gather(-1, prim.unsqueeze(-1)).squeeze(-1)
        gmask = self._grasp_types[stype].float()
        gvalid = td.get(tk.grasp_valid, None)  # a refused action tried no grasp
        if gvalid is not None:
            gmask = gmask * _col(gvalid).float()
        gbce = F.binary_cross_entropy_with_logits(gz, _col(_req(td, tk.grasp_label)).float(), reduction="none")
        loss_grasp = (gbce * gmask).sum() / gmask.sum().clamp_min(1.0)

        # place (xi_p) and merge (xi): NCE with corrected logits, successful grasps only
        sample_w = 1.0 + self.positive_weight * label
        pz = _col(_req(td, tk.place_reward))
        mz = _col(_req(td, tk.merge_reward))
        py = self.corrected_logits(pz, td)
        my = self.corrected_logits(mz, td)
        loss_place, pbce = self._nce_term(py, label, sample_w * self._place_type_w[stype], valid)
        loss_merge, mbce = self._nce_term(my, label, sample_w * self._merge_type_w[stype], valid)
        match = td.get(tk.match_reward, None)
        if match is not None:  # the Window Match NN: the merge term on its own logit
            wz = _col(match)
            loss_match, wbce = self._nce_term(self.corrected_logits(wz, td), label,
                                              sample_w * self._merge_type_w[stype], valid)

        out = TensorDict(
            {
                "loss_grasp": self.grasp_weight * loss_grasp,
                "loss_place": self.place_weight * loss_place,
                "loss_merge": self.merge_weight * loss_merge,
            },
            batch_size=[],
        )
        if match is not None:
            out.set("loss_match", self.match_weight * loss_match)
        with torch.no_grad():
            out.set("grasp_accuracy", (((gz > 0).float() == _col(_req(td, tk.grasp_label)).float()).float() * gmask).sum()
                    / gmask.sum().clamp_min(1.0))
            v = valid > 0
            out.set("merge_accuracy", ((((mz > 0).float() == label) & v).float().sum() / v.float().sum().clamp_min(1.0)))
            out.set("place_valid_fraction", valid.mean())
            if self.log_types:
                for t in SampleType:
                    m = (stype == int(t)) & v
                    if not bool(m.any()):
                        continue
                    name = t.name.lower()
                    out.set(f"bce_place_{name}", pbce[m].mean())
                    out.set(f"bce_merge_{name}", mbce[m].mean())
                    out.set(f"xi_{name}", torch.sigmoid(mz[m]).mean())
                    if match is not None:
                        out.set(f"bce_match_{name}", wbce[m].mean())
        return out
