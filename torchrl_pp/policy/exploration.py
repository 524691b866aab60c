"""Exploration for self-supervised collection (paper §III-E): bootstrap, epsilon-sample, epsilon-greedy.

* **Bootstrap**: grasps come from a given grasping policy (the oracle's grasp-only mode or
  random) and places are uniformly random inside the place bin, so the first data covers
  the action space before any model exists.
* **epsilon-sample**: with probability epsilon the model's N x N proposals are selected
  uniformly at random, otherwise sampled ∝ psi * xi; epsilon decays over actions.
* **epsilon-greedy**: at the end of training, random with probability epsilon, otherwise
  the greedy argmax psi * xi.

:class:`PickPlaceExploration` is a policy module with a ``step(frames)`` like TorchRL's
``EGreedyModule``; its schedule state lives in buffers, so a collector's weight sync carries
it to worker processes and a checkpoint restores it.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K


class RandomPickPlacePolicy(TensorDictModuleBase):
    """Uniformly random grasp and place poses inside the bins; z from the heightmaps.

    Args:
        primitives: number of grasp primitives to draw the index from.
        margin: metres kept free between a pose and the bin wall.
        grasp_from: optional keys ``(pose_key, primitive_key)`` of a grasp proposed by
            another policy (e.g. the env's oracle grasp); when present in the input they
            replace the random grasp, which gives the paper's "given grasping policy".
        grasp_from_share: share of actions that take the ``grasp_from`` grasp; the others
            grasp at random. Below 1, the data holds failed grasps too, without which the
            Grasp NN cannot learn where grasps fail.
        seed: seed of the module's own generator.
        info_keys: diagnostic keys the model policy writes (``psi``, ...): written here as
            NaN, so a collector sees the same keys from the first action to the last.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> pol = RandomPickPlacePolicy()
        >>> td = TensorDict({"grasp_image": torch.zeros(1, 110, 110), "place_image": torch.zeros(1, 110, 110)}, [])
        >>> pol(td)["action", "place_pose"].shape
        torch.Size([4])
    """

    def __init__(self, *, primitives: int = 4, margin: float = 0.045, grasp_from=None, grasp_from_share: float = 1.0,
                 seed: int = 0, info_keys=()):
        super().__init__()
        self.primitives, self.margin, self.grasp_from = primitives, margin, grasp_from
        self.grasp_from_share = float(grasp_from_share)
        self.info_keys = tuple(info_keys)
        self.in_keys = [K.GRASP_IMAGE, K.PLACE_IMAGE] + (list(grasp_from) if grasp_from else [])
        self.out_keys = [K.GRASP_POSE, K.GRASP_PRIMITIVE, K.PLACE_POSE] + list(self.info_keys)
        self.generator = torch.Generator().manual_seed(seed)

    def _poses(self, n: int) -> torch.Tensor:
        half = geo.BIN_HALF_SIZE - self.margin
        xy = (torch.rand(n, 2, generator=self.generator) * 2 - 1) * half
        theta = (torch.rand(n, 1, generator=self.generator) - 0.5) * math.pi
        return torch.cat([xy, theta], -1)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        flat = td.reshape(-1)
        n = flat.shape[0]
        g, p = self._poses(n), self._poses(n)
        gz = geo.grasp_height(flat[K.GRASP_IMAGE].float(), g)
        pz = geo.place_height(flat[K.PLACE_IMAGE].float(), p)
        grasp = torch.stack([g[:, 0], g[:, 1], gz, g[:, 2]], -1)
        prim = torch.randint(self.primitives, (n,), generator=self.generator)
        if self.grasp_from and self.grasp_from[0] in flat.keys(include_nested=True):
            given = torch.rand(n, generator=self.generator) < self.grasp_from_share
            grasp = torch.where(given[:, None], flat[self.grasp_from[0]].float(), grasp)
            prim = torch.where(given, flat[self.grasp_from[1]].long().reshape(n), prim)
        flat.set(K.GRASP_POSE, grasp)
        flat.set(K.GRASP_PRIMITIVE, prim)
        flat.set(K.PLACE_POSE, torch.stack([p[:, 0], p[:, 1], pz, p[:, 2]], -1))
        for key in self.info_keys:
            flat.set(key, torch.full((n, 1), float("nan")))
        out = flat.reshape(td.shape)
        td.update(out.select(*self.out_keys))
        return td


class PickPlaceExploration(TensorDictModuleBase):
    """Bootstrap, then epsilon-sample with a linearly decaying epsilon, then epsilon-greedy.

    Args:
        model_policy: the inference policy (:class:`torchrl_pp.policy.inference.PickPlacePolicy`);
            it must have a ``selection`` attribute taking ``"random"``, ``"sample"`` or
            ``"greedy"``.
        bootstrap_policy: used for the first ``bootstrap_actions`` actions.
        bootstrap_actions: length of the bootstrap phase.
        eps_start: epsilon right after the bootstrap.
        eps_end: final epsilon.
        eps_decay_actions: actions over which epsilon decays linearly from start to end.
        greedy_after: from this many actions on, the non-random choice is greedy
            (epsilon-greedy) instead of sampled; 0 never switches.
        seed: seed of the epsilon draws.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> boot = RandomPickPlacePolicy()
        >>> expl = PickPlaceExploration(boot, boot, bootstrap_actions=10)
        >>> expl.step(5); expl.phase
        'bootstrap'
        >>> expl.step(10); expl.phase
        'eps-sample'
    """

    def __init__(self, model_policy, bootstrap_policy, *, bootstrap_actions: int = 0, eps_start: float = 0.8,
                 eps_end: float = 0.1, eps_decay_actions: int = 1000, greedy_after: int = 0, seed: int = 0):
        super().__init__()
        self.model_policy, self.bootstrap_policy = model_policy, bootstrap_policy
        self.in_keys = sorted(set(model_policy.in_keys) | set(bootstrap_policy.in_keys), key=str)
        self.out_keys = list(bootstrap_policy.out_keys)
        self.bootstrap_actions, self.greedy_after = int(bootstrap_actions), int(greedy_after)
        self.eps_start, self.eps_end, self.eps_decay_actions = eps_start, eps_end, max(1, int(eps_decay_actions))
        # Buffers: weight sync carries them to collector workers; checkpoints restore them.
        self.register_buffer("actions", torch.zeros((), dtype=torch.int64))
        self.register_buffer("eps", torch.tensor(float(eps_start)))
        self.generator = torch.Generator().manual_seed(seed)

    @property
    def phase(self) -> str:
        a = int(self.actions)
        if a < self.bootstrap_actions:
            return "bootstrap"
        if self.greedy_after and a >= self.greedy_after:
            return "eps-greedy"
        return "eps-sample"

    def step(self, frames: int = 1) -> None:
        """Advance the schedule by ``frames`` collected actions."""
        self.actions += int(frames)
        t = min(1.0, max(0, int(self.actions) - self.bootstrap_actions) / self.eps_decay_actions)
        self.eps.fill_(self.eps_start + (self.eps_end - self.eps_start) * t)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        phase = self.phase
        if phase == "bootstrap":
            return self.bootstrap_policy(td)
        explore = bool(torch.rand((), generator=self.generator) < self.eps)
        self.model_policy.selection = "random" if explore else ("greedy" if phase == "eps-greedy" else "sample")
        return self.model_policy(td)
