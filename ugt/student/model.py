"""UniGraspTransformer: the universal student policy (paper Sec. 3.3, Fig. 2c).

    obs groups --(one Linear each)--> 6 tokens of d=256 (+ position) --> K self-attention blocks
               --> concat 6 x 256 = 1536 --> MLP 1024-1024-512-512 (ELU) --> 24-d action

K = 0 is the MLP-only baseline of the paper's ablation: the tokens go straight into the head.

Speed notes (training at batch ~32K on one GPU; see tools/bench_student.py):
- With only 6 tokens the attention itself is cheap; the FLOPs are in the FFN (256 -> 2048 -> 256) and the
  head, whose GEMMs have B*6 rows and run near peak in bf16. What costs time beyond them is memory
  traffic of the elementwise work on the 2048-wide hidden (ReLU, dropout, their backward) and many
  small kernels, so the code keeps each block to a few large ops (one fused QKV projection) and stays
  free of Python branching on data so torch.compile can fuse ReLU+dropout and the residual/LayerNorm.
- SDPA's flash/cuDNN/efficient kernels tile 64-128 queries per (sample, head); with 6 tokens nearly all of
  each tile is padding and there are B*heads tiny tiles: measured on one H100 (batch 32768, bf16), the
  K=12 model trains at 69K samples/s with SDPA (cuDNN chosen), the same as nn.TransformerEncoder (65K),
  and torch.compile does not help (74K). ``attention="broadcast"`` (the default) computes the 6x6 scores
  with broadcasts and sums instead: 120K eager, 314K compiled (inductor fuses it into a few kernels).
  Both give the same numbers (tested against nn.TransformerEncoderLayer).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

# Observation groups in token order (reference.md "Observation groups"; paper Table 1 and appendix Table).
STATE_GROUPS: dict[str, int] = {
    "proprioception": 167,
    "previous_action": 24,
    "object_state": 16,
    "hand_object_distance": 36,
    "time": 29,
    "object_feature": 128,
}
# Vision setting: object state = partial-cloud centre (3) + three PCA axes (9).
VISION_GROUPS: dict[str, int] = {**STATE_GROUPS, "object_state": 12}
ACTION_DIM = 24


def sinusoidal_positions(tokens: int, d: int) -> torch.Tensor:
    """The Transformer paper's fixed position code, [tokens, d] (their code used this)."""
    pos = torch.arange(tokens, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(tokens, d)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe


class Block(nn.Module):
    """One self-attention block, numerically the same as ``nn.TransformerEncoderLayer`` (ReLU, batch_first)
    so weights can be copied across; parameter names differ: qkv = in_proj, proj = out_proj."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float, norm_first: bool, attention: str = "broadcast"):
        super().__init__()
        if d % heads:
            raise ValueError(f"d_model {d} is not divisible by heads {heads}")
        if attention not in ("sdpa", "broadcast"):
            raise ValueError(f"attention must be 'sdpa' or 'broadcast', got {attention!r}")
        self.heads, self.dropout, self.norm_first, self.attention = heads, dropout, norm_first, attention
        self.qkv = nn.Linear(d, 3 * d)  # one GEMM instead of three
        self.proj = nn.Linear(d, d)
        self.fc1 = nn.Linear(d, ffn)
        self.fc2 = nn.Linear(ffn, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)

    def attend(self, x: torch.Tensor) -> torch.Tensor:
        B, T, D = x.shape
        H = self.heads
        p = self.dropout if self.training else 0.0
        q, k, v = self.qkv(x).view(B, T, 3, H, D // H).unbind(2)  # each [B, T, H, hd]
        if self.attention == "sdpa":
            y = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), dropout_p=p)
            y = y.transpose(1, 2)
        else:
            # scores[b, i, j, h] = <q_i, k_j> / sqrt(hd); no transposes, fusable elementwise + reductions
            s = (q.unsqueeze(2) * k.unsqueeze(1)).sum(-1) * (D // H) ** -0.5
            a = F.dropout(s.float().softmax(dim=2).to(v.dtype), p)
            y = (a.unsqueeze(-1) * v.unsqueeze(1)).sum(2)
        return F.dropout(self.proj(y.reshape(B, T, D)), p, self.training)

    def feed_forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.dropout(F.relu(self.fc1(x)), self.dropout, self.training)
        return F.dropout(self.fc2(h), self.dropout, self.training)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.norm_first:
            x = x + self.attend(self.norm1(x))
            return x + self.feed_forward(self.norm2(x))
        x = self.norm1(x + self.attend(x))
        return self.norm2(x + self.feed_forward(x))


def mlp_head(inp: int, dims: tuple[int, ...] | list[int], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for d in dims:
        layers += [nn.Linear(inp, d), nn.ELU()]
        inp = d
    layers.append(nn.Linear(inp, out))
    return nn.Sequential(*layers)


class UniGraspTransformer(nn.Module):
    """Observation groups -> 24-d action. ``groups`` maps name -> dims in token order."""

    def __init__(
        self,
        groups: dict[str, int] | None = None,
        blocks: int = 12,
        d_model: int = 256,
        heads: int = 16,
        ffn: int = 2048,
        dropout: float = 0.1,
        norm_first: bool = False,
        head_dims: tuple[int, ...] | list[int] = (1024, 1024, 512, 512),
        position: str = "sinusoidal",
        attention: str = "broadcast",
        action_dim: int = ACTION_DIM,
    ):
        super().__init__()
        self.groups = dict(groups or STATE_GROUPS)
        T = len(self.groups)
        self.tokenizers = nn.ModuleList(nn.Linear(dim, d_model) for dim in self.groups.values())
        if position == "learned":
            self.position = nn.Parameter(torch.randn(T, d_model) * 0.02)
        elif position == "sinusoidal":
            self.register_buffer("position", sinusoidal_positions(T, d_model), persistent=False)
        else:
            raise ValueError(f"position must be 'learned' or 'sinusoidal', got {position!r}")
        self.blocks = nn.ModuleList(Block(d_model, heads, ffn, dropout, norm_first, attention) for _ in range(blocks))
        # Pre-LN leaves the residual stream unnormalised, so it ends with a LayerNorm (as GPT-2 does).
        self.final_norm = nn.LayerNorm(d_model) if norm_first and blocks else nn.Identity()
        self.head = mlp_head(T * d_model, head_dims, action_dim)

    def tokens(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """[B, T, d]: one token per observation group, plus the position code."""
        return torch.stack([tok(obs[name]) for tok, name in zip(self.tokenizers, self.groups)], 1) + self.position

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        x = self.tokens(obs)
        for block in self.blocks:
            x = block(x)
        return self.head(self.final_norm(x).flatten(1))

    def count_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


class TorchEncoderStudent(UniGraspTransformer):
    """The same model with its blocks as a stock ``nn.TransformerEncoder``: the correctness reference and
    the speed baseline (the authors' code builds the student this way)."""

    def __init__(self, groups: dict[str, int] | None = None, blocks: int = 12, d_model: int = 256, heads: int = 16,
                 ffn: int = 2048, dropout: float = 0.1, norm_first: bool = False, **kw):
        super().__init__(groups, 0, d_model, heads, ffn, dropout, norm_first, **kw)
        layer = nn.TransformerEncoderLayer(d_model, heads, ffn, dropout, batch_first=True, norm_first=norm_first)
        final = nn.LayerNorm(d_model) if norm_first else None
        self.encoder = nn.TransformerEncoder(layer, blocks, norm=final, enable_nested_tensor=False)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.head(self.encoder(self.tokens(obs)).flatten(1))


def copy_from_torch_encoder(ours: UniGraspTransformer, ref: TorchEncoderStudent) -> None:
    """Load ``ref``'s weights into ``ours`` (same sizes): tokenizers, blocks, final norm, head."""
    with torch.no_grad():
        for a, b in zip(ours.tokenizers, ref.tokenizers):
            a.load_state_dict(b.state_dict())
        if isinstance(ours.position, nn.Parameter):
            ours.position.copy_(ref.position)
        for blk, layer in zip(ours.blocks, ref.encoder.layers, strict=True):
            blk.qkv.weight.copy_(layer.self_attn.in_proj_weight)
            blk.qkv.bias.copy_(layer.self_attn.in_proj_bias)
            blk.proj.load_state_dict(layer.self_attn.out_proj.state_dict())
            for name in ("fc1", "fc2", "norm1", "norm2"):
                src = {"fc1": layer.linear1, "fc2": layer.linear2, "norm1": layer.norm1, "norm2": layer.norm2}[name]
                getattr(blk, name).load_state_dict(src.state_dict())
        if ref.encoder.norm is not None:
            ours.final_norm.load_state_dict(ref.encoder.norm.state_dict())
        ours.head.load_state_dict(ref.head.state_dict())
