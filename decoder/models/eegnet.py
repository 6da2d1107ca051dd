"""EEGNet-v4 (Lawhern et al. 2018), a compact CNN for EEG; a peer of ATCNet in the benchmarks.

Reference
---------
V. J. Lawhern, A. J. Solon, N. R. Waytowich, S. M. Gordon, C. P. Hung and B. J. Lance,
"EEGNet: a compact convolutional neural network for EEG-based brain-computer interfaces",
Journal of Neural Engineering 15(5), 056013, 2018.

Argument names follow braindecode's ``EEGNetv4`` (``n_chans``, ``n_outputs``, ``n_times``,
``F1``, ``D``, ``F2``, ``kernel_length``, ``drop_prob``).

Structure (input ``(B, C, T)``, output logits ``(B, n_outputs)``)
-----------------------------------------------------------------
1. temporal conv: F1 filters of ``kernel_length`` taps ("same" padding), no bias -> BN;
2. depthwise spatial conv over all C channels (depth multiplier D, F1*D maps), no bias,
   max-norm 1 on each filter -> BN -> ELU -> avg-pool (1, 4) -> dropout;
3. separable conv: depthwise (1, 16) then pointwise to F2 maps, no bias -> BN -> ELU ->
   avg-pool (1, 8) -> dropout;
4. flatten -> dense to ``n_outputs`` with max-norm 0.25 on each output unit's weights.

BatchNorm: eps 1e-3 as in the paper's Keras code; running-statistics momentum 0.1 (torch's
default, as ATCNet's) rather than Keras' 0.99 (0.01 in torch's convention, braindecode's choice):
with the few hundred optimizer steps of a per-subject training the slow statistics have not
converged to the input's scale (raw µV), and the eval-mode outputs are off
(``bn_momentum=0.01`` restores braindecode's setting).

The max-norm constraints are applied by :meth:`EEGNet.apply_constraints`, which the trainer
calls after every optimizer step (as for ATCNet); ``forward`` never renormalises.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["EEGNet"]


class EEGNet(nn.Module):
    """EEGNet-v4; ``self.hparams`` rebuilds the architecture: ``EEGNet(**m.hparams)``."""

    def __init__(
        self,
        n_chans: int = 16,
        n_outputs: int = 4,
        n_times: int = 1750,
        F1: int = 8,
        D: int = 2,
        F2: int = 16,
        kernel_length: int = 64,
        drop_prob: float = 0.25,
        pool_size_1: int = 4,
        pool_size_2: int = 8,
        separable_kernel_length: int = 16,
        spatial_max_norm: float = 1.0,
        classifier_max_norm: float = 0.25,
        bn_momentum: float = 0.1,
    ):
        super().__init__()
        self.hparams = dict(
            n_chans=int(n_chans),
            n_outputs=int(n_outputs),
            n_times=int(n_times),
            F1=int(F1),
            D=int(D),
            F2=int(F2),
            kernel_length=int(kernel_length),
            drop_prob=float(drop_prob),
            pool_size_1=int(pool_size_1),
            pool_size_2=int(pool_size_2),
            separable_kernel_length=int(separable_kernel_length),
            spatial_max_norm=float(spatial_max_norm),
            classifier_max_norm=float(classifier_max_norm),
            bn_momentum=float(bn_momentum),
        )
        self.n_chans, self.n_outputs, self.n_times = int(n_chans), int(n_outputs), int(n_times)
        self.spatial_max_norm = float(spatial_max_norm)
        self.classifier_max_norm = float(classifier_max_norm)
        f1d = F1 * D
        # "same" padding done explicitly (left (k-1)//2, right k//2): torch warns on even kernels
        self.pad_temporal = nn.ZeroPad2d(((kernel_length - 1) // 2, kernel_length // 2, 0, 0))
        self.conv_temporal = nn.Conv2d(1, F1, (1, kernel_length), bias=False)
        self.bn_temporal = nn.BatchNorm2d(F1, momentum=bn_momentum, eps=1e-3)
        self.conv_spatial = nn.Conv2d(F1, f1d, (n_chans, 1), groups=F1, bias=False)
        self.bn_spatial = nn.BatchNorm2d(f1d, momentum=bn_momentum, eps=1e-3)
        self.pool1 = nn.AvgPool2d((1, pool_size_1))
        self.drop1 = nn.Dropout(drop_prob)
        k2 = separable_kernel_length
        self.pad_separable = nn.ZeroPad2d(((k2 - 1) // 2, k2 // 2, 0, 0))
        self.conv_separable_depth = nn.Conv2d(f1d, f1d, (1, k2), groups=f1d, bias=False)
        self.conv_separable_point = nn.Conv2d(f1d, F2, 1, bias=False)
        self.bn_separable = nn.BatchNorm2d(F2, momentum=bn_momentum, eps=1e-3)
        self.pool2 = nn.AvgPool2d((1, pool_size_2))
        self.drop2 = nn.Dropout(drop_prob)
        self.n_features_time = n_times // pool_size_1 // pool_size_2
        if self.n_features_time < 1:
            raise ValueError(f"n_times={n_times} is shorter than the pooling ({pool_size_1 * pool_size_2} samples)")
        self.classifier = nn.Linear(F2 * self.n_features_time, n_outputs)

    @torch.no_grad()
    def apply_constraints(self) -> None:
        """Max-norm: each spatial filter <= 1, each classifier output unit's weights <= 0.25."""
        w = self.conv_spatial.weight  # (F1*D, 1, C, 1)
        w.copy_(torch.renorm(w, p=2, dim=0, maxnorm=self.spatial_max_norm))
        self.classifier.weight.copy_(torch.renorm(self.classifier.weight, p=2, dim=0, maxnorm=self.classifier_max_norm))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, T)
        x = x.unsqueeze(1)  # (B, 1, C, T)
        x = self.bn_temporal(self.conv_temporal(self.pad_temporal(x)))  # (B, F1, C, T)
        x = F.elu(self.bn_spatial(self.conv_spatial(x)))  # (B, F1*D, 1, T)
        x = self.drop1(self.pool1(x))  # (B, F1*D, 1, T//4)
        x = self.conv_separable_point(self.conv_separable_depth(self.pad_separable(x)))  # (B, F2, 1, T//4)
        x = F.elu(self.bn_separable(x))
        x = self.drop2(self.pool2(x))  # (B, F2, 1, T//32)
        return self.classifier(x.flatten(1))  # (B, n_outputs)
