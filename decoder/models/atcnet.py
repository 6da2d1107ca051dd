"""ATCNet: attention temporal convolutional network for motor-imagery EEG.

Reference
---------
H. Altaheri, G. Muhammad and M. Alsulaiman, "Physics-informed attention temporal
convolutional network for EEG-based motor imagery classification", IEEE Transactions on
Industrial Informatics 19(2), 2249-2258, 2023 (online 2022). The default arguments are
this project's paper's variant (16 channels, 7 s windows at 250 Hz, F1 = 8, Kc = 266,
15 sliding windows, TCN depth 3 with 12 filters): 71,000 trainable parameters.
:meth:`ATCNet.original` is Altaheri et al.'s own configuration for BCI IV-2a
(22 channels, 4.5 s at 250 Hz): 113,732 trainable parameters.

Argument names follow braindecode's ``ATCNet`` so that settings carry over.

Structure
---------
1. CV block (``conv_block``): temporal conv (Kc taps, F1 filters) -> BN -> depthwise spatial
   conv over all channels (depth multiplier D, F2 = F1 * D) -> BN -> ELU -> avg-pool P1 ->
   dropout -> temporal conv (16 taps, F2 -> F2) -> BN -> ELU -> avg-pool P2 -> dropout.
   Output: Tc = n_times // P1 // P2 time steps of F2 features.
2. Sliding windows: ``n_windows`` windows of Tw = Tc - n_windows + 1 steps, offsets 0..n_windows-1.
3. Each window has its own multi-head self-attention block (``attention_blocks[w]``), its own
   TCN (``temporal_conv_nets[w]``) and its own max-norm-constrained dense head
   (``max_norm_linears[w]``) applied to the TCN's last time step.
4. The output is the mean of the per-window logits (no softmax: train with CrossEntropyLoss).

TCN receptive field
-------------------
The paper writes the TCN receptive field as RFS = 1 + 2(KT-1)(2L-1), i.e. 21 for KT = 3 and
L = 3, which does not match dilations 1, 2, 4. With two causal convolutions per residual block
and dilation 2**i in block i, the receptive field is 1 + 2(KT-1)(2**L - 1) = 29 (the paper's
formula with 2**L - 1 in place of 2L - 1). We keep dilations 1, 2, 4 as in the original ATCNet.
Because Tw = 17 < 29 the last output step sees the whole window either way, so the choice does
not change what the head sees.

The max-norm constraint (each head output unit's weight row has L2 norm <= ``max_norm_const``)
is applied by :meth:`ATCNet.apply_constraints`, which the trainer calls after every optimizer
step; ``forward`` never renormalises.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn

#: torch's note on "same" padding with an even kernel (the 266- and 16-tap convolutions): it pads a
#: copy of the input, which is what the network specifies and nothing for the user to act on
_EVEN_SAME_PADDING = "Using padding='same' with even kernel lengths"

__all__ = [
    "ATCNet",
    "MaxNormLinear",
    "CausalConv1d",
    "TCNResidualBlock",
    "TemporalConvNet",
    "AttentionBlock",
    "ConvBlock",
]


class MaxNormLinear(nn.Linear):
    """Linear layer whose weight rows are renormalised to L2 norm <= ``max_norm`` on demand."""

    def __init__(self, in_features: int, out_features: int, max_norm: float = 0.25, bias: bool = True):
        super().__init__(in_features, out_features, bias=bias)
        self.max_norm = float(max_norm)

    @torch.no_grad()
    def apply_constraint(self) -> None:
        # weight (out_features, in_features): renorm each output unit's row
        self.weight.copy_(torch.renorm(self.weight, p=2, dim=0, maxnorm=self.max_norm))


class CausalConv1d(nn.Conv1d):
    """Conv1d with left padding (K-1)*dilation, so output t only sees inputs <= t."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, dilation: int = 1):
        super().__init__(in_channels, out_channels, kernel_size, dilation=dilation, bias=True)
        self.left_pad = (kernel_size - 1) * dilation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(F.pad(x, (self.left_pad, 0)))  # (B, out, T)


class TCNResidualBlock(nn.Module):
    """Two causal dilated convs (each conv -> BN -> ELU -> dropout) plus a residual path."""

    def __init__(self, in_channels: int, n_filters: int, kernel_size: int, dilation: int, dropout: float):
        super().__init__()
        self.conv1 = CausalConv1d(in_channels, n_filters, kernel_size, dilation)
        self.bn1 = nn.BatchNorm1d(n_filters)
        self.drop1 = nn.Dropout(dropout)
        self.conv2 = CausalConv1d(n_filters, n_filters, kernel_size, dilation)
        self.bn2 = nn.BatchNorm1d(n_filters)
        self.drop2 = nn.Dropout(dropout)
        # 1x1 conv on the residual path only when the channel count changes
        self.reshape = nn.Conv1d(in_channels, n_filters, 1, bias=True) if in_channels != n_filters else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, in, Tw)
        out = self.drop1(F.elu(self.bn1(self.conv1(x))))  # (B, F_T, Tw)
        out = self.drop2(F.elu(self.bn2(self.conv2(out))))  # (B, F_T, Tw)
        res = x if self.reshape is None else self.reshape(x)  # (B, F_T, Tw)
        return F.elu(res + out)


class TemporalConvNet(nn.Sequential):
    """``depth`` residual blocks with dilations 1, 2, 4, ..."""

    def __init__(self, in_channels: int, depth: int, kernel_size: int, n_filters: int, dropout: float):
        super().__init__(
            *[
                TCNResidualBlock(in_channels if i == 0 else n_filters, n_filters, kernel_size, 2**i, dropout)
                for i in range(depth)
            ]
        )


class AttentionBlock(nn.Module):
    """Optional LayerNorm -> multi-head self-attention -> dropout -> residual add."""

    def __init__(self, dim: int, head_dim: int, num_heads: int, dropout: float, layer_norm: bool):
        super().__init__()
        self.head_dim = head_dim
        self.num_heads = num_heads
        inner = head_dim * num_heads
        self.layer_norm = nn.LayerNorm(dim, eps=1e-6) if layer_norm else None
        self.w_q = nn.Linear(dim, inner)
        self.w_k = nn.Linear(dim, inner)
        self.w_v = nn.Linear(dim, inner)
        self.w_o = nn.Linear(inner, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, Tw, F2)
        b, t, _ = x.shape
        h = self.layer_norm(x) if self.layer_norm is not None else x
        q = self.w_q(h).view(b, t, self.num_heads, self.head_dim).transpose(1, 2)  # (B, H, Tw, d)
        k = self.w_k(h).view(b, t, self.num_heads, self.head_dim).transpose(1, 2)  # (B, H, Tw, d)
        v = self.w_v(h).view(b, t, self.num_heads, self.head_dim).transpose(1, 2)  # (B, H, Tw, d)
        att = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(self.head_dim), dim=-1)  # (B, H, Tw, Tw)
        out = (att @ v).transpose(1, 2).reshape(b, t, -1)  # (B, Tw, H*d)
        return x + self.dropout(self.w_o(out))  # (B, Tw, F2)


class ConvBlock(nn.Module):
    """EEGNet-style convolutional (CV) block."""

    def __init__(
        self,
        n_chans: int,
        n_filters: int,
        kernel_length_1: int,
        kernel_length_2: int,
        pool_size_1: int,
        pool_size_2: int,
        depth_mult: int,
        dropout: float,
    ):
        super().__init__()
        f2 = n_filters * depth_mult
        self.temporal_conv = nn.Conv2d(1, n_filters, (kernel_length_1, 1), padding="same", bias=False)
        self.bn1 = nn.BatchNorm2d(n_filters, eps=1e-4)
        self.spatial_conv = nn.Conv2d(n_filters, f2, (1, n_chans), groups=n_filters, bias=False)
        self.bn2 = nn.BatchNorm2d(f2, eps=1e-4)
        self.pool1 = nn.AvgPool2d((pool_size_1, 1))
        self.drop1 = nn.Dropout(dropout)
        self.conv3 = nn.Conv2d(f2, f2, (kernel_length_2, 1), padding="same", bias=False)
        self.bn3 = nn.BatchNorm2d(f2, eps=1e-4)
        self.pool2 = nn.AvgPool2d((pool_size_2, 1))
        self.drop2 = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, T)
        with warnings.catch_warnings():  # scoped: importing or using the model changes no global filter
            warnings.filterwarnings("ignore", message=_EVEN_SAME_PADDING, category=UserWarning)
            x = x.transpose(1, 2).unsqueeze(1)  # (B, 1, T, C)
            x = self.bn1(self.temporal_conv(x))  # (B, F1, T, C)
            x = F.elu(self.bn2(self.spatial_conv(x)))  # (B, F2, T, 1)
            x = self.drop1(self.pool1(x))  # (B, F2, T//P1, 1)
            x = F.elu(self.bn3(self.conv3(x)))  # (B, F2, T//P1, 1)
            x = self.drop2(self.pool2(x))  # (B, F2, Tc, 1)
        return x


class ATCNet(nn.Module):
    """ATCNet (Altaheri et al. 2022); see the module docstring for the structure.

    Input ``(batch, n_chans, n_times)``; output logits ``(batch, n_outputs)``.
    ``self.hparams`` holds the constructor arguments, so ``ATCNet(**m.hparams)`` rebuilds the
    architecture for ``load_state_dict``. The defaults are this project's paper's variant
    (SPEC.md "Network"); :meth:`original` gives Altaheri et al.'s BCI IV-2a configuration.

    Parameters
    ----------
    n_chans : int
        EEG channels C (16: the two Unicorn headsets).
    n_outputs : int
        Classes (4: R, L, K, N).
    n_times : int
        Samples per window T (1750: 7 s at 250 Hz). ``n_times // conv_block_pool_size_1 //
        conv_block_pool_size_2`` gives Tc (31), which must be at least ``n_windows``.
    sfreq : float
        Sampling rate in Hz (250). Recorded in ``hparams`` for whoever rebuilds the model; the
        layers do not depend on it.
    conv_block_n_filters : int
        F1, the temporal filters of the CV block (8).
    conv_block_kernel_length_1 : int
        KC, taps of the CV block's first temporal convolution ("same" padding; 266).
    conv_block_kernel_length_2 : int
        Taps of the CV block's second temporal convolution (16).
    conv_block_pool_size_1 : int
        The CV block's first average pooling P1 (8).
    conv_block_pool_size_2 : int
        The CV block's second average pooling P2 (7).
    conv_block_depth_mult : int
        D, the depthwise spatial convolution's depth multiplier; F2 = F1 * D features (2, so 16).
    conv_block_dropout : float
        Dropout after each pooling of the CV block (0.3).
    n_windows : int
        n, the sliding windows over the Tc steps, each Tw = Tc - n + 1 steps long (15, Tw = 17).
    att_head_dim : int
        Size of each attention head (8).
    att_num_heads : int
        Attention heads per window (2).
    att_dropout : float
        Dropout on the attention block's output before the residual add (0.5).
    att_layer_norm : bool
        LayerNorm before the attention (False: the paper drops the original's layer norm).
    tcn_depth : int
        L, residual blocks of each window's TCN, dilations 1, 2, 4, ... (3).
    tcn_kernel_size : int
        KT, taps of the TCN's causal convolutions (3).
    tcn_n_filters : int
        Filters of the TCN (12); also the input size of each window's dense head.
    tcn_dropout : float
        Dropout after each TCN convolution (0.3).
    max_norm_const : float
        Largest L2 norm of each output unit's weight row in the dense heads, enforced by
        :meth:`apply_constraints` (0.25).

    Raises
    ------
    ValueError
        When ``n_times`` pools to fewer time steps than ``n_windows``.
    """

    def __init__(
        self,
        n_chans: int = 16,
        n_outputs: int = 4,
        n_times: int = 1750,
        sfreq: float = 250,
        conv_block_n_filters: int = 8,
        conv_block_kernel_length_1: int = 266,
        conv_block_kernel_length_2: int = 16,
        conv_block_pool_size_1: int = 8,
        conv_block_pool_size_2: int = 7,
        conv_block_depth_mult: int = 2,
        conv_block_dropout: float = 0.3,
        n_windows: int = 15,
        att_head_dim: int = 8,
        att_num_heads: int = 2,
        att_dropout: float = 0.5,
        att_layer_norm: bool = False,
        tcn_depth: int = 3,
        tcn_kernel_size: int = 3,
        tcn_n_filters: int = 12,
        tcn_dropout: float = 0.3,
        max_norm_const: float = 0.25,
    ):
        super().__init__()
        self.hparams = dict(
            n_chans=int(n_chans),
            n_outputs=int(n_outputs),
            n_times=int(n_times),
            sfreq=float(sfreq),
            conv_block_n_filters=int(conv_block_n_filters),
            conv_block_kernel_length_1=int(conv_block_kernel_length_1),
            conv_block_kernel_length_2=int(conv_block_kernel_length_2),
            conv_block_pool_size_1=int(conv_block_pool_size_1),
            conv_block_pool_size_2=int(conv_block_pool_size_2),
            conv_block_depth_mult=int(conv_block_depth_mult),
            conv_block_dropout=float(conv_block_dropout),
            n_windows=int(n_windows),
            att_head_dim=int(att_head_dim),
            att_num_heads=int(att_num_heads),
            att_dropout=float(att_dropout),
            att_layer_norm=bool(att_layer_norm),
            tcn_depth=int(tcn_depth),
            tcn_kernel_size=int(tcn_kernel_size),
            tcn_n_filters=int(tcn_n_filters),
            tcn_dropout=float(tcn_dropout),
            max_norm_const=float(max_norm_const),
        )
        self.n_chans = int(n_chans)
        self.n_outputs = int(n_outputs)
        self.n_times = int(n_times)
        self.n_windows = int(n_windows)
        self.f2 = conv_block_n_filters * conv_block_depth_mult
        self.tc = n_times // conv_block_pool_size_1 // conv_block_pool_size_2
        self.tw = self.tc - n_windows + 1
        if self.tw < 1:
            raise ValueError(
                f"n_times={n_times} gives Tc={self.tc} time steps after pooling, fewer than n_windows={n_windows}"
            )

        self.conv_block = ConvBlock(
            n_chans,
            conv_block_n_filters,
            conv_block_kernel_length_1,
            conv_block_kernel_length_2,
            conv_block_pool_size_1,
            conv_block_pool_size_2,
            conv_block_depth_mult,
            conv_block_dropout,
        )
        self.attention_blocks = nn.ModuleList(
            [
                AttentionBlock(self.f2, att_head_dim, att_num_heads, att_dropout, att_layer_norm)
                for _ in range(n_windows)
            ]
        )
        self.temporal_conv_nets = nn.ModuleList(
            [TemporalConvNet(self.f2, tcn_depth, tcn_kernel_size, tcn_n_filters, tcn_dropout) for _ in range(n_windows)]
        )
        self.max_norm_linears = nn.ModuleList(
            [MaxNormLinear(tcn_n_filters, n_outputs, max_norm=max_norm_const) for _ in range(n_windows)]
        )

    @classmethod
    def original(cls, n_chans: int = 22, n_outputs: int = 4, n_times: int = 1125, **kwargs) -> ATCNet:
        """Altaheri et al. 2022's configuration (BCI IV-2a): 113,732 parameters at the defaults.

        Parameters
        ----------
        n_chans, n_outputs, n_times : int
            Signal size (22 channels, 4 classes, 4.5 s at 250 Hz).
        **kwargs
            Constructor arguments that override the original's (e.g. ``att_layer_norm=False``).

        Returns
        -------
        ATCNet
            F1 = 16, KC = 64, 5 windows, layer norm, TCN depth 2 with 4 taps and 32 filters.
        """
        cfg = dict(
            conv_block_n_filters=16,
            conv_block_kernel_length_1=64,
            conv_block_kernel_length_2=16,
            conv_block_pool_size_1=8,
            conv_block_pool_size_2=7,
            conv_block_depth_mult=2,
            conv_block_dropout=0.3,
            n_windows=5,
            att_head_dim=8,
            att_num_heads=2,
            att_dropout=0.5,
            att_layer_norm=True,
            tcn_depth=2,
            tcn_kernel_size=4,
            tcn_n_filters=32,
            tcn_dropout=0.3,
            max_norm_const=0.25,
        )
        cfg.update(kwargs)
        return cls(n_chans=n_chans, n_outputs=n_outputs, n_times=n_times, **cfg)

    @torch.no_grad()
    def apply_constraints(self) -> None:
        """Renormalise the max-norm heads in place; call after each optimizer step."""
        for lin in self.max_norm_linears:
            lin.apply_constraint()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, T)
        feats = self.conv_block(x)  # (B, F2, Tc, 1)
        feats = feats.squeeze(-1).transpose(1, 2)  # (B, Tc, F2)
        logits = []
        for w in range(self.n_windows):
            win = feats[:, w : w + self.tw, :]  # (B, Tw, F2)
            win = self.attention_blocks[w](win)  # (B, Tw, F2)
            win = self.temporal_conv_nets[w](win.transpose(1, 2))  # (B, F_T, Tw)
            logits.append(self.max_norm_linears[w](win[:, :, -1]))  # (B, n_outputs)
        return torch.stack(logits, dim=0).mean(dim=0)  # (B, n_outputs)
