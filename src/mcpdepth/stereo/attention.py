"""Circular attention (MCPDepth §3.3): multi-head self-attention along the 360° axis of a feature map.

For every column of a ``(B, C, L, W)`` feature map, each of the ``L`` positions on the ring attends to
all ``L`` positions of the same column (span = the whole ring, any ``L``), with learned relative
position encodings for queries, keys and values (Shaw et al.; Stand-alone self-attention):

    y_o = sum_p softmax_p(q_o.k_p + q_o.r^q_(p-o) + k_p.r^k_(o-p)) (v_p + r^v_(p-o))

The three logit terms go through BatchNorm (per head and term) instead of a 1/sqrt(d) scale, as in the
reference code; the key term uses the offset ``o - p`` like the reference's layout.

Relative positions. The tables hold one vector per offset ``-(span-1) .. span-1`` (feature rows, the
reference's ``(2 dh, 2 span - 1)`` layout, so its checkpoints load). With ``wrap=True`` (circular) the
offset ``p - o`` is taken modulo ``L`` into ``[-L//2, (L-1)//2]``: positions on a ring are compared by
their shortest signed distance, and the module commutes with rolls along the ring. With ``wrap=False``
the offset is the linear ``p - o`` as in the reference. Offsets the table cannot hold (``|offset| >=
span``: rings longer than ``2 span - 1`` rows when wrapping, or longer than ``span`` when not) are
clamped to the table's last entry: every position farther away than the table shares one encoding.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


def relative_offset_index(length: int, span: int, wrap: bool) -> np.ndarray:
    """Table index ``[o, p]`` of the offset ``p - o`` for a ring of ``length`` positions.

    Returns:
        ``(length, length)`` int64 in ``[0, 2 span - 2]``; entry ``span - 1`` is offset 0.
    """
    pos = np.arange(length)
    off = pos[None, :] - pos[:, None]
    if wrap:
        off = np.mod(off + length // 2, length) - length // 2
    return np.clip(off, -(span - 1), span - 1) + (span - 1)


class CircularAttention(nn.Module):
    """Multi-head attention along H of ``(B, C, L, W)`` features; output has the same shape.

    Per head the ``C / heads`` value channels are split in half for query and key (``dh/2`` each) and
    ``dh`` value channels, as in the reference (C = 32, 8 heads: q/k 2, v 4 channels).

    Args:
        channels: ``C``; divisible by ``2 * heads``.
        heads: number of heads.
        span: relative-position table half size (offsets ``-(span-1) .. span-1``).
        wrap: take offsets modulo the ring (circular) instead of linear offsets.
        chunk: columns per chunk in eval mode (bounds the ``heads x L x L`` logits); 0 = all.
    """

    def __init__(self, channels: int, heads: int = 8, span: int = 256, wrap: bool = True, chunk: int = 16):
        super().__init__()
        if channels % (2 * heads):
            raise ValueError(f"channels ({channels}) must be divisible by 2 * heads ({2 * heads})")
        self.channels, self.heads, self.span, self.wrap, self.chunk = channels, heads, span, wrap, chunk
        self.dh = channels // heads
        self.kqv_conv = nn.Conv2d(channels, 2 * channels, 1, bias=False)
        self.kqv_bn = nn.BatchNorm2d(2 * channels)
        self.logits_bn = nn.BatchNorm2d(3 * heads)
        self.rel_encoding = nn.Parameter(torch.randn(2 * self.dh, 2 * span - 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c, length, w = (int(s) for s in x.shape[1:])
        kqv = self.kqv_bn(self.kqv_conv(x))
        index = torch.as_tensor(relative_offset_index(length, self.span, self.wrap).reshape(-1), device=x.device)
        enc = self.rel_encoding.index_select(1, index).view(2 * self.dh, length, length).to(kqv.dtype)
        # columns are independent problems; in eval they run in chunks to bound the (heads, L, L) logits
        step = w if self.training or self.chunk <= 0 else min(self.chunk, w)
        outs = []
        for part in kqv.split(step, dim=3):
            wc = int(part.shape[3])
            # (B, 2C, L, wc) -> (B wc, heads, 2 dh, L)
            seq = part.permute(0, 3, 1, 2).reshape(-1, self.heads, 2 * self.dh, length)
            outs.append(self._attend(seq, enc).view(-1, wc, c, length).permute(0, 2, 3, 1))
        return outs[0] if len(outs) == 1 else torch.cat(outs, dim=3)

    def _attend(self, kqv: torch.Tensor, enc: torch.Tensor) -> torch.Tensor:
        """``(N, heads, 2 dh, L)`` keys/queries/values -> ``(N, heads * dh, L)`` attended values."""
        h, length = self.heads, int(kqv.shape[-1])
        half = self.dh // 2
        k, q, v = torch.split(kqv, [half, half, self.dh], dim=2)
        q_enc, k_enc, v_enc = torch.split(enc, [half, half, self.dh], dim=0)
        qk = torch.matmul(q.transpose(2, 3), k)                              # (N, h, L_o, L_p)
        qr = torch.einsum("nhco,cop->nhop", q, q_enc)                        # q_o . r^q_(p-o)
        kr = torch.einsum("nhcp,cpo->nhop", k, k_enc)                        # k_p . r^k_(o-p)
        logits = self.logits_bn(torch.cat([qk, qr, kr], dim=1))
        logits = logits.view(-1, 3, h, length, length).sum(dim=1)
        weights = F.softmax(logits, dim=-1)
        attn = torch.matmul(weights, v.transpose(2, 3)).transpose(2, 3)      # (N, h, dh, L)
        attn = attn + torch.einsum("nhop,cop->nhco", weights, v_enc)
        return attn.reshape(-1, h * self.dh, length)


class AttentionBlock(nn.Module):
    """The reference's bottleneck around :class:`CircularAttention`, shared by left and right features.

    ``relu(x + BN(conv1x1(relu(attention(relu(BN(conv1x1(x))))))))``; parameter names follow the
    reference (``conv1, bn1, height_block, conv3, bn3``).
    """

    def __init__(self, channels: int, heads: int = 8, span: int = 256, wrap: bool = True, chunk: int = 16):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.height_block = CircularAttention(channels, heads, span, wrap, chunk)
        self.conv3 = nn.Conv2d(channels, channels, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.height_block(out))
        return F.relu(self.bn3(self.conv3(out)) + x)
