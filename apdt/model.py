"""The sequence models of APDT and DT in one file, to be read top to bottom.

Both read a `Window` of W slots (apdt/windows.py) and predict an action for every slot from the
transformer's output at that slot's state token (the action token comes after it, so a slot's own
action is never seen). They differ in what a slot is made of:

- APDT: four tokens (R-hat, C-hat, s, a), each kind with its own embedding. The state token is the
  attention pooling of the present users' (x, y, AoI) with the UAV position as the query (plus an
  embedding of the UAV position), so it has the same width for any number of users. A K-slot prompt
  of demonstration tokens, embedded by a second set of layers, is prepended.
- DT: three tokens (R-hat, s, a); the state is the zero-padded flat vector (UAV, K_max user rows).

The user component a3 comes from one of two heads (config field `user_head`):
- "scalar", the paper as written: a3 is the third output of the tanh action head and selects a row
  linearly (row i = floor((a3 + 1)/2 K)).
- "pointer", this suite's extension: a score per present row from the row's own (x, y, AoI) against a
  query from the state token; a3 is the weights' mean of the rows' bin centres (what the action MSE
  trains), and acting may take the top row instead (`pointer_act`). A pooled, order-invariant state
  cannot say which row holds which user; the pointer makes the choice where the rows are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from apdt.env.actions import row_centre
from apdt.transformer import CausalTransformer, TransformerConfig
from apdt.windows import Window

APDT_TOKENS = ("return", "cost", "state", "action")
"""The tokens of one APDT slot, in sequence order."""
DT_TOKENS = ("return", "state", "action")
"""The tokens of one DT slot, in sequence order."""
USER_HEADS = ("scalar", "pointer")


@dataclass
class ModelOutput:
    """What a forward pass gives its callers."""

    actions: torch.Tensor               # (B, W, 3) in [-1, 1]: the prediction the action MSE trains
    row_logp: torch.Tensor | None       # (B, W, K_max) pointer head's log-weights, -inf at absent rows
    pooling: torch.Tensor | None        # (B, W, K_max) APDT's pooling weights, 0 at absent rows (detached)

    def to_act(self, mask: torch.Tensor, argmax: bool) -> torch.Tensor:
        """(B, W, 3) actions to take: the prediction, except that with a pointer head and `argmax` a3 is
        the bin centre of the most weighted row (nobody present: a3 stays 0)."""
        if self.row_logp is None or not argmax:
            return self.actions
        a3 = bin_centres(mask).gather(-1, self.row_logp.argmax(-1, keepdim=True))
        return torch.cat([self.actions[..., :2], a3], dim=-1)


def bin_centres(mask: torch.Tensor) -> torch.Tensor:
    """(..., K_max): the a3 that selects each present row (its bin centre), zero at absent rows."""
    count = mask.sum(-1, keepdim=True).clamp(min=1).float()
    rows = torch.arange(mask.shape[-1], dtype=torch.float32)
    return torch.where(mask, row_centre(rows, count), 0.0)


class UserPooling(nn.Module):
    """w = softmax_u((W_Q q)^T (W_K x_u) / sqrt(d_k)) over present users u; pooled = sum_u w_u W_V x_u."""

    def __init__(self, d_k: int) -> None:
        super().__init__()
        self.w_q = nn.Linear(2, d_k, bias=False)   # the UAV position is the query
        self.w_k = nn.Linear(3, d_k, bias=False)   # each user's (x, y, AoI) is a key ...
        self.w_v = nn.Linear(3, d_k, bias=False)   # ... and a value
        self.scale = 1.0 / math.sqrt(d_k)

    def forward(self, uav: torch.Tensor, users: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """uav (..., 2), users (..., K_max, 3), mask (..., K_max) -> pooled (..., d_k), weights (..., K)."""
        scores = torch.einsum("...d,...kd->...k", self.w_q(uav), self.w_k(users)) * self.scale
        scores = scores.masked_fill(~mask, float("-inf"))
        weights = torch.softmax(scores, dim=-1).nan_to_num(0.0)  # nobody present: all zero
        return torch.einsum("...k,...kd->...d", weights, self.w_v(users)), weights


class ScalarUserHead(nn.Module):
    """The paper's action head: (a1, a2, a3) = tanh(W h) at the state token."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.head = nn.Linear(d_model, 3)

    def forward(self, state: torch.Tensor, users: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, None]:
        """state (B, W, d) -> actions (B, W, 3), no row weights."""
        return torch.tanh(self.head(state)), None


class PointerUserHead(nn.Module):
    """(a1, a2) = tanh(W h); a3 from scores (W_q h)^T (W_k x_u) / sqrt(d_k) over the present rows. The
    scores depend on what a row holds, not on where it is (no per-row parameters)."""

    def __init__(self, d_model: int, d_k: int) -> None:
        super().__init__()
        self.head = nn.Linear(d_model, 2)
        self.w_q = nn.Linear(d_model, d_k)
        self.w_k = nn.Linear(3, d_k)
        self.scale = 1.0 / math.sqrt(d_k)

    def forward(self, state: torch.Tensor, users: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """state (B, W, d), users (B, W, K_max, 3) -> actions (B, W, 3), row log-weights (B, W, K_max)."""
        scores = torch.einsum("bwd,bwkd->bwk", self.w_q(state), self.w_k(users)) * self.scale
        log_w = torch.log_softmax(scores.masked_fill(~mask, float("-inf")), dim=-1)
        log_w = torch.where(mask, log_w, float("-inf"))  # absent rows weigh exactly 0 (also if none present)
        a3 = (log_w.exp() * bin_centres(mask)).sum(-1, keepdim=True)
        return torch.cat([torch.tanh(self.head(state)), a3], dim=-1), log_w


def make_user_head(kind: str, d_model: int, d_k: int) -> nn.Module:
    if kind == "pointer":
        return PointerUserHead(d_model, d_k)
    return ScalarUserHead(d_model)


class SlotEmbedding(nn.Module):
    """One APDT slot -> its 4 tokens (APDT_TOKENS), each plus the slot's timestep embedding."""

    def __init__(self, d_model: int, d_k: int, horizon: int) -> None:
        super().__init__()
        self.rtg, self.ctg = nn.Linear(1, d_model), nn.Linear(1, d_model)
        self.state, self.uav = nn.Linear(d_k, d_model), nn.Linear(2, d_model)
        self.action = nn.Linear(3, d_model)
        self.time = nn.Embedding(horizon + 1, d_model)

    def forward(self, w: Window, pooled: torch.Tensor) -> torch.Tensor:
        """pooled (B, W, d_k) -> tokens (B, 4 W, d)."""
        t = self.time(w.timesteps)
        tokens = [self.rtg(w.rtg[..., None]), self.ctg(w.ctg[..., None]),
                  self.state(pooled) + self.uav(w.uav), self.action(w.actions)]
        return torch.stack([x + t for x in tokens], dim=2).flatten(1, 2)  # (B, W, 4, d) -> (B, 4 W, d)


class APDTModel(nn.Module):
    def __init__(self, d_model: int, d_k: int, head: str, transformer: TransformerConfig, horizon: int
                 ) -> None:
        super().__init__()
        self.pool = UserPooling(d_k)
        self.embed = SlotEmbedding(d_model, d_k, horizon)
        self.embed_prompt = SlotEmbedding(d_model, d_k, horizon)
        self.ln = nn.LayerNorm(d_model)
        self.transformer = CausalTransformer(transformer)
        self.user_head = make_user_head(head, d_model, d_k)

    def forward(self, window: Window, prompt: Window | None = None) -> ModelOutput:
        n = len(APDT_TOKENS)
        pooled, weights = self.pool(window.uav, window.users, window.mask)  # (B, W, d_k), (B, W, K_max)
        tokens = self.embed(window, pooled)                                 # (B, 4 W, d)
        padding = window.padding.repeat_interleave(n, dim=1)                # (B, 4 W)
        if prompt is not None:                                              # prompt: K slots, never padded
            prompt_pooled = self.pool(prompt.uav, prompt.users, prompt.mask)[0]
            prompt_tokens = self.embed_prompt(prompt, prompt_pooled)        # (B, 4 K, d)
            tokens = torch.cat([prompt_tokens, tokens], dim=1)
            padding = torch.cat([torch.zeros(prompt_tokens.shape[:2], dtype=torch.bool), padding], 1)
        hidden = self.transformer(self.ln(tokens), padding)                 # (B, 4 (K +) W, d)
        slots = hidden[:, -window.rtg.shape[1] * n:].unflatten(1, (-1, n))  # (B, W, 4, d)
        state = slots[:, :, APDT_TOKENS.index("state")]                     # (B, W, d)
        actions, row_logp = self.user_head(state, window.users, window.mask)
        return ModelOutput(actions, row_logp, weights.detach())


class DTModel(nn.Module):
    def __init__(self, obs_dim: int, d_model: int, d_k: int, head: str, transformer: TransformerConfig,
                 horizon: int) -> None:
        super().__init__()
        self.rtg = nn.Linear(1, d_model)
        self.state = nn.Linear(obs_dim, d_model)
        self.action = nn.Linear(3, d_model)
        self.time = nn.Embedding(horizon + 1, d_model)
        self.ln = nn.LayerNorm(d_model)
        self.transformer = CausalTransformer(transformer)
        self.user_head = make_user_head(head, d_model, d_k)

    def forward(self, window: Window, prompt: Window | None = None) -> ModelOutput:
        """DT has no prompt; `prompt` is accepted so that both models are called alike."""
        n = len(DT_TOKENS)
        flat = torch.cat([window.uav, window.users.flatten(2)], dim=2)     # (B, W, 2 + 3 K_max)
        t = self.time(window.timesteps)                                     # (B, W, d)
        tokens = torch.stack([self.rtg(window.rtg[..., None]) + t, self.state(flat) + t,
                              self.action(window.actions) + t], dim=2).flatten(1, 2)  # (B, 3 W, d)
        hidden = self.transformer(self.ln(tokens), window.padding.repeat_interleave(n, dim=1))
        state = hidden.unflatten(1, (-1, n))[:, :, DT_TOKENS.index("state")]  # (B, W, d)
        actions, row_logp = self.user_head(state, window.users, window.mask)
        return ModelOutput(actions, row_logp, None)
