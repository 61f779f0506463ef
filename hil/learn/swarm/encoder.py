"""Peer encodings of the swarm observation (hil.learn.swarm.env) in torch: DeepSets, and the fixed-slot MLP.

`SwarmObsLayout` cuts a UAV's observation into its parts: the local block (rangers, speed, SINR history),
then per joint-state step (edge.policy.joint_state) the step_valid flag and own block, the peer slots
and the target slots.

`DeepSetsEncoder` is permutation invariant in the peers and in the targets and takes any number of
slots with the same weights, so one policy flies any N (Zaheer et al. 2017, "Deep Sets"): every filled
slot of the newest `set_history` steps is an element (its slot values without the mask, plus the step's
age in the history, 0 newest to 1 oldest), phi maps each element (one MLP for peers, one for targets),
the elements of a set are pooled by their masked mean and masked max (both 0 for an empty set), and rho
maps [local, every step's own block, peer pool, target pool] to the encoding. The default set_history
1 reads the peers of the newest step only (a slot carries the peer's relative velocity, its track's
uncertainty and age): the set MLPs are most of the training cost, and four steps cost four times one.

`FlatEncoder` is the fixed-slot layout: one MLP on the whole vector, whose input size fixes k_peers and
k_targets (the layout DeepSets is measured against).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import nn

from edge.policy.joint_state import OWN_AT, OWN_DIM, PEER_DIM, TARGET_DIM, JointStateSpec
from edge.policy.observation import N_RAYS
from hil.errors import ConfigError
from hil.learn.swarm.presets import SwarmPreset


@dataclass(frozen=True)
class SwarmObsLayout:
    """Where the parts of a UAV's observation are (env module docstring)."""

    local_dim: int
    spec: JointStateSpec

    @classmethod
    def of(cls, sp: SwarmPreset) -> SwarmObsLayout:
        return cls(local_dim=N_RAYS + 1 + sp.nav.radio_history, spec=sp.joint_spec)

    @property
    def dim(self) -> int:
        return self.local_dim + self.spec.history * self.spec.step_dim

    def split(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs [..., dim] -> local [..., local_dim], own [..., H * (1 + OWN_DIM)], peers [..., H, k,
        PEER_DIM], targets [..., H, kt, TARGET_DIM]."""
        s = self.spec
        if obs.shape[-1] != self.dim:
            raise ValueError(f"observation of size {obs.shape[-1]}: this layout has {self.dim}")
        lead = obs.shape[:-1]
        local = obs[..., : self.local_dim]
        joint = obs[..., self.local_dim :].reshape(*lead, s.history, s.step_dim)
        own = joint[..., : OWN_AT + OWN_DIM].reshape(*lead, -1)
        peers = joint[..., s.peers_at : s.targets_at].reshape(*lead, s.history, s.k_peers, PEER_DIM)
        targets = joint[..., s.targets_at :].reshape(*lead, s.history, s.k_targets, TARGET_DIM)
        return local, own, peers, targets


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


def pool(elements: torch.Tensor, mask: torch.Tensor, nonneg: bool = False) -> torch.Tensor:
    """Masked mean and max over the element axis (-2) of [..., E, F]: [..., 2F]; empty sets give 0.

    nonneg: the elements are >= 0 (a ReLU's outputs), so the masked max is the max of elements * mask
    (the same values: a masked-out 0 never exceeds a kept element, an empty set's max is 0; the same
    gradients, as a kept element can tie with a masked-out 0 only where its ReLU passes none) in two
    ops fewer per pool than the general form."""
    m = mask.unsqueeze(-1).to(elements.dtype)
    count = m.sum(dim=-2).clamp(min=1.0)
    if nonneg:
        kept = elements * m
        return torch.cat([kept.sum(dim=-2) / count, kept.amax(dim=-2)], dim=-1)
    mean = (elements * m).sum(dim=-2) / count
    very_low = torch.finfo(elements.dtype).min
    mx = torch.where(m > 0, elements, torch.full_like(elements, very_low)).amax(dim=-2)
    mx = torch.where(m.sum(dim=-2) > 0, mx, torch.zeros_like(mx))
    return torch.cat([mean, mx], dim=-1)


class DeepSetsEncoder(nn.Module):
    """Observation [..., dim] -> encoding [..., out_dim], invariant to peer and target order (module doc).

    The layout's history and local size fix the weights' shapes; k_peers and k_targets do not: the same
    encoder reads a layout with any slot counts of the same history (`with_layout`)."""

    def __init__(
        self, layout: SwarmObsLayout, hidden: int = 64, out_dim: int = 128, set_history: int = 1
    ) -> None:
        super().__init__()
        self.layout = layout
        self.out_dim = out_dim
        h = layout.spec.history
        if not 1 <= set_history <= h:
            raise ConfigError(f"set_history {set_history!r}: expected 1 to the joint history {h}")
        self.set_history = set_history
        self.phi_peer = _mlp([PEER_DIM - 1 + 1, hidden, hidden])
        self.phi_target = _mlp([TARGET_DIM - 1 + 1, hidden, hidden])
        self.rho = _mlp([layout.local_dim + h * (OWN_AT + OWN_DIM) + 4 * hidden, out_dim, out_dim])
        self._age_cache: tuple[tuple[int, torch.dtype], torch.Tensor] | None = None

    def with_layout(self, layout: SwarmObsLayout) -> DeepSetsEncoder:
        """Read observations of another layout (other slot counts) with these weights."""
        if layout.spec.history != self.layout.spec.history or layout.local_dim != self.layout.local_dim:
            raise ValueError(
                f"layout with history {layout.spec.history}, local {layout.local_dim}: this encoder was "
                f"built for history {self.layout.spec.history}, local {self.layout.local_dim}"
            )
        self.layout = layout
        return self

    def _ages(self, h: int, dtype: torch.dtype) -> torch.Tensor:
        """[set_history, 1, 1]: the ages of the newest set_history of h steps (0 newest, 1 oldest)."""
        key = (h, dtype)
        if self._age_cache is None or self._age_cache[0] != key:
            age = torch.linspace(1.0, 0.0, h, dtype=dtype)[h - self.set_history :].reshape(-1, 1, 1)
            self._age_cache = (key, age)
        return self._age_cache[1]

    def _elements(self, slots: torch.Tensor, phi: nn.Module) -> torch.Tensor:
        h = slots.shape[-3]
        slots = slots[..., h - self.set_history :, :, :]
        age = self._ages(h, slots.dtype).expand(*slots.shape[:-1], 1)
        feats = torch.cat([slots[..., 1:], age], dim=-1)
        mask = slots[..., 0] > 0.5
        e = phi(feats)  # ends in a ReLU: >= 0
        return pool(e.flatten(-3, -2), mask.flatten(-2, -1), nonneg=True)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        local, own, peers, targets = self.layout.split(obs)
        pp = self._elements(peers, self.phi_peer)
        tp = self._elements(targets, self.phi_target)
        out: torch.Tensor = self.rho(torch.cat([local, own, pp, tp], dim=-1))
        return out


class FlatEncoder(nn.Module):
    """The fixed-slot layout: one MLP on the whole observation (k_peers, k_targets fixed by its size)."""

    def __init__(self, layout: SwarmObsLayout, hidden: int = 128, out_dim: int = 128) -> None:
        super().__init__()
        self.layout = layout
        self.out_dim = out_dim
        self.net = _mlp([layout.dim, hidden, out_dim])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.shape[-1] != self.layout.dim:
            raise ValueError(f"observation of size {obs.shape[-1]}: this layout has {self.layout.dim}")
        out: torch.Tensor = self.net(obs)
        return out


ENCODERS = ("deepsets", "flat")


def make_encoder(kind: str, sp: SwarmPreset, hidden: int, out_dim: int) -> DeepSetsEncoder | FlatEncoder:
    """The encoder called `kind` (ENCODERS) for the preset's observation layout."""
    layout = SwarmObsLayout.of(sp)
    if kind == "deepsets":
        return DeepSetsEncoder(layout, hidden, out_dim)
    if kind == "flat":
        return FlatEncoder(layout, hidden, out_dim)
    raise ConfigError(f"unknown encoder {kind!r} (known: {', '.join(ENCODERS)})")
