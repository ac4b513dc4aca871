"""Sequence helpers for replaying (T, B) rollouts with episode resets inside them.

- :func:`gru_scan_with_resets` runs one ``nn.GRU`` call over all episode fragments at once: the
  (T, B) sequence is cut at every reset into fragments, which are packed side by side into a
  (L, K, D) batch (L = the longest fragment, K = B + number of resets); a fragment that starts
  with a reset starts from a zero hidden state, the first fragment of each env from its carried
  state. Padding only ever follows a fragment's end, so it never changes a valid output.
- :func:`depth_window_index` gives, for every step, the 8 indices of its depth-frame window into
  the per-env sequence of encoded frames ``[depth[0] (8 frames), newest frame of steps 1..T-1]``,
  clamped at the episode start so that after a reset the window is the first frame repeated.
"""

from __future__ import annotations

import torch
from torch import nn

FragmentLayout = tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]
"""``(frag, pos, first_env, length)`` of :func:`fragment_layout`."""


def fragment_layout(starts: torch.Tensor) -> FragmentLayout:
    """Fragment bookkeeping for a (T, B) sequence.

    Args:
        starts: (T, B) bool, True where a fragment starts (a reset before step t, and always at
            t = 0).

    Returns:
        frag: (B*T,) long, fragment id of each element in env-major order (index b*T + t).
        pos: (B*T,) long, position of each element inside its fragment.
        first_env: (K,) long, the env of a fragment whose start is t = 0, else -1.
        length: the longest fragment, in steps.

    One host sync (the fragment count K and ``length`` size the packed batch, read together).
    """
    t_len, b = starts.shape
    s = starts.t().reshape(-1).clone()
    s[::t_len] = True  # each env's first element starts a fragment
    frag = torch.cumsum(s.long(), 0) - 1
    idx = torch.arange(b * t_len, device=starts.device)
    # index of the first element of each element's fragment (starts are increasing)
    start_of = torch.cummax(torch.where(s, idx, torch.zeros_like(idx)), 0).values
    pos = idx - start_of
    k, longest = torch.stack([s.sum(), pos.max()]).tolist()
    # every fragment id occurs, and all of a fragment's elements write the same start index
    start_idx = torch.empty(k, dtype=torch.long, device=starts.device).scatter_(0, frag, start_of)
    is_first = (start_idx % t_len) == 0
    first_env = torch.where(is_first, start_idx // t_len, torch.full_like(start_idx, -1))
    return frag, pos, first_env, int(longest) + 1


def gru_scan_with_resets(
    gru: nn.GRU,
    x: torch.Tensor,
    h0: torch.Tensor,
    starts: torch.Tensor,
    layout: FragmentLayout | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run a 1-layer ``nn.GRU`` over (T, B, D) inputs, zeroing the hidden state at resets.

    Args:
        gru: a single-layer, non-bidirectional ``nn.GRU`` (``batch_first=False``).
        x: (T, B, D) inputs.
        h0: (B, H) hidden state before step 0 (already reset where ``starts[0]``).
        starts: (T, B) bool; True at t means the hidden state is zero before step t (t > 0).
            ``starts[0]`` is ignored (h0 is used as given).
        layout: ``fragment_layout(starts)`` when the caller already has it (several scans over
            the same resets share it: one host sync instead of one per scan).

    Returns:
        out: (T, B, H) outputs (= hidden state after each step).
        h_last: (B, H) hidden state after step T-1.
    """
    t_len, b, d = x.shape
    frag, pos, first_env, length = fragment_layout(starts) if layout is None else layout
    k = first_env.shape[0]
    hdim = h0.shape[-1]
    x_bt = x.transpose(0, 1).reshape(b * t_len, d)
    packed = x.new_zeros(length, k, d)
    packed = packed.index_put((pos, frag), x_bt)
    hk = h0.new_zeros(k, hdim)
    has_init = first_env >= 0
    hk = torch.where(has_init[:, None], h0[first_env.clamp_min(0)], hk)
    out, _ = gru(packed, hk.unsqueeze(0))  # (L, K, H)
    y = out[pos, frag].view(b, t_len, hdim).transpose(0, 1)
    return y, y[-1]


def depth_window_index(reset: torch.Tensor, frames: int) -> torch.Tensor:
    """Window indices into the per-env feature sequence ``[w_0 (frames), newest_1..newest_{T-1}]``.

    Position ``frames - 1 + t`` holds step t's newest frame; step t's window is positions
    ``t .. t + frames - 1``, clamped from below at ``frames - 1 + e_t`` where ``e_t`` is the last
    reset step <= t (no clamp when there is none).

    Args:
        reset: (T, B) bool, True where the episode (re)starts at step t (state reset before t).
        frames: window length (8).

    Returns:
        (T, B, frames) long indices into a sequence of length ``frames - 1 + T``.
    """
    t_len, b = reset.shape
    t = torch.arange(t_len, device=reset.device)
    last = torch.where(reset, t[:, None], torch.full_like(reset, -1, dtype=torch.long))
    last = torch.cummax(last, 0).values  # (T, B)
    lower = torch.where(last >= 0, last + frames - 1, torch.zeros_like(last))
    idx = t[:, None, None] + torch.arange(frames, device=reset.device)  # (T, 1, frames)
    return torch.maximum(idx.expand(t_len, b, frames), lower[:, :, None])
