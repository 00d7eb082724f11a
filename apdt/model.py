"""The sequence model of APDT and DT in one file, to be read top to bottom.

`DecisionModel` reads a `Window` of W slots (apdt/windows.py) and predicts an action for every slot from
the transformer's output at that slot's state token (the action token comes after it, so a slot's own
action is never seen). Its settings say what a slot is made of:

- APDT: four tokens (R-hat, C-hat, s, a), each kind with its own embedding. The state token is the
  attention pooling of the present users' (x, y, AoI) with the UAV position as the query (plus an
  embedding of the UAV position), so it has the same width for any number of users. A K-slot prompt
  of demonstration tokens, embedded by a second set of layers, is prepended.
- DT: three tokens (R-hat, s, a); the state is the zero-padded flat vector (UAV, K_max user rows).
- The ablations switch one of APDT's parts off: no prompt, no cost-to-go token, or the flat state in
  place of the pooling.

The user component a3 comes from one of two heads (config field `user_head`):
- "scalar", the paper as written: a3 is the third output of the tanh action head and selects a row
  linearly (row i = floor((a3 + 1)/2 K)).
- "pointer", this suite's extension: a score per present row from the row's own (x, y, AoI) against a
  query from the state token; a3 is the weights' mean of the rows' bin centres (what the action MSE
  trains), and acting may take the top row instead (`pointer_act`). A pooled, order-invariant state
  cannot say which row holds which user; the pointer makes the choice where the rows are.

This suite's representation extension (`state_encoder = "set"` with `user_head = "relative"`, the rows
`dt-ext` and `apdt-ext`) swaps both ends for apdt/extension.py's: the state token is a `SetEncoder` over
each user's `set_features`, and the action is read by a `RelativeHead` from the state token's output and
the users' encodings, trained by `relative_loss` instead of the action MSE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from apdt.env.actions import row_centre
from apdt.extension import RelativeHead, RelativeMove, SetEncoder, present_rows
from apdt.features import GLOBAL_FEATURES, set_features
from apdt.transformer import CausalTransformer, TransformerConfig
from apdt.windows import Window

USER_HEADS = ("scalar", "pointer")
STATE_ENCODERS = ("pooling", "flat")
EXTENSION = ("set", "relative")
"""The extension's state encoder and user head, which go together."""


@dataclass
class ModelOutput:
    """What a forward pass gives its callers."""

    actions: torch.Tensor               # (B, W, 3) in [-1, 1]: the prediction the action MSE trains
    row_logp: torch.Tensor | None       # (B, W, K_max) pointer head's log-weights, -inf at absent rows
    pooling: torch.Tensor | None        # (B, W, K_max) APDT's pooling weights, 0 at absent rows (detached)
    relative: RelativeMove | None = None  # the extension's head: what `relative_loss` trains (B, W, K)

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


def slot_tokens(cost_token: bool) -> tuple[str, ...]:
    """The tokens of one slot, in sequence order: APDT's (R-hat, C-hat, s, a), or (R-hat, s, a)."""
    return ("return", "cost", "state", "action") if cost_token else ("return", "state", "action")


class SlotEmbedding(nn.Module):
    """One slot -> its tokens (`slot_tokens`), each plus the slot's timestep embedding. The state is
    either the pooled users plus an embedding of the UAV position, or the zero-padded flat vector."""

    def __init__(self, d_model: int, state_dim: int, pooled: bool, cost_token: bool, horizon: int) -> None:
        super().__init__()
        self.rtg = nn.Linear(1, d_model)
        self.ctg = nn.Linear(1, d_model) if cost_token else None
        self.state = nn.Linear(state_dim, d_model)
        self.uav = nn.Linear(2, d_model) if pooled else None
        self.action = nn.Linear(3, d_model)
        self.time = nn.Embedding(horizon + 1, d_model)

    def forward(self, w: Window, state: torch.Tensor) -> torch.Tensor:
        """state (B, W, state_dim) -> tokens (B, n W, d) for n tokens per slot."""
        t = self.time(w.timesteps)
        state = self.state(state) if self.uav is None else self.state(state) + self.uav(w.uav)
        tokens = [self.rtg(w.rtg[..., None])]
        if self.ctg is not None:
            tokens.append(self.ctg(w.ctg[..., None]))
        tokens += [state, self.action(w.actions)]
        return torch.stack([x + t for x in tokens], dim=2).flatten(1, 2)  # (B, W, n, d) -> (B, n W, d)


class DecisionModel(nn.Module):
    """APDT (pooling, cost token, prompt) and DT (flat state, no cost token, no prompt) are two settings
    of this one model; the ablations are the settings in between."""

    def __init__(self, *, d_model: int, d_k: int, user_head: str, state_encoder: str, cost_token: bool,
                 prompt: bool, flat_dim: int, horizon: int, transformer: TransformerConfig,
                 list_in_view: bool = False) -> None:
        super().__init__()
        if (state_encoder, user_head).count("set") + (state_encoder, user_head).count("relative") == 1:
            raise ValueError(f"state_encoder={state_encoder!r}, user_head={user_head!r}: the extension's "
                             f"{' and '.join(map(repr, EXTENSION))} go together")
        if list_in_view and state_encoder != "set":
            raise ValueError("list_in_view: only with the extension's set encoder (representation = "
                             "'extension')")
        self.list_in_view = list_in_view
        pooled = state_encoder == "pooling"
        self.tokens = slot_tokens(cost_token)
        self.pool = UserPooling(d_k) if pooled else None
        own = GLOBAL_FEATURES + (flat_dim if list_in_view else 0)
        self.set_encoder = SetEncoder(own, d_model) if state_encoder == "set" else None
        state_dim = d_k if pooled else d_model if self.set_encoder is not None else flat_dim
        self.embed = SlotEmbedding(d_model, state_dim, pooled, cost_token, horizon)
        self.embed_prompt = SlotEmbedding(d_model, state_dim, pooled, cost_token, horizon) if prompt else None
        self.ln = nn.LayerNorm(d_model)
        self.transformer = CausalTransformer(transformer)
        self.user_head = (RelativeHead(d_model, d_model, d_model) if user_head == "relative"
                          else make_user_head(user_head, d_model, d_k))

    def encode_state(self, w: Window) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The state input of each slot (B, W, d_k, d_model or 2 + 3 K_max) and the pooling weights
        (B, W, K_max)."""
        if self.set_encoder is not None:
            return self.encode_users(w)[2], None
        if self.pool is None:
            return torch.cat([w.uav, w.users.flatten(2)], dim=2), None  # the zero-padded flat state
        return self.pool(w.uav, w.users, w.mask)

    def encode_users(self, w: Window) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The extension's view of each slot, cut to the rows anyone is present in: per-user features
        (B, W, K, USER_FEATURES), their encodings (B, W, K, d_model), the state (B, W, d_model) and the
        mask (B, W, K)."""
        k = present_rows(w.mask)
        mask = w.mask[..., :k]
        per, own = set_features(w.uav, w.users[..., :k, :], mask, max_users=w.users.shape[-2])
        if self.list_in_view:  # the paper's flat state beside the slot's own features
            own = torch.cat([own, w.uav, w.users.flatten(-2)], -1)
        encoded, state = self.set_encoder(per, own, mask)
        return per, encoded, state, mask

    def prompt_tokens(self, prompt: Window) -> torch.Tensor:
        """(B, n K, d): a prompt's tokens. An episode keeps its prompt, so acting embeds it once and
        passes the tokens to every slot's `forward`."""
        return self.embed_prompt(prompt, self.encode_state(prompt)[0])

    def forward(self, window: Window, prompt: Window | None = None,
                prompt_tokens: torch.Tensor | None = None) -> ModelOutput:
        """`prompt` (B, K slots, never padded), or its `prompt_tokens`, is read only by a model built
        with a prompt."""
        n = len(self.tokens)
        if self.set_encoder is not None:
            per, encoded, state, mask = self.encode_users(window)
            pooling = None
        else:
            state, pooling = self.encode_state(window)
        tokens = self.embed(window, state)                                  # (B, n W, d)
        padding = window.padding.repeat_interleave(n, dim=1)                # (B, n W)
        if prompt is not None and prompt_tokens is not None:
            raise ValueError("DecisionModel: pass a prompt or its prompt_tokens, not both")
        if self.embed_prompt is not None and prompt is not None:
            prompt_tokens = self.prompt_tokens(prompt)                      # (B, n K, d)
        if self.embed_prompt is not None and prompt_tokens is not None:
            tokens = torch.cat([prompt_tokens, tokens], dim=1)
            padding = torch.cat([torch.zeros(prompt_tokens.shape[:2], dtype=torch.bool), padding], 1)
        hidden = self.transformer(self.ln(tokens), padding)                 # (B, n (K +) W, d)
        slots = hidden[:, -window.rtg.shape[1] * n:].unflatten(1, (-1, n))  # (B, W, n, d)
        at_state = slots[:, :, self.tokens.index("state")]
        if self.set_encoder is not None:
            move = self.user_head(at_state, encoded, per, mask)
            return ModelOutput(move.actions(mask), None, None, move)
        actions, row_logp = self.user_head(at_state, window.users, window.mask)
        return ModelOutput(actions, row_logp, None if pooling is None else pooling.detach())
