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

from .ring import is_exporting

#: logits elements per eval step (8 MB in fp32): a few columns at a time stay near the CPU caches
LOGITS_PER_STEP = 2**21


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
        if self.training:
            # train: the logits' BN needs batch statistics over all columns at once
            seq = kqv.permute(0, 3, 1, 2).reshape(-1, self.heads, 2 * self.dh, length)
            return self._attend(seq, enc).view(-1, w, c, length).permute(0, 2, 3, 1)
        return self._attend_eval(kqv, enc)

    def _attend(self, kqv: torch.Tensor, enc: torch.Tensor) -> torch.Tensor:
        """``(N, heads, 2 dh, L)`` keys/queries/values -> ``(N, heads * dh, L)`` attended values (train mode)."""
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

    def _logit_scales(self) -> torch.Tensor:
        """The eval-mode logits BN as per-(term, head) scales ``(3, heads)``; its shifts are constant per
        softmax row (one per head) and cancel in the softmax."""
        bn = self.logits_bn
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps) if bn.affine else torch.rsqrt(bn.running_var + bn.eps)
        return scale.view(3, self.heads)

    def _attend_eval(self, kqv: torch.Tensor, enc: torch.Tensor) -> torch.Tensor:
        """Eval-mode attention of ``(B, 2C, L, W)`` keys/queries/values -> ``(B, C, L, W)``, same numbers as
        :meth:`_attend` with the logits' BN in eval mode.

        The BN folds into per-head scales of q and k; the relative terms have only ``dh/2`` channels, so
        they are broadcast multiply-adds into the logits (one pass per channel) instead of batched matmuls
        over ``L`` tiny problems; the value term is one matmul per chunk with the offset tables batched
        over the query position. Columns run in chunks of at most ``chunk`` (bounds the ``heads x L x L`` logits),
        fewer where the logits would outgrow :data:`LOGITS_PER_STEP`.
        """
        length, w = int(kqv.shape[2]), int(kqv.shape[3])
        h, dh, half = self.heads, self.dh, self.dh // 2
        scale = self._logit_scales().to(kqv.dtype)
        q_enc, k_enc, v_enc = torch.split(enc, [half, half, dh], dim=0)
        k_enc_t = k_enc.transpose(1, 2).contiguous()                        # [c, o, p] = r^k_(o-p)
        v_enc_t = v_enc.permute(1, 2, 0).contiguous()                       # (L_o, L_p, dh)
        # chunks of columns (not of B x W sequences: the batch stays dynamic in an exported graph)
        step = max(1, min(w if self.chunk <= 0 else self.chunk, LOGITS_PER_STEP // (h * length * length)))
        outs = []
        for part in kqv.split(step, dim=3):
            wc = int(part.shape[3])
            # (B, 2C, L, wc) -> (B wc, h, 2 dh, L): one sequence per column and head
            seq = part.permute(0, 3, 1, 2).reshape(-1, h, 2 * dh, length)
            k, q, v = torch.split(seq, [half, half, dh], dim=2)
            logits = torch.matmul((q * scale[0].view(1, h, 1, 1)).transpose(2, 3), k)   # (n, h, L_o, L_p)
            qr_q = (q * scale[1].view(1, h, 1, 1)).unsqueeze(-1)            # (n, h, half, L_o, 1)
            kr_k = (k * scale[2].view(1, h, 1, 1)).unsqueeze(-2)            # (n, h, half, 1, L_p)
            for ch in range(half):  # dh/2 (2) channels: broadcast FMAs, no (L, L)-batched tiny matmuls
                logits = _add_product(logits, qr_q[:, :, ch], q_enc[ch])
                logits = _add_product(logits, kr_k[:, :, ch], k_enc_t[ch])
            weights = torch.softmax(logits, dim=-1)
            del logits
            attn = torch.matmul(v, weights.transpose(2, 3))                 # (n, h, dh, L_o)
            # sum_p w[o, p] r^v_(p-o): a matmul batched over the query position o
            rel = torch.matmul(weights.view(-1, length, length).transpose(0, 1), v_enc_t)  # (L_o, n h, dh)
            attn = attn + rel.permute(1, 2, 0).reshape(-1, h, dh, length)
            outs.append(attn.view(-1, wc, h * dh, length).permute(0, 2, 3, 1))
        return outs[0] if len(outs) == 1 else torch.cat(outs, dim=3)


def _add_product(x: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``x + a * b`` (broadcast), in place on ``x`` except while tracing for ONNX (plain Mul/Add there)."""
    if is_exporting():
        return x + a * b
    return x.addcmul_(a, b)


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
