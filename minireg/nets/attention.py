"""Attention for the surrogates: DCP's Transformer block, which RPMNet's ``context_heads`` reuse.

One pre-norm encoder-decoder block (DCP-v2's "pointer" network), split into the parts a model
cloud's encoding can cache, and :func:`attend`, ``nn.MultiheadAttention`` computed through
``F.scaled_dot_product_attention``.
"""

import torch.nn.functional as F
from torch import nn


def attend(attn, query, memory):
    """``attn(query, memory, memory)`` of an ``nn.MultiheadAttention`` (``batch_first``, no masks),
    computed with ``F.scaled_dot_product_attention``: ``(B, Q, d)``, ``(B, K, d)`` -> ``(B, Q, d)``.

    Same weights, same result up to rounding, for the module's defaults, which DCP uses (packed
    input weights with biases, no extra key/value biases; other modules raise ``ValueError``).
    Why not call the module: in inference, torch sends self-attention through its fused fast
    path, which on CPU at these sizes (d = 48, 2 heads, 512 points) runs plain batched matmuls,
    slower than the flash-attention kernel the module uses for cross-attention
    (``tests/benchmarks/bench_nets.py``, its ``attention_b1`` rows).
    """
    if attn.in_proj_weight is None or attn.in_proj_bias is None or attn.bias_k is not None:
        raise ValueError("attend needs an nn.MultiheadAttention with packed input weights and "
                         "biases (kdim = vdim = embed_dim, bias=True, add_bias_kv=False)")
    d, h = attn.embed_dim, attn.num_heads
    w_q, w_kv = attn.in_proj_weight.split([d, 2 * d])
    b_q, b_kv = attn.in_proj_bias.split([d, 2 * d])
    q = F.linear(query, w_q, b_q).unflatten(-1, (h, d // h)).transpose(1, 2)  # (B, h, Q, d/h)
    k, v = F.linear(memory, w_kv, b_kv).unflatten(-1, (2, h, d // h)).permute(2, 0, 3, 1, 4)
    out = F.scaled_dot_product_attention(q, k, v)  # softmax(q k^T / sqrt(d/h)) v, per head
    return attn.out_proj(out.transpose(1, 2).flatten(2))


class Transformer(nn.Module):
    """One pre-norm encoder-decoder block, split into the parts DCP can cache.

    ``phi(Y | X) = decode_cross(decode_self(Y), encode(X))``: the decoder's self-attention stage
    depends only on ``Y``, so for the model cloud it is computed once in ``encode_model``.
    """

    def __init__(self, dim, heads, ff_dims):
        super().__init__()
        self.enc_norm = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))
        self.enc_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.enc_ff = nn.Sequential(nn.Linear(dim, ff_dims), nn.ReLU(), nn.Linear(ff_dims, dim))
        self.dec_norm = nn.ModuleList(nn.LayerNorm(dim) for _ in range(4))
        self.dec_self = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.dec_cross = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.dec_ff = nn.Sequential(nn.Linear(dim, ff_dims), nn.ReLU(), nn.Linear(ff_dims, dim))

    def encode(self, x):
        """``(B, N, d)`` -> memory ``(B, N, d)``."""
        n0, n1, n_out = self.enc_norm
        h = n0(x)
        x = x + attend(self.enc_attn, h, h)
        x = x + self.enc_ff(n1(x))
        return n_out(x)

    def decode_self(self, y):
        """First decoder stage (self-attention), ``(B, M, d)`` -> ``(B, M, d)``."""
        h = self.dec_norm[0](y)
        return y + attend(self.dec_self, h, h)

    def decode_cross(self, y, memory):
        """Cross-attention to ``memory (B, N, d)`` and feed-forward, ``(B, M, d)`` -> ``(B, M, d)``."""
        _, n1, n2, n_out = self.dec_norm
        y = y + attend(self.dec_cross, n1(y), memory)
        y = y + self.dec_ff(n2(y))
        return n_out(y)

    def cross_update(self, x, y, y_memory, y_self_attended):
        """DCP-v2's residual update in both directions, ``(x + phi(x | y), y + phi(y | x))``, for
        ``x (B, N, d)`` and ``y (B, M, d)`` whose ``encode`` (``y_memory``) and ``decode_self``
        (``y_self_attended``) are cached (the model cloud's, once per object)."""
        return (x + self.decode_cross(self.decode_self(x), y_memory),
                y + self.decode_cross(y_self_attended, self.encode(x)))
