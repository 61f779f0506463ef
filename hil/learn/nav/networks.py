"""The recurrent networks of Layered-RSAC and plain RSAC, shared by every training entry point.

All read the history as the sequence x_t = [observation_t, action_{t-1}] (a_{-1} = 0) through one LSTM
layer; an MLP head follows. The actor's head gives the mean and log-std of a Gaussian over u, and the
action is tanh(u) (eq. 11's "sampling after adding noise"). A critic's head reads the LSTM output at
step t with the action a_t. The selector (Integrated network) gives two logits (0 evade, 1 approach) and
its critic two Q values.

An actor or selector may read the observation part of x through an encoder first (`encoder`, any module
with an `out_dim`: the swarm's DeepSets peer encoding): its LSTM then reads [encoder(obs_t), a_{t-1}].
A critic also answers `seq_features(batch, steps)` / `qs_seq(batch, steps)`: the features (or both Q
values) of the first `steps` inputs of a replayed batch, the form rsac.py's updates call, so a critic that
reads other parts of the batch (the swarm's centralised team critic) drops in.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Protocol

import torch
from torch import nn

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


State = tuple[torch.Tensor, torch.Tensor]


class RecurrentBody(nn.Module):
    """LSTM over [B, T, in_dim] then an MLP to out_dim; carries (h, c) of shape [1, B, hidden].

    With an `encoder`, x is [obs, tail] with `raw_tail` trailing elements (the previous action) passed
    as they are: the LSTM reads [encoder(obs), tail] (module docstring)."""

    def __init__(
        self,
        in_dim: int,
        hidden: int,
        head: list[int],
        out_dim: int,
        head_in_extra: int = 0,
        encoder: nn.Module | None = None,
        raw_tail: int = 0,
    ) -> None:
        super().__init__()
        self.hidden = hidden
        if encoder is not None and raw_tail < 1:
            raise ValueError(f"raw_tail {raw_tail}: an encoder needs the trailing action elements (>= 1)")
        self.encoder = encoder
        self.raw_tail = raw_tail
        lstm_in = in_dim if encoder is None else int(getattr(encoder, "out_dim")) + raw_tail  # noqa: B009
        self.lstm = nn.LSTM(lstm_in, hidden, batch_first=True)
        self.head = mlp([hidden + head_in_extra, *head, out_dim])
        self.head_sizes = list(head)

    def features(
        self, x: torch.Tensor, state: State | None = None, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, State]:
        """LSTM outputs [B, T, hidden] and the final state. With an encoder and `rows` ([B, T] bool, the
        steps whose outputs are read), the encoder runs only on each sequence's steps up to its last
        row and the LSTM reads zeros after them: the LSTM is causal, so the outputs at rows (and every
        step before a row) are the ones without `rows`; later steps and the final state differ."""
        if self.encoder is not None:
            t = self.raw_tail
            obs = x[..., :-t]
            if rows is None:
                enc = self.encoder(obs)
            else:
                upto = rows.flip(-1).cummax(-1).values.flip(-1)  # at or before each sequence's last row
                part = self.encoder(obs[upto])
                enc = part.new_zeros(*upto.shape, part.shape[-1]).index_put((upto,), part)
            x = torch.cat([enc, x[..., -t:]], dim=-1)
        out, (h, c) = self.lstm(x, state)
        return out, (h, c)

    def zero_state(self, batch: int) -> State:
        z = torch.zeros(1, batch, self.hidden)
        return z, z.clone()

    def head_on(self, feats: torch.Tensor, rows: torch.Tensor | None) -> torch.Tensor:
        """The head over feats [B, T, F]; with `rows` ([B, T] bool) only on those steps, zeros elsewhere
        (the updates read a trained window's steps only: the head's cost is in rows, not in steps)."""
        if rows is None:
            out: torch.Tensor = self.head(feats)
            return out
        picked: torch.Tensor = self.head(feats[rows])
        return picked.new_zeros(*rows.shape, picked.shape[-1]).index_put((rows,), picked)


class Actor(RecurrentBody):
    """pi_theta(a | h_t): Gaussian over u, a = tanh(u)."""

    def __init__(
        self, in_dim: int, act_dim: int, hidden: int, head: list[int], encoder: nn.Module | None = None
    ) -> None:
        super().__init__(
            in_dim, hidden, head, 2 * act_dim, encoder=encoder, raw_tail=act_dim if encoder else 0
        )
        self.act_dim = act_dim

    def dist(
        self, x: torch.Tensor, state: State | None = None, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, State]:
        """Mean and log-std of u over the sequence [B, T, act_dim], and the final state; with `rows`
        ([B, T] bool) the head runs on those steps only and the others read mean 0, log-std 0 (an
        encoder on the steps up to each sequence's last row: features)."""
        feats, st = self.features(x, state, rows)
        out = self.head_on(feats, rows)
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
        return mean, torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX), st


def squashed_sample(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    rows: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised a = tanh(u), u ~ N(mean, std^2), and log pi(a) with the tanh correction. With
    `rows` (bool over mean's leading axes) only on those rows ([rows, act]): the noise is still drawn
    for every row, so the random stream and each kept row's sample are the ones without `rows`.
    `noise`: the standard normal draws of mean's shape, drawn beforehand (None: drawn here)."""
    if noise is None:
        noise = torch.randn_like(mean)
    if rows is not None:
        mean, log_std, noise = mean[rows], log_std[rows], noise[rows]
    std = log_std.exp()
    u = mean + std * noise
    return squash_log_prob(u, mean, log_std)


def squash_log_prob(
    u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(u) and log pi(a) = sum log N(u; mean, std) - log(1 - tanh(u)^2) (stable form)."""
    logp = (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    logp = logp - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), logp


class Critic(RecurrentBody):
    """Q_phi(h_t, a_t): the LSTM reads the history, the head reads [lstm_t, a_t]."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int, head: list[int]) -> None:
        super().__init__(in_dim, hidden, head, 1, head_in_extra=act_dim)

    def seq_features(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        """The LSTM outputs over the first `steps` inputs of a replayed batch's x."""
        return self.features(b["x"][:, :steps])[0]

    def q(self, feats: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.head(torch.cat([feats, action], dim=-1))
        return out.squeeze(-1)


class Selector(RecurrentBody):
    """The Integrated network's policy: logits over {0 evade, 1 approach} from h_t."""

    def __init__(
        self, in_dim: int, hidden: int, head: list[int], encoder: nn.Module | None = None, raw_tail: int = 0
    ) -> None:
        super().__init__(in_dim, hidden, head, 2, encoder=encoder, raw_tail=raw_tail)

    def logits(
        self, x: torch.Tensor, state: State | None = None, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, State]:
        """Logits [B, T, 2] and the final state; with `rows` only on those steps (zeros elsewhere; an
        encoder on the steps up to each sequence's last row: features)."""
        feats, st = self.features(x, state, rows)
        return self.head_on(feats, rows), st


class ChoiceCritic(RecurrentBody):
    """Q(h_t, k) for both choices k at once."""

    def __init__(self, in_dim: int, hidden: int, head: list[int]) -> None:
        super().__init__(in_dim, hidden, head, 2)

    def qs(self, x: torch.Tensor) -> torch.Tensor:
        feats, _ = self.features(x)
        out: torch.Tensor = self.head(feats)
        return out

    def qs_seq(self, b: dict[str, torch.Tensor], steps: int) -> torch.Tensor:
        """Both Q values over the first `steps` inputs of a replayed batch's x."""
        return self.qs(b["x"][:, :steps])

    def qs_rows(self, b: dict[str, torch.Tensor], steps: int, rows: torch.Tensor) -> torch.Tensor:
        """qs_seq(b, steps)[rows] ([rows, 2]) with the head run on those steps only."""
        feats, _ = self.features(b["x"][:, :steps])
        out: torch.Tensor = self.head(feats[rows])
        return out


class Parametrised(Protocol):
    def parameters(self, recurse: bool = True) -> Iterator[nn.Parameter]: ...


def polyak(target: Parametrised, source: Parametrised, tau: float) -> None:
    """phi' <- (1 - tau) phi' + tau phi: the slowly updated target networks (one multi-tensor call per
    operation; each tensor's arithmetic is the per-tensor mul_ then add_)."""
    tps: list[torch.Tensor] = list(target.parameters())
    sps: list[torch.Tensor] = list(source.parameters())
    if len(tps) != len(sps):
        raise ValueError(f"polyak: target has {len(tps)} parameters, source {len(sps)}")
    with torch.no_grad():
        torch._foreach_mul_(tps, 1.0 - tau)
        torch._foreach_add_(tps, sps, alpha=tau)
