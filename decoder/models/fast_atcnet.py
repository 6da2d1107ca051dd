"""A faster forward/backward for :class:`~decoder.models.atcnet.ATCNet` with the same outputs.

``accelerate(model)`` wraps a plain ``ATCNet``. The wrapper *shares* the plain model's parameters
and buffers (it holds the model as its only submodule and copies nothing), so optimising
``fast.parameters()`` is optimising ``model.parameters()``, and BatchNorm running statistics land
in the plain model's own (per-window) buffers. Logits equal ``model(x)`` to float rounding
(~1e-7 here), in eval and in train mode; gradients agree to rounding too (in float64 to ~1e-10).

Where the time goes and what is done about it (2-core CPU; ``benchmarks/decoder_speed.py``):

* CV block, spatial filter first. Everything before the first ELU is linear, and the depthwise
  spatial conv (over channels) commutes with the Kc-tap temporal conv (over time):
  ``u_j = k_{f(j)} * (sum_c w[j,c] x_c)``: F2 = 16 mixed series filtered once each instead of
  F1 x C = 128 filtered series and then a mix. The Kc = 266-tap "same" correlation is an FFT
  convolution (rfft/irfft, power-of-2 length >= T + Kc - 1; PyTorch's "same" pads (K-1)//2 left and
  K-1-(K-1)//2 right, so the output is the full convolution's slice [pr, pr + T)). In eval mode BN1
  and BN2 fold into that filter plus a bias, and BN3 folds into conv3.
* Train-mode BN1 needs the mean and biased variance of conv1's output z over (batch, time,
  channel), without computing z. With x zero-padded to xp: ``sum z_f = k_f . S`` where
  ``S[tau] = sum_{b,c,t<T} xp[t+tau]``, and ``sum z_f^2 = k_f^T G k_f`` where
  ``G[tau,tau'] = sum_{b,c,t<T} xp[t+tau] xp[t+tau']`` (Kc x Kc). G is Toeplitz up to edge terms
  (``G[tau+1,tau'+1] - G[tau,tau']`` only involves xp's first and last Kc samples): one
  autocorrelation (from the same FFT of x the main path uses) and two small Gram matrices. Each
  series is centred first and its mean's contribution added back exactly in float64, so offsets
  in the data cost no precision (E[z^2] - E[z]^2 is formed in float64). G depends on the data only;
  the gradient w.r.t. k flows through the quadratic form. The spatial mix runs in the frequency
  domain as one complex GEMM over (C, B * n_freq), so the data's FFT needs no backward.
* Train-mode BN2 runs as the native kernel on a (1, F2, B, T) view; conv3's weight gradient is one
  GEMM over the unfolded input (oneDNN's weight-gradient kernel is slow for that shape here).
* The n_windows branches have separate weights but identical shapes, so they run batched:
  attention as baddbmm over windows on a (W, B * Tw, F) layout; TCNs in train mode as grouped
  Conv1d (groups=n_windows) with one BatchNorm over n_windows * F_T channels whose running stats
  are written back into each window's own BN buffers; TCNs in eval mode (inference, or frozen
  while fine-tuning) as baddbmm with BN folded, computing the last block only at the last step;
  the heads and their mean as one matmul.
* Fixed windows, repeated epochs: ``fast.prepare(X)`` computes once per training window what comes
  before the first trainable op (channel means, the rfft of the centred channels, the BN1
  statistics' data sums: autocorrelation, channel sums, mean cross terms; all sums over series, so
  a batch's are its windows' summed) and ``fast(prep.batch(idx))`` equals ``fast(X[idx])``. Only
  the edge Gram matrices (first/last Kc samples) are formed per batch. The cache is capped at
  :data:`INPUT_CACHE_MAX_BYTES` (the day-N set of 1296 windows takes ~190 MB); over it,
  ``prepare`` returns None and batches are transformed as before. :func:`decoder.training.train`
  uses it for pre-training and fine-tuning.
* TCNs with BatchNorm in eval mode run folded even with dropout active and with weights frozen:
  fine-tuning keeps the frozen parts' dropout on (only their BatchNorms are in eval mode).
* In no-grad use the stacked/folded weights are cached, keyed on the version counters of the
  tensors they come from (optimizer steps, ``load_state_dict``, ``apply_constraints`` and
  train-mode BN forwards all bump them; tensors swapped in with ``load_state_dict(assign=True)``
  are noticed too). Edits through ``param.data`` and fused optimizer steps bypass version counters:
  call ``invalidate()``, or ``invalidate(params)`` to drop only what was built from ``params`` (the
  trainer passes the optimizer's, so the frozen attention/TCN stacks survive fine-tuning steps).

Train/eval is read from the plain model's own submodules on every call (``model.train()``,
``model.eval()``, ``fast.eval()``, or freezing parts with ``model.temporal_conv_nets.eval()``).
Dropout uses the modules' current ``p``; its masks are drawn differently from the plain path's.
Inputs that need a gradient (saliency maps), window branches in mixed train/eval states and
BatchNorm without running stats fall back to ``model(x)``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .atcnet import ATCNet

__all__ = ["accelerate", "FastATCNet", "PreparedInputs", "PreparedBatch", "INPUT_CACHE_MAX_BYTES"]


def _bn_factor(bn: nn.modules.batchnorm._BatchNorm) -> float:
    """Exactly what nn.BatchNorm's forward does in train mode before calling F.batch_norm."""
    bn.num_batches_tracked.add_(1)
    return 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else bn.momentum


def _dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout with F.dropout's distribution; a thresholded uniform mask is cheaper on CPU."""
    if not training or p == 0.0:
        return x
    if p >= 1.0:
        return x * 0.0
    return x * torch.rand_like(x).ge_(p).mul_(1.0 / (1.0 - p))  # keep with prob 1-p, scaled


class _Conv1dFastGrad(torch.autograd.Function):
    """F.conv1d(x, w) (no padding, stride 1) whose weight gradient is one GEMM over unfolded x.

    oneDNN's weight-gradient kernel is slow for conv3's shape (16 taps, 16 -> 16 channels) on CPU.
    """

    @staticmethod
    def forward(ctx, x, w):
        ctx.save_for_backward(x, w)
        return F.conv1d(x, w)

    @staticmethod
    def backward(ctx, g):
        x, w = ctx.saved_tensors
        k = w.shape[-1]
        gx = gw = None
        if ctx.needs_input_grad[0]:
            gx = F.conv1d(F.pad(g, (k - 1, k - 1)), w.flip(-1).transpose(0, 1))
        if ctx.needs_input_grad[1]:
            bsz, c, _ = x.shape
            t = g.shape[-1]
            # (C*k, B*T) with time innermost, from a (C, B, T) copy of x: each row is copied from
            # contiguous time (a (B*T, C*k) layout gathers taps across channels: 1.4 vs 0.55 ms)
            xt = x.transpose(0, 1).contiguous()
            col = xt.unfold(2, k, 1).permute(0, 3, 1, 2).reshape(c * k, bsz * t)
            gw = (g.transpose(0, 1).reshape(-1, bsz * t) @ col.T).view(w.shape)
        return gx, gw


#: the most memory :meth:`FastATCNet.prepare` spends on cached per-window spectra (bytes); a larger
#: training set trains without the cache (same results, each batch transformed again)
INPUT_CACHE_MAX_BYTES = 256 * 2**20


class PreparedInputs:
    """What the CV block's first stage needs of each training window, computed once.

    Fine-tuning and pre-training show the same windows every epoch, and everything up to the first
    trainable op is a fixed function of a window: its channels' means, the rfft of the centred
    channels, and the data sums of the BN1 statistics (see :meth:`FastATCNet._data_pieces`).
    :meth:`batch` gathers a batch of them; passing the :class:`PreparedBatch` to the wrapper gives
    the same outputs and gradients as passing the raw windows ``X[idx]``.
    """

    def __init__(self, owner: FastATCNet, X: torch.Tensor, n: int, chunk: int = 64):
        self.owner_id = id(owner)
        self.X = X
        self.n = n
        nw, c, t = X.shape
        nf = n // 2 + 1
        kc = owner.kc
        cdt = torch.complex128 if X.dtype == torch.float64 else torch.complex64
        self.xf = torch.empty(c, nw, nf, dtype=cdt, device=X.device)  # (C, N, nf)
        self.mu = torch.empty(c, nw, dtype=X.dtype, device=X.device)  # (C, N)
        self.r = torch.empty(nw, kc, dtype=torch.float64, device=X.device)
        self.sx = torch.empty(nw, t, dtype=X.dtype, device=X.device)
        self.ymu = torch.empty(nw, t, dtype=X.dtype, device=X.device)
        self.musq = torch.empty(nw, dtype=torch.float64, device=X.device)
        self.musum = torch.empty(nw, dtype=torch.float64, device=X.device)
        with torch.inference_mode(False), torch.no_grad():
            for i in range(0, nw, chunk):
                xb = X[i : i + chunk]  # (b, C, T)
                mu = xb.mean(2, keepdim=True)  # (b, C, 1)
                xc = xb - mu
                xf = torch.fft.rfft(xc, n=n)  # (b, C, nf)
                self.xf[:, i : i + chunk] = xf.transpose(0, 1)
                self.mu[:, i : i + chunk] = mu[..., 0].T
                pw = xf.real.square() + xf.imag.square()  # (b, C, nf)
                self.r[i : i + chunk] = torch.fft.irfft(pw.sum(1), n=n)[:, :kc].double()
                self.sx[i : i + chunk] = xc.sum(1)
                self.ymu[i : i + chunk] = torch.bmm(mu.transpose(1, 2), xc)[:, 0]
                mu64 = mu[..., 0].double()
                self.musq[i : i + chunk] = mu64.square().sum(1)
                self.musum[i : i + chunk] = mu64.sum(1)

    @staticmethod
    def nbytes(owner: FastATCNet, shape, dtype=torch.float32) -> int:
        """Memory the cache of ``shape`` (N, C, T) windows takes."""
        nw, c, t = shape
        n = owner._fft_len(t)
        item = torch.empty((), dtype=dtype).element_size()
        return nw * (c * (n // 2 + 1) * 2 * item + c * item + owner.kc * 8 + 2 * t * item + 16)

    def batch(self, idx: torch.Tensor) -> PreparedBatch:
        """The prepared pieces of windows ``X[idx]``."""
        idx = torch.as_tensor(idx, dtype=torch.long, device=self.X.device)
        return PreparedBatch(self, idx)


class PreparedBatch:
    """A batch of :class:`PreparedInputs`: what ``FastATCNet`` accepts in place of ``X[idx]``."""

    def __init__(self, prep: PreparedInputs, idx: torch.Tensor):
        self.prep = prep
        self.x = prep.X.index_select(0, idx)  # (B, C, T) the raw windows, for every other path
        self.idx = idx
        self.shape = self.x.shape
        self.device = self.x.device
        self.dtype = self.x.dtype

    def spectra(self):
        """(C, B, 1) channel means and (C, B, nf) spectra of the centred channels."""
        p = self.prep
        return p.mu.index_select(1, self.idx).unsqueeze(2), p.xf.index_select(1, self.idx)

    def pieces(self, owner: FastATCNet, mu: torch.Tensor) -> tuple:
        """The batch's :meth:`FastATCNet._data_pieces`: sums of its windows' cached sums."""
        p, idx = self.prep, self.idx
        kc, pl = owner.kc, (owner.kc - 1) // 2
        b, c, t = self.shape
        xt = self.x.transpose(0, 1)  # (C, B, T)
        head = (xt[:, :, : 2 * kc] - mu).reshape(c * b, -1)
        tail = F.pad(xt[:, :, max(0, t - pl) :] - mu, (max(0, pl - t), 0)).reshape(c * b, -1)
        return (
            p.r.index_select(0, idx).sum(0),
            head,
            tail,
            p.sx.index_select(0, idx).double().sum(0),
            p.ymu.index_select(0, idx).double().sum(0),
            p.musq.index_select(0, idx).sum(),
            p.musum.index_select(0, idx).sum(),
        )


def _versions(tensors) -> tuple:
    return tuple([t._version for t in tensors])


class FastATCNet(nn.Module):
    """Batched, FFT-based evaluation of a plain ATCNet; see the module docstring."""

    def __init__(self, model: ATCNet):
        super().__init__()
        if not isinstance(model, ATCNet):
            raise TypeError("accelerate() expects a decoder.models.atcnet.ATCNet")
        self.model = model
        hp = model.hparams
        self.W = model.n_windows
        self.tw = model.tw
        self.f1 = hp["conv_block_n_filters"]
        self.d = hp["conv_block_depth_mult"]
        self.f2 = model.f2
        self.kc = hp["conv_block_kernel_length_1"]
        self.k3 = hp["conv_block_kernel_length_2"]
        self.p1 = hp["conv_block_pool_size_1"]
        self.p2 = hp["conv_block_pool_size_2"]
        self.heads = hp["att_num_heads"]
        self.hdim = hp["att_head_dim"]
        self.ft = hp["tcn_n_filters"]
        self.tk = hp["tcn_kernel_size"]
        self.depth = hp["tcn_depth"]
        self._collect_tensors()
        # per-position lists of the window modules whose train/eval state and p must agree
        self._att_drops = [ab.dropout for ab in model.attention_blocks]
        self._tcn_layers = [[tcn[i] for tcn in model.temporal_conv_nets] for i in range(self.depth)]
        self._tcn_bns = [[getattr(blk, name) for blk in layer] for layer in self._tcn_layers for name in ("bn1", "bn2")]
        self._tcn_drops = [
            [getattr(blk, name) for blk in layer] for layer in self._tcn_layers for name in ("drop1", "drop2")
        ]
        self._fft_cache: dict = {}
        self._geom_cache: dict = {}
        self._cache: dict = {}

    # ------------------------------------------------------------------ helpers
    def _collect_tensors(self) -> None:
        """The plain model's tensors each cached part derives from (re-collected if replaced)."""
        model = self.model
        cb = model.conv_block
        self._cb_tensors = [cb.temporal_conv.weight, cb.spatial_conv.weight, cb.conv3.weight] + [
            t
            for bn in (cb.bn1, cb.bn2, cb.bn3)
            for t in (bn.weight, bn.bias, bn.running_mean, bn.running_var, bn.num_batches_tracked)
        ]
        self._cb_params = [t for t in self._cb_tensors if t.is_floating_point() and isinstance(t, nn.Parameter)]
        self._att_tensors = [t for ab in model.attention_blocks for t in ab.parameters()]
        self._tcn_tensors = [
            t for tcn in model.temporal_conv_nets for t in list(tcn.parameters()) + list(tcn.buffers())
        ]
        self._head_tensors = [t for lin in model.max_norm_linears for t in lin.parameters()]
        self._att_params = self._att_tensors
        self._tcn_params = [t for tcn in model.temporal_conv_nets for t in tcn.parameters()]
        self._sentinels = (
            (cb.temporal_conv, "weight", cb.temporal_conv.weight),
            (model.temporal_conv_nets[-1][-1].bn2, "running_var", model.temporal_conv_nets[-1][-1].bn2.running_var),
            (model.max_norm_linears[-1], "weight", model.max_norm_linears[-1].weight),
            (model.attention_blocks[-1].w_o, "bias", model.attention_blocks[-1].w_o.bias),
        )

    def _check_tensors(self) -> None:
        for mod, name, t in self._sentinels:
            if getattr(mod, name) is not t:  # e.g. load_state_dict(assign=True) put new tensors in
                self._collect_tensors()
                self._cache.clear()
                return

    def invalidate(self, tensors=None) -> None:
        """Drop cached stacked/folded weights (needed after edits through ``.data`` or a fused
        optimizer step, which bypass version counters). With ``tensors`` (e.g. the optimizer's
        parameters) only the entries built from one of them go: a fine-tuning step keeps the
        frozen attention and TCN weights' stacks."""
        if tensors is None:
            self._cache.clear()
            return
        ids = {id(t) for t in tensors}
        for name in [k for k, v in self._cache.items() if not ids.isdisjoint(v[2])]:
            del self._cache[name]

    def _cached(self, name: str, tensors, build):
        try:
            key = (_versions(tensors), tensors[0].data_ptr(), tensors[0].dtype)
        except RuntimeError:  # inference tensors (a model built under inference_mode) have no versions
            return build()
        hit = self._cache.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]
        with torch.inference_mode(False), torch.no_grad():
            val = build()
        self._cache[name] = (key, val, frozenset(id(t) for t in tensors))
        return val

    @staticmethod
    def _needs_grad(params) -> bool:
        return torch.is_grad_enabled() and any(p.requires_grad for p in params)

    @staticmethod
    def _uniform(mods) -> tuple | None:
        first = mods[0]
        tr, p = first.training, getattr(first, "p", None)
        for m in mods:
            if m.training != tr or getattr(m, "p", None) != p:
                return None
        return tr, p

    def _fft_len(self, t: int) -> int:
        n = self._fft_cache.get(t)
        if n is None:
            n = self._fft_cache[t] = 1 << (t + self.kc - 2).bit_length()  # power of 2 >= T + Kc - 1
        return n

    # ------------------------------------------------------------------ CV block
    def _kernel_spectrum(self, k: torch.Tensor, n: int) -> torch.Tensor:
        """rfft of the flipped kernels (rows of k), so irfft(X * K)[pr:pr+T] is the 'same' correlation."""
        return torch.fft.rfft(k.flip(-1), n=n)

    def _temporal_filter(self, s: torch.Tensor, kspec: torch.Tensor, n: int) -> torch.Tensor:
        # s: (B, F2, T); kspec: (F2, n//2+1) -> "same" correlation with the Kc-tap kernels (B, F2, T)
        t = s.shape[-1]
        pr = self.kc - 1 - (self.kc - 1) // 2
        full = torch.fft.irfft(torch.fft.rfft(s, n=n) * kspec, n=n)  # (B, F2, n), linear conv
        return full[..., pr : pr + t]

    def _folded_cv(self):
        cb = self.model.conv_block
        bn1, bn2 = cb.bn1, cb.bn2
        a1 = bn1.weight / torch.sqrt(bn1.running_var + bn1.eps)  # (F1,)
        b1 = bn1.bias - a1 * bn1.running_mean
        a2 = bn2.weight / torch.sqrt(bn2.running_var + bn2.eps)  # (F2,)
        b2 = bn2.bias - a2 * bn2.running_mean
        wsp = cb.spatial_conv.weight.reshape(self.f2, -1)  # (F2, C)
        fj = torch.arange(self.f2, device=wsp.device) // self.d  # filter of each F2 channel
        k = cb.temporal_conv.weight.reshape(self.f1, self.kc)[fj] * (a1[fj] * a2)[:, None]  # (F2, Kc)
        bias = a2 * b1[fj] * wsp.sum(1) + b2  # (F2,)
        bn3 = cb.bn3
        a3 = bn3.weight / torch.sqrt(bn3.running_var + bn3.eps)
        w3 = cb.conv3.weight.reshape(self.f2, self.f2, self.k3) * a3[:, None, None]
        b3 = bn3.bias - a3 * bn3.running_mean
        return wsp.contiguous(), k.contiguous(), bias.contiguous(), w3.contiguous(), b3.contiguous(), {}

    def _bn1_geometry(self, t: int, device):
        """Data-independent parts of the BN1 statistics for input length t (cached)."""
        g = self._geom_cache.get((t, device))
        if g is None:
            kc = self.kc
            pl = (kc - 1) // 2
            tau = torch.arange(kc, dtype=torch.int64, device=device)
            # window [tau, tau+T) of xp overlaps x (xp[pl:pl+T]) on x indices [lo1, hi1)
            lo1 = (tau - pl).clamp(min=0)
            hi1 = (tau - pl + t).clamp(max=t)
            cnt1 = (hi1 - lo1).clamp(min=0).double()  # E1[tau]
            # for t in [0,T): e[t+tau'] = 1  <=>  t in [lo2, hi2)
            lo2 = (pl - tau).clamp(min=0)
            hi2 = (pl + t - tau).clamp(max=t)
            ov = (torch.minimum(hi2[:, None], hi2[None, :]) - torch.maximum(lo2[:, None], lo2[None, :])).clamp(min=0)
            # A[tau, tau'] = sum_{t in [lo2(tau'), hi2(tau'))} y[t + tau - pl], y zero outside [0, T)
            ia = (hi2[None, :] + tau[:, None] - pl).clamp(0, t)
            ib = (lo2[None, :] + tau[:, None] - pl).clamp(0, t)
            valid = (hi2 > lo2)[None, :].expand(kc, kc)
            g = self._geom_cache[(t, device)] = (lo1, hi1, cnt1, ov.double(), ia, ib, valid)
        return g

    @staticmethod
    def _edge_gram(a: torch.Tensor, rows: int, kc: int) -> torch.Tensor:
        """E[s, l] = sum_m a[m, s] a[m, s + l] for s < rows, l < kc (a zero beyond its end)."""
        need = rows + kc - 1
        if a.shape[1] < need:
            a = F.pad(a, (0, need - a.shape[1]))
        e = a[:, :rows].T @ a[:, :need]  # (rows, rows + kc - 1)
        return e.as_strided((rows, kc), (need + 1, 1))

    def _data_pieces(self, xc: torch.Tensor, mu: torch.Tensor, xf: torch.Tensor, n: int) -> tuple:
        """Per-series data sums that the BN1 statistics need, from M centred series.

        xc: (M, T) per-series centred data, mu: (M,) the series means (x = xc + mu), xf = rfft(xc, n)
        with n >= T + Kc - 1. Returns (r, head, tail, sx, ymu, musq, musum): r (Kc,) float64, the
        autocorrelation sum_m sum_t xc[t] xc[t+l] for lags 0..Kc-1 (Parseval); head = xc[:, :2 Kc]
        and tail = xp[:, T:T+pl] (the edge samples the Gram's edge terms need); sx (T,) = sum_m xc,
        ymu (T,) = sum_m mu_m xc_m, musq = sum_m mu_m^2 and musum = sum_m mu_m, all float64.
        Every piece is a sum over series, so a batch's pieces are the sums of its windows' pieces.
        """
        kc = self.kc
        pl = (kc - 1) // 2
        t = xc.shape[1]
        nf = xf.shape[-1]
        pw = torch.view_as_real(xf).reshape(-1, 2 * nf).square().sum(0).view(nf, 2).sum(1)  # sum_m |X_m|^2
        r = torch.fft.irfft(pw, n=n)[:kc].double()
        head = xc[:, : 2 * kc]
        tail = F.pad(xc[:, max(0, t - pl) :], (max(0, pl - t), 0))  # tail[:, i] = xp[T + i], i < pl
        mu64 = mu.double()
        return (
            r,
            head,
            tail,
            xc.sum(0).double(),
            (mu @ xc).double(),
            mu64.square().sum(),
            mu64.sum(),
        )

    def _bn1_batch_stats(self, pieces: tuple, k: torch.Tensor, shape):
        """Mean and biased variance over (batch, time, channel) of conv1(x) per filter, without conv1.

        ``pieces`` are :meth:`_data_pieces`' sums over the batch's B*C series; k: (F1, Kc) kernels
        (grad flows). Returns float64 (F1,) mean and variance, and the element count.
        With xp = x zero-padded "same"-style: sum z_f = k_f . S and sum z_f^2 = k_f^T G k_f with
        S[tau] = sum_{m,t<T} xp[m, t+tau] and G[tau,tau'] = sum_{m,t<T} xp[m, t+tau] xp[m, t+tau'].
        The float32 parts only see the centred fluctuations; the mu_m terms are added back exactly
        in float64.
        """
        kc = self.kc
        pl = (kc - 1) // 2
        b, c, t = shape
        r, head, tail, sx, ymu, musq, musum = pieces
        lo1, hi1, cnt1, ov, ia, ib, valid = self._bn1_geometry(t, r.device)
        with torch.no_grad():
            # G[tau+1, tau'+1] - G[tau, tau'] = xp[T+tau] xp[T+tau'] - xp[tau] xp[tau'] (summed over m)
            hd = r.new_zeros(kc - 1, kc)  # H[s,l] = sum_m xp[s] xp[s+l]
            if kc - 1 - pl > 0:
                hd[pl:] = self._edge_gram(head, kc - 1 - pl, kc).double()
            tl = r.new_zeros(kc - 1, kc)  # Tl[s,l] = sum_m xp[T+s] xp[T+s+l]
            if pl > 0:
                tl[:pl] = self._edge_gram(tail, pl, kc).double()
            cum = F.pad(torch.cumsum(tl - hd, 0), (0, 0, 1, 0))  # C[tau] = sum_{s<tau} (Tl - H)[s]
            dmat = r[None, :] + cum - cum[pl]  # D[tau, l] = G[tau, tau+l]; tau=pl is R
            z = dmat.new_zeros(kc, 2 * kc)
            z.as_strided((kc, kc), (2 * kc + 1, 1)).copy_(dmat)
            up = z[:, :kc]
            g = up + up.T - torch.diag(dmat[:, 0])  # (Kc, Kc), centred data
            # window sums of the centred data
            csx = F.pad(torch.cumsum(sx, 0), (1, 0))  # (T+1,)
            s_win = csx[hi1] - csx[lo1]  # (Kc,)
            # ---- mean terms, float64: xp = xcp + mu * e with e the indicator of x's support
            csy = F.pad(torch.cumsum(ymu, 0), (1, 0))  # y[t] = sum_m mu_m xc_m[t]
            cross = torch.where(valid, csy[ia] - csy[ib], 0.0)  # A[tau,tau'] = sum_t ycp[t+tau] e[t+tau']
            g = g + cross + cross.T + musq * ov
            s_win = s_win + musum * cnt1
        kd = k.double()
        nel = b * c * t
        mean = kd @ s_win / nel  # (F1,)
        ex2 = ((kd @ g) * kd).sum(1) / nel
        return mean, ex2 - mean * mean, nel

    def _conv_block(self, x: torch.Tensor) -> torch.Tensor:
        cb = self.model.conv_block
        b, c, t = x.shape
        n = self._fft_len(t)
        flags = tuple(m.training for m in (cb.bn1, cb.bn2, cb.bn3))
        folded = not any(flags) and not self._needs_grad(self._cb_params)
        if folded:
            wsp, k, bias, w3, b3, spec = self._cached("cv", self._cb_tensors, self._folded_cv)
            kspec = spec.get(n)
            if kspec is None:
                with torch.inference_mode(False), torch.no_grad():
                    kspec = spec[n] = self._kernel_spectrum(k, n)
            if isinstance(x, PreparedBatch):
                x = x.x
            s = torch.matmul(wsp, x)  # (B, F2, T) spatial mix first
            y = self._temporal_filter(s, kspec, n) + bias[:, None]  # (B, F2, T) = BN2(dw(BN1(conv1)))
            y = F.avg_pool1d(F.elu(y), self.p1)  # (B, F2, T//P1)
        else:
            y = self._cv_front_live(x, n)  # (F2, B, T)
            y = F.avg_pool1d(F.elu(y), self.p1).transpose(0, 1)  # (B, F2, T//P1)
        y = _dropout(y, cb.drop1.p, cb.drop1.training)
        pad3 = ((self.k3 - 1) // 2, self.k3 - 1 - (self.k3 - 1) // 2)
        if folded:
            y = F.conv1d(F.pad(y, pad3), w3, b3)  # (B, F2, T//P1) conv3 + BN3
        else:
            y = _Conv1dFastGrad.apply(F.pad(y, pad3), cb.conv3.weight.squeeze(-1))
            bn3 = cb.bn3
            y = F.batch_norm(
                y,
                bn3.running_mean,
                bn3.running_var,
                bn3.weight,
                bn3.bias,
                bn3.training,
                _bn_factor(bn3) if bn3.training else 0.0,
                bn3.eps,
            )
        y = _dropout(F.avg_pool1d(F.elu(y), self.p2), cb.drop2.p, cb.drop2.training)  # (B, F2, Tc)
        return y

    def _ones_spectrum(self, t: int, n: int, dtype, device) -> torch.Tensor:
        key = ("ones", t, n, dtype, device)
        e = self._geom_cache.get(key)
        if e is None:
            e = self._geom_cache[key] = torch.fft.rfft(torch.ones(t, dtype=dtype, device=device), n=n)
        return e

    def _cv_front_live(self, x: torch.Tensor, n: int) -> torch.Tensor:
        """temporal conv -> BN1 -> depthwise conv -> BN2 with autograd, BN in either mode.

        Works in a (F2, B, time) layout so the spatial mix is one complex GEMM over (C, B * nf).
        Returns (F2, B, T).
        """
        cb = self.model.conv_block
        bn1, bn2 = cb.bn1, cb.bn2
        b, c, t = x.shape
        k = cb.temporal_conv.weight.reshape(self.f1, self.kc)  # (F1, Kc)
        wsp = cb.spatial_conv.weight.reshape(self.f2, c)  # (F2, C)
        fj = torch.arange(self.f2, device=x.device) // self.d
        if isinstance(x, PreparedBatch):
            with torch.no_grad():
                mu, xf = x.spectra()  # (C, B, 1), (C, B, nf): computed once per window by prepare()
                pieces = x.pieces(self, mu.view(c, b, 1)) if bn1.training else None
            x = x.x
        else:
            with torch.no_grad():  # the data needs no grad
                mu = x.detach().mean(2).T.contiguous().unsqueeze(2)  # (C, B, 1) series means
                xc = torch.empty(c, b, t, dtype=x.dtype, device=x.device)
                torch.sub(x.detach().transpose(0, 1), mu, out=xc)  # (C, B, T) centred series
                xf = torch.fft.rfft(xc, n=n)  # (C, B, nf)
                pieces = None
                if bn1.training:
                    pieces = self._data_pieces(xc.view(c * b, t), mu.view(c * b), xf.view(c * b, -1), n)
        if bn1.training:
            mean, var, nel = self._bn1_batch_stats(pieces, k, (b, c, t))
            with torch.no_grad():
                mom = _bn_factor(bn1)
                bn1.running_mean.mul_(1 - mom).add_(mean.to(bn1.running_mean.dtype), alpha=mom)
                bn1.running_var.mul_(1 - mom).add_((var * (nel / max(nel - 1, 1))).to(bn1.running_var.dtype), alpha=mom)
            a1 = bn1.weight.double() / torch.sqrt(var + bn1.eps)
            b1 = (bn1.bias.double() - a1 * mean).to(x.dtype)
            a1 = a1.to(x.dtype)
        else:
            a1 = bn1.weight / torch.sqrt(bn1.running_var + bn1.eps)
            b1 = bn1.bias - a1 * bn1.running_mean
        # s = W x (spatial mix first) in the frequency domain: x = xc + mu, so
        # corr(k, s) = irfft(K * W rfft(xc)) + (W mu) * h with h = corr(k, 1_T) (the filter's DC response)
        nf = xf.shape[-1]
        sspec = torch.mm(wsp.to(xf.dtype), xf.view(c, b * nf)).view(self.f2, b, nf)  # (F2, B, nf)
        kspec = self._kernel_spectrum(k[fj] * a1[fj, None], n)  # (F2, nf) BN1 scale folded in
        pr = self.kc - 1 - (self.kc - 1) // 2
        y = torch.fft.irfft(sspec * kspec.unsqueeze(1), n=n)[..., pr : pr + t]  # (F2, B, T) "same" correlation
        h = torch.fft.irfft(kspec * self._ones_spectrum(t, n, x.dtype, x.device), n=n)[:, pr : pr + t]  # (F2, T)
        wmu = torch.mm(wsp, mu.view(c, b))  # (F2, B)
        y = torch.addcmul(y, wmu.unsqueeze(2), h.unsqueeze(1))  # (F2, B, T) contiguous
        shift1 = b1[fj] * wsp.sum(1)  # (F2,) BN1 shift through the mix
        if bn2.training:
            # BN over (B, T) per channel: native kernel on a (1, F2, B, T) view. A per-channel shift
            # cancels in train-mode BN, so shift1 only enters the running mean (and, times 0, the graph):
            # pre-adding mom/(1-mom) * shift1 makes the kernel's (1-mom)*rm + mom*mean(y) come out right.
            mom = _bn_factor(bn2)
            if mom < 1.0:
                with torch.no_grad():
                    bn2.running_mean.add_(shift1.detach(), alpha=mom / (1.0 - mom))
                return F.batch_norm(
                    y.unsqueeze(0),
                    bn2.running_mean,
                    bn2.running_var,
                    bn2.weight,
                    bn2.bias + 0.0 * shift1,
                    True,
                    mom,
                    bn2.eps,
                ).squeeze(0)  # (F2, B, T)
            var2, mean2 = torch.var_mean(y, dim=(1, 2), unbiased=False)
            with torch.no_grad():
                cnt = y.shape[1] * y.shape[2]
                bn2.running_mean.copy_(mean2 + shift1)
                bn2.running_var.copy_(var2 * (cnt / max(cnt - 1, 1)))
            a2 = bn2.weight / torch.sqrt(var2 + bn2.eps)
            return torch.addcmul((bn2.bias - a2 * mean2 + 0.0 * shift1)[:, None, None], y, a2[:, None, None])
        a2 = bn2.weight / torch.sqrt(bn2.running_var + bn2.eps)
        c2 = bn2.bias + a2 * (shift1 - bn2.running_mean)
        return torch.addcmul(c2[:, None, None], y, a2[:, None, None])  # (F2, B, T)

    # ------------------------------------------------------------------ window branches
    def _stack_att(self):
        abs_ = self.model.attention_blocks
        wqkv = torch.stack([torch.cat([ab.w_q.weight, ab.w_k.weight, ab.w_v.weight], 0) for ab in abs_])  # (W, 3I, F2)
        bqkv = torch.stack([torch.cat([ab.w_q.bias, ab.w_k.bias, ab.w_v.bias], 0) for ab in abs_])  # (W, 3I)
        wo = torch.stack([ab.w_o.weight for ab in abs_])  # (W, F2, I)
        bo = torch.stack([ab.w_o.bias for ab in abs_])  # (W, F2)
        ln = None
        if abs_[0].layer_norm is not None:
            ln = (
                torch.stack([ab.layer_norm.weight for ab in abs_]),
                torch.stack([ab.layer_norm.bias for ab in abs_]),
                abs_[0].layer_norm.eps,
            )
        return (
            wqkv.transpose(1, 2).contiguous(),
            bqkv[:, None, :].contiguous(),
            wo.transpose(1, 2).contiguous(),
            bo[:, None, :].contiguous(),
            ln,
        )

    def _stack_tcn(self):
        """Stacked TCN weights for the train-mode path (grouped conv1d, BN over W*F_T channels)."""
        out = []
        for layer in self._tcn_layers:
            blk = []
            for cname, bname in (("conv1", "bn1"), ("conv2", "bn2")):
                bns = [getattr(m, bname) for m in layer]
                blk.append(
                    (
                        torch.cat([getattr(m, cname).weight for m in layer]),  # (W*F_T, in, k)
                        torch.cat([getattr(m, cname).bias for m in layer]),
                        torch.cat([bn.weight for bn in bns]),
                        torch.cat([bn.bias for bn in bns]),
                        torch.cat([bn.running_mean for bn in bns]),
                        torch.cat([bn.running_var for bn in bns]),
                        bns,
                    )
                )
            blk.append(
                None
                if layer[0].reshape is None
                else (torch.cat([m.reshape.weight for m in layer]), torch.cat([m.reshape.bias for m in layer]))
            )
            out.append(blk)
        return out

    def _stack_tcn_folded(self):
        """Eval-mode TCN weights, BN folded in, as per-window matrices for baddbmm.

        conv (F_o, F_i, k) of window w -> (k * F_i, F_o) acting on [x(t - (k-1)d), ..., x(t)] features.
        """
        out = []
        for layer in self._tcn_layers:
            blk = []
            for cname, bname in (("conv1", "bn1"), ("conv2", "bn2")):
                w = torch.stack([getattr(m, cname).weight for m in layer])  # (W, F_o, F_i, k)
                bias = torch.stack([getattr(m, cname).bias for m in layer])  # (W, F_o)
                bns = [getattr(m, bname) for m in layer]
                a = torch.stack([bn.weight / torch.sqrt(bn.running_var + bn.eps) for bn in bns])  # (W, F_o)
                shift = torch.stack(
                    [bn.bias - bn.weight / torch.sqrt(bn.running_var + bn.eps) * bn.running_mean for bn in bns]
                )
                wm = (w * a[:, :, None, None]).permute(0, 3, 2, 1).reshape(self.W, -1, w.shape[1])  # (W, k*F_i, F_o)
                blk.append((wm.contiguous(), (bias * a + shift).unsqueeze(1).contiguous()))  # bias (W, 1, F_o)
            if layer[0].reshape is not None:
                rw = torch.stack([m.reshape.weight.squeeze(-1) for m in layer]).transpose(1, 2)  # (W, F_i, F_o)
                rb = torch.stack([m.reshape.bias for m in layer]).unsqueeze(1)
                blk.append((rw.contiguous(), rb.contiguous()))
            else:
                blk.append(None)
            out.append(blk)
        return out

    def _tcn_eval(self, x: torch.Tensor, blocks, tcn_drop_flags) -> torch.Tensor:
        """TCNs with BN in eval mode (folded); dropout as flagged (active while fine-tuning).

        x: (W, B, Tw, F2) -> last time step (W, B, F_T)."""
        wn, bsz, tw, _ = x.shape
        h = x  # (W, B, Tw, F)
        k = self.tk
        for i, blk in enumerate(blocks):
            dil = 2**i
            last = i == len(blocks) - 1
            out = h
            for j in range(2):
                wm, bias = blk[j]
                hp = F.pad(out, (0, 0, (k - 1) * dil, 0))  # (W, B, (k-1)d + Tw, F) causal pad
                if last and j == 1:  # only the final step is used
                    col = torch.cat([hp[:, :, tw - 1 + q * dil] for q in range(k)], -1)  # (W, B, k*F)
                    out = torch.baddbmm(bias, col, wm)  # (W, B, F_T)
                else:
                    col = torch.cat([hp[:, :, q * dil : q * dil + tw] for q in range(k)], -1)  # (W, B, Tw, k*F)
                    out = torch.baddbmm(bias, col.view(wn, bsz * tw, -1), wm).view(wn, bsz, tw, -1)
                dtr, dp = tcn_drop_flags[2 * i + j]
                out = _dropout(F.elu(out), dp, dtr)
            res = h[:, :, -1] if last else h  # (W, B, [Tw,] F)
            if blk[2] is not None:
                rw, rb = blk[2]
                res = torch.baddbmm(rb, res.reshape(wn, -1, res.shape[-1]), rw).view(out.shape)
            h = F.elu(res + out)  # (W, B, [Tw,] F_T)
        return h  # (W, B, F_T)

    def _stack_heads(self):
        lins = self.model.max_norm_linears
        w = torch.stack([lin.weight for lin in lins])  # (W, O, F_T)
        b = torch.stack([lin.bias for lin in lins])  # (W, O)
        return w.transpose(1, 2).reshape(self.W * self.ft, -1) / self.W, b.mean(0)

    def _windows(self, feats: torch.Tensor, att_flag, tcn_bn_flags, tcn_drop_flags) -> torch.Tensor:
        bsz = feats.shape[0]
        wn, tw, ft = self.W, self.tw, self.ft
        # ---- attention, all windows at once
        if self._needs_grad(self._att_params):
            wqkv, bqkv, wo, bo, ln = self._stack_att()
        else:
            wqkv, bqkv, wo, bo, ln = self._cached("att", self._att_tensors, self._stack_att)
        # window w = time steps [w, w+Tw) of the CV block output, laid out (W, B*Tw, F2) so each
        # projection is one batched GEMM over the windows
        xw = feats.unfold(2, tw, 1)[:, :, :wn].permute(2, 0, 3, 1).reshape(wn, bsz * tw, self.f2)
        h = xw
        if ln is not None:
            h = F.layer_norm(xw, (self.f2,), eps=ln[2]) * ln[0][:, None, :] + ln[1][:, None, :]
        qkv = torch.baddbmm(bqkv, h, wqkv)  # (W, B*Tw, 3*H*d)
        qkv = qkv.view(wn, bsz, tw, 3, self.heads, self.hdim).permute(3, 0, 1, 4, 2, 5)  # (3, W, B, H, Tw, d)
        q, k, v = qkv[0], qkv[1], qkv[2]
        att = torch.softmax(
            torch.matmul(q, k.transpose(-2, -1)) * (1.0 / math.sqrt(self.hdim)), dim=-1
        )  # (W,B,H,Tw,Tw)
        o = torch.matmul(att, v).transpose(2, 3).reshape(wn, bsz * tw, -1)  # (W, B*Tw, H*d)
        o = torch.baddbmm(bo, o, wo)  # (W, B*Tw, F2)
        x = (xw + _dropout(o, att_flag[1], att_flag[0])).view(wn, bsz, tw, self.f2)  # (W, B, Tw, F2)
        if not any(tcn_bn_flags):  # BN folded into the convs (inference, or frozen while fine-tuning)
            if self._needs_grad(self._tcn_params):
                blocks = self._stack_tcn_folded()
            else:
                blocks = self._cached("tcn", self._tcn_tensors, self._stack_tcn_folded)
            last = self._tcn_eval(x, blocks, tcn_drop_flags).transpose(0, 1).reshape(bsz, wn * ft)  # (B, W*F_T)
        else:
            last = self._tcn_train(x, tcn_bn_flags, tcn_drop_flags)  # (B, W*F_T)
        # ---- heads: mean_w (W_w h_w + b_w) as one matmul
        if self._needs_grad(self._head_tensors):
            hw, hb = self._stack_heads()
        else:
            hw, hb = self._cached("heads", self._head_tensors, self._stack_heads)
        return torch.addmm(hb, last, hw)  # (B, n_outputs)

    def _tcn_train(self, x: torch.Tensor, tcn_bn_flags, tcn_drop_flags) -> torch.Tensor:
        """TCNs as grouped convs (channel index w * F + f), BN in either mode. Returns (B, W*F_T)."""
        wn, bsz, tw, _ = x.shape  # x: (W, B, Tw, F2)
        ft = self.ft
        h = x.permute(1, 0, 3, 2).reshape(bsz, wn * self.f2, tw)  # (B, W*F2, Tw)
        for i, blk in enumerate(self._stack_tcn()):
            dil = 2**i
            pad = (self.tk - 1) * dil
            out = h
            for j in range(2):
                w_, b_, g, be, rm, rv, bns = blk[j]
                out = F.conv1d(F.pad(out, (pad, 0)), w_, b_, dilation=dil, groups=wn)  # (B, W*F_T, Tw)
                tr = tcn_bn_flags[2 * i + j]
                mom = 0.0
                if tr:
                    mom = bns[0].momentum
                    with torch.no_grad():
                        torch._foreach_add_([bn.num_batches_tracked for bn in bns], 1)
                    if mom is None:
                        mom = 1.0 / float(bns[0].num_batches_tracked)
                out = F.batch_norm(out, rm, rv, g, be, tr, mom, bns[0].eps)
                if tr:  # write the updated running stats back into each window's own buffers
                    with torch.no_grad():
                        torch._foreach_copy_([bn.running_mean for bn in bns], list(rm.split(ft)))
                        torch._foreach_copy_([bn.running_var for bn in bns], list(rv.split(ft)))
                dtr, dp = tcn_drop_flags[2 * i + j]
                out = _dropout(F.elu(out), dp, dtr)
            res = h if blk[2] is None else F.conv1d(h, blk[2][0], blk[2][1], groups=wn)
            h = F.elu(res + out)  # (B, W*F_T, Tw)
        return h[:, :, -1]  # (B, W*F_T)

    # ------------------------------------------------------------------ forward
    def prepare(self, X: torch.Tensor, max_bytes: int | None = None) -> PreparedInputs | None:
        """Cache the data-only pieces of the windows ``X`` (N, C, T) for repeated epochs.

        Returns None (train on ``X[idx]`` as before) when the cache would take more than
        ``max_bytes`` (default :data:`INPUT_CACHE_MAX_BYTES`) or ``X`` does not suit the fast path.
        ``fast(prep.batch(idx))`` equals ``fast(X[idx])``; ``X`` must not change while it is used.
        """
        m = self.model
        cap = INPUT_CACHE_MAX_BYTES if max_bytes is None else max_bytes
        if (
            not isinstance(X, torch.Tensor)
            or X.dim() != 3
            or X.shape[1] != m.n_chans
            or X.shape[2] // self.p1 // self.p2 != m.tc
            or not X.is_floating_point()
            or X.requires_grad
            or PreparedInputs.nbytes(self, X.shape, X.dtype) > cap
        ):
            return None
        return PreparedInputs(self, X.contiguous(), self._fft_len(X.shape[2]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = self.model
        prep = None
        if isinstance(x, PreparedBatch):
            if x.prep.owner_id != id(self) or x.prep.n != self._fft_len(x.shape[2]):
                raise ValueError("this PreparedBatch was prepared by another model")
            prep, x = x, x.x
        if x.dim() != 3 or x.shape[1] != m.n_chans or x.shape[2] // self.p1 // self.p2 != m.tc:
            return m(x)  # let the plain module raise (or handle) unusual inputs
        if x.requires_grad and torch.is_grad_enabled():
            return m(x)  # the fast CV block treats the input as data (no input gradient)
        att_flag = self._uniform(self._att_drops)
        tcn_bn = [self._uniform(bns) for bns in self._tcn_bns]
        tcn_drop = [self._uniform(ds) for ds in self._tcn_drops]
        if (
            att_flag is None
            or any(f is None for f in tcn_bn)
            or any(f is None for f in tcn_drop)
            or not all(
                bn.track_running_stats and bn.running_mean is not None
                for bn in (m.conv_block.bn1, m.conv_block.bn2, m.conv_block.bn3)
            )
        ):
            return m(x)
        self._check_tensors()
        feats = self._conv_block(x if prep is None else prep)  # (B, F2, Tc)
        return self._windows(feats, att_flag, tuple(f[0] for f in tcn_bn), tcn_drop)


def accelerate(model: ATCNet) -> FastATCNet:
    """Wrap ``model`` in a :class:`FastATCNet` that shares its parameters and buffers."""
    if isinstance(model, FastATCNet):
        return model
    return FastATCNet(model)
