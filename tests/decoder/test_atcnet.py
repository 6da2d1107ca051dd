"""ATCNet (decoder/models/atcnet.py) and its accelerated path (decoder/models/fast_atcnet.py)."""

import copy
import json

import pytest
import torch

from decoder.models import ATCNet
from decoder.models.fast_atcnet import accelerate

pytestmark = pytest.mark.filterwarnings("ignore:Using padding='same' with even kernel lengths")


@pytest.fixture(autouse=True)
def _threads():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # the CI box is small and shared
    torch.manual_seed(0)
    yield
    torch.set_num_threads(n)


def n_params(m):
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


def randomise_bn(m):
    """Non-trivial BN affine params and running stats so folding/statistics errors show."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                mod.running_mean.copy_(torch.randn(mod.num_features, generator=g) * 0.1)
                mod.running_var.copy_(torch.rand(mod.num_features, generator=g) * 1.5 + 0.5)
                mod.weight.copy_(1 + 0.2 * torch.randn(mod.num_features, generator=g))
                mod.bias.copy_(0.2 * torch.randn(mod.num_features, generator=g))
    return m


def no_dropout(**kw):
    return dict(conv_block_dropout=0.0, att_dropout=0.0, tcn_dropout=0.0, **kw)


# ---------------------------------------------------------------------------- the plain module
def test_parameter_counts():
    assert n_params(ATCNet()) == 71_000
    assert n_params(ATCNet.original()) == 113_732


def test_shapes_and_window_geometry():
    m = ATCNet().eval()
    assert (m.tc, m.tw) == (31, 17)
    assert m(torch.randn(3, 16, 1750)).shape == (3, 4)
    o = ATCNet.original().eval()
    assert (o.tc, o.tw) == (20, 16)
    assert o(torch.randn(2, 22, 1125)).shape == (2, 4)
    assert len(m.attention_blocks) == len(m.temporal_conv_nets) == len(m.max_norm_linears) == 15
    s = ATCNet(n_chans=8, n_times=1000)
    assert (s.tc, s.tw) == (17, 3)
    with pytest.raises(ValueError):
        ATCNet(n_times=500)  # Tc = 8 < 15 windows


def test_max_norm_constraint_applied_on_demand_only():
    m = ATCNet().eval()
    with torch.no_grad():
        for lin in m.max_norm_linears:
            lin.weight.mul_(50.0)
        m.max_norm_linears[0].weight[1].fill_(0.01)  # a row already inside the ball stays as it is
    small_row = m.max_norm_linears[0].weight[1].clone()
    before = [lin.weight.clone() for lin in m.max_norm_linears]
    m(torch.randn(2, 16, 1750))  # forward never renormalises
    assert all(torch.equal(b, lin.weight) for b, lin in zip(before, m.max_norm_linears))
    m.apply_constraints()
    for lin in m.max_norm_linears:
        norms = lin.weight.norm(dim=1)
        assert torch.all(norms <= 0.25 + 1e-5)
    assert torch.allclose(m.max_norm_linears[0].weight.norm(dim=1)[0], torch.tensor(0.25), atol=1e-5)
    assert torch.equal(m.max_norm_linears[0].weight[1], small_row)


def test_hparams_round_trip():
    for m in (ATCNet(n_chans=8, n_times=1000, tcn_dropout=0.1), ATCNet.original()):
        m = randomise_bn(m).eval()
        hp = json.loads(json.dumps(m.hparams))
        m2 = ATCNet(**hp).eval()
        m2.load_state_dict(m.state_dict())
        x = torch.randn(2, m.n_chans, m.n_times)
        with torch.no_grad():
            assert torch.equal(m(x), m2(x))


# ---------------------------------------------------------------------------- accelerated path
@pytest.mark.parametrize(
    "make, shape",
    [
        (lambda: ATCNet(), (3, 16, 1750)),
        (lambda: ATCNet.original(), (2, 22, 1125)),
        (lambda: ATCNet(n_chans=8, n_times=1000), (2, 8, 1000)),
        (lambda: ATCNet(n_chans=3, n_times=1130, conv_block_kernel_length_1=65), (2, 3, 1130)),
    ],
)
def test_accelerated_equals_plain_in_eval(make, shape):
    m = randomise_bn(make()).eval()
    f = accelerate(m)
    x = torch.randn(*shape) * 3 + 1
    with torch.no_grad():
        ref = m(x)
        assert (f(x) - ref).abs().max() < 1e-5
    with torch.inference_mode():
        assert (f(x) - ref).abs().max() < 1e-5
        assert (f(x[:1]) - ref[:1]).abs().max() < 1e-5  # single window


def _train_pair(make, dtype=torch.float32):
    m = randomise_bn(make()).to(dtype).train()
    m2 = copy.deepcopy(m)
    return m, m2, accelerate(m2)


def _step(net, model, x, y):
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    out = net(x)
    loss = torch.nn.functional.cross_entropy(out, y)
    opt.zero_grad()
    loss.backward()
    grads = {n: None if p.grad is None else p.grad.clone() for n, p in model.named_parameters()}
    opt.step()
    model.apply_constraints()
    return out, grads


@pytest.mark.parametrize(
    "make, shape",
    [
        (lambda: ATCNet(**no_dropout()), (6, 16, 1750)),
        (lambda: ATCNet.original(**no_dropout()), (6, 22, 1125)),
    ],
)
def test_accelerated_equals_plain_in_train_mode(make, shape):
    m, m2, f = _train_pair(make)
    x = torch.randn(*shape) * 4 + 2  # channel offsets exercise the BN1 statistics
    y = torch.arange(shape[0]) % 4
    out1, g1 = _step(m, m, x, y)
    out2, g2 = _step(f, m2, x, y)
    assert (out1 - out2).abs().max() < 1e-5
    gmax = max(g.norm() for g in g1.values())
    for name, ga in g1.items():
        gb = g2[name]
        if ga.norm() < 1e-3 * gmax:
            # mathematically ~0 (conv bias before train-mode BN, key bias under softmax, BN1 affine before
            # train-mode BN2): both paths only hold rounding noise there
            assert gb is None or (gb - ga).norm() < 1e-4 * gmax, name
            continue
        assert (gb - ga).norm() <= 1e-4 * ga.norm(), name
    for (name, b1), b2 in zip(m.named_buffers(), m2.buffers()):  # BN running stats, per window
        assert torch.allclose(b1.double(), b2.double(), rtol=1e-5, atol=1e-6), name
    assert int(m2.temporal_conv_nets[-1][-1].bn2.num_batches_tracked) == 1
    # one optimizer step later the two models still agree
    m.eval(), m2.eval()
    with torch.no_grad():
        assert (m(x) - f(x)).abs().max() < 1e-5


def test_train_mode_float64_gradients_match_tightly():
    m, m2, f = _train_pair(lambda: ATCNet(**no_dropout()), torch.float64)
    x = torch.randn(4, 16, 1750, dtype=torch.float64) + 3.0
    m(x).square().sum().backward()
    f(x).square().sum().backward()
    for (name, p), q in zip(m.named_parameters(), m2.parameters()):
        if p.grad.norm() > 1e-8:
            assert (p.grad - q.grad).norm() <= 1e-8 * p.grad.norm(), name


def test_fine_tuning_configuration_matches():
    """conv_block + heads trainable, frozen attention/TCN with BN in eval (the trainer's fine-tuning)."""
    m, m2, f = _train_pair(lambda: ATCNet.original(conv_block_dropout=0.0))
    for mod in (m, m2):
        for n, p in mod.named_parameters():
            p.requires_grad_(n.startswith(("conv_block.", "max_norm_linears.")))
        mod.attention_blocks.eval()
        mod.temporal_conv_nets.eval()
    x = torch.randn(6, 22, 1125)
    y = torch.arange(6) % 4
    out1, g1 = _step(m, m, x, y)
    out2, g2 = _step(f, m2, x, y)
    assert (out1 - out2).abs().max() < 1e-5
    for name, ga in g1.items():
        if ga is None:
            assert g2[name] is None, name
        elif not name.startswith("conv_block.bn1"):
            assert (g2[name] - ga).norm() <= 1e-4 * ga.norm(), name
    for b1, b2 in zip(m.buffers(), m2.buffers()):
        assert torch.allclose(b1, b2, rtol=1e-5, atol=1e-6)


def test_accelerated_shares_parameters_and_trains_the_plain_model():
    m = ATCNet(n_chans=8, n_times=1000).train()
    f = accelerate(m)
    assert [id(p) for p in f.parameters()] == [id(p) for p in m.parameters()]
    assert all(a is b for a, b in zip(f.buffers(), m.buffers()))
    before = {n: p.detach().clone() for n, p in m.named_parameters()}
    opt = torch.optim.Adam(f.parameters(), lr=1e-2)
    x, y = torch.randn(8, 8, 1000), torch.arange(8) % 4
    for _ in range(2):
        loss = torch.nn.functional.cross_entropy(f(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.apply_constraints()
    changed = [n for n, p in m.named_parameters() if not torch.equal(before[n], p)]
    assert any(n.startswith("conv_block.") for n in changed)
    assert any(n.startswith("temporal_conv_nets.14.") for n in changed)
    assert int(m.conv_block.bn1.num_batches_tracked) == 2
    m.eval()  # the wrapper follows the plain model's mode, and its caches follow the new weights
    with torch.no_grad():
        assert (f(x) - m(x)).abs().max() < 1e-5
        state = copy.deepcopy(m.state_dict())
        fresh = ATCNet(n_chans=8, n_times=1000).eval()
        m.load_state_dict(fresh.state_dict())
        assert (f(x) - fresh(x)).abs().max() < 1e-5
        m.load_state_dict(state)
        assert (f(x) - m(x)).abs().max() < 1e-5


def test_accelerated_honours_train_eval_and_dropout():
    m = ATCNet(n_chans=8, n_times=1000)
    f = accelerate(m)
    x = torch.randn(4, 8, 1000)
    m.train()
    with torch.no_grad():
        a, b = f(x), f(x)
    assert not torch.allclose(a, b)  # dropout active
    f.eval()  # propagates to the plain model
    assert not m.training
    with torch.no_grad():
        assert torch.equal(f(x), f(x))
        assert (f(x) - m(x)).abs().max() < 1e-5


def test_eval_mode_with_gradients_matches():
    """model.eval() but autograd on (e.g. validation without no_grad, or saliency maps)."""
    m, m2, f = _train_pair(lambda: ATCNet(n_chans=8, n_times=1000))
    m.eval(), m2.eval()
    x = torch.randn(3, 8, 1000) * 2
    m(x)[:, 1].sum().backward()
    f(x)[:, 1].sum().backward()
    for (name, p), q in zip(m.named_parameters(), m2.parameters()):
        assert (p.grad - q.grad).norm() <= 1e-4 * p.grad.norm() + 1e-7, name
    # an input that needs a gradient goes through the plain path, so saliency maps still work
    x1 = x.clone().requires_grad_()
    f(x1)[:, 1].sum().backward()
    assert x1.grad is not None and x1.grad.abs().sum() > 0


def test_load_state_dict_assign_replaces_tensors():
    m = ATCNet(n_chans=8, n_times=1000).eval()
    f = accelerate(m)
    x = torch.randn(2, 8, 1000)
    with torch.no_grad():
        f(x)
        other = randomise_bn(ATCNet(n_chans=8, n_times=1000)).eval()
        m.load_state_dict(other.state_dict(), assign=True)
        assert (f(x) - other(x)).abs().max() < 1e-5


# ---------------------------------------------------------------------------- the per-window input cache
def _app_finetune_state(mod):
    """decoder.training's fine-tuning: conv block + heads trainable, the BatchNorms outside the conv
    block in eval mode, every other module (dropout included) in train mode."""
    from decoder.training import FINETUNE_TRAINABLE, frozen_batchnorms, set_trainable

    set_trainable(mod, FINETUNE_TRAINABLE)
    mod.train()
    for bn in frozen_batchnorms(mod, FINETUNE_TRAINABLE):
        bn.eval()


@pytest.mark.parametrize(
    "make, shape",
    [
        (lambda: ATCNet(**no_dropout()), (16, 1750)),
        (lambda: ATCNet.original(**no_dropout()), (22, 1125)),
        (lambda: ATCNet(n_chans=3, n_times=1130, conv_block_kernel_length_1=65, **no_dropout()), (3, 1130)),
    ],
)
@pytest.mark.parametrize("finetuning", [False, True])
def test_prepared_batches_equal_the_plain_module(make, shape, finetuning):
    """fast(prep.batch(idx)) against the plain module on X[idx]: logits, gradients, BN running stats."""
    m, m2, f = _train_pair(make)
    if finetuning:
        _app_finetune_state(m), _app_finetune_state(m2)
    X = torch.randn(20, *shape) * 4 + 2  # per-channel offsets exercise the cached mean terms
    X[:, 0] += 5.0
    prep = f.prepare(X)
    assert prep is not None
    idx = torch.tensor([17, 3, 8, 0, 11, 19])
    y = torch.arange(6) % 4
    out1, g1 = _step(m, m, X[idx], y)
    out2, g2 = _step(f, m2, prep.batch(idx), y)
    assert (out1 - out2).abs().max() < 1e-5
    gmax = max(g.norm() for g in g1.values() if g is not None)
    for name, ga in g1.items():
        gb = g2[name]
        if ga is None:
            assert gb is None, name
            continue
        if ga.norm() < 1e-3 * gmax:  # mathematically ~0 (see test_accelerated_equals_plain_in_train_mode)
            assert gb is None or (gb - ga).norm() < 1e-4 * gmax, name
            continue
        assert (gb - ga).norm() <= 1e-4 * ga.norm(), name
    for (name, b1), b2 in zip(m.named_buffers(), m2.buffers()):
        assert torch.allclose(b1.double(), b2.double(), rtol=1e-5, atol=1e-6), name
    # a second step on other windows, from the same cache, after the weights moved
    idx = torch.tensor([1, 2, 5, 7, 12, 13])
    out1, _ = _step(m, m, X[idx], y)
    out2, _ = _step(f, m2, prep.batch(idx), y)
    assert (out1 - out2).abs().max() < 1e-5


def test_prepared_float64_gradients_match_tightly():
    m, m2, f = _train_pair(lambda: ATCNet(**no_dropout()), torch.float64)
    X = torch.randn(6, 16, 1750, dtype=torch.float64) + 3.0
    idx = torch.tensor([4, 0, 2, 5])
    m(X[idx]).square().sum().backward()
    f(f.prepare(X).batch(idx)).square().sum().backward()
    for (name, p), q in zip(m.named_parameters(), m2.parameters()):
        if p.grad.norm() > 1e-8:
            assert (p.grad - q.grad).norm() <= 1e-8 * p.grad.norm(), name


def test_prepare_declines_over_its_cap_and_refuses_another_models_batches():
    m = ATCNet(n_chans=8, n_times=1000).train()
    f = accelerate(m)
    X = torch.randn(10, 8, 1000)
    assert f.prepare(X, max_bytes=1000) is None  # too big: the trainer feeds X[idx] instead
    assert f.prepare(torch.randn(10, 7, 1000)) is None  # not this model's shape
    other = accelerate(ATCNet(n_chans=8, n_times=1000))
    with pytest.raises(ValueError, match="another model"):
        other(f.prepare(X).batch(torch.arange(4)))


def test_frozen_tcn_dropout_stays_active_while_fine_tuning():
    """The app's fine-tuning leaves dropout in the frozen TCNs on: the folded TCN path applies it."""
    m = ATCNet(n_chans=8, n_times=1000, conv_block_dropout=0.0, att_dropout=0.0, tcn_dropout=0.3)
    f = accelerate(m)
    _app_finetune_state(m)
    x = torch.randn(4, 8, 1000)
    with torch.no_grad():
        a, b = f(x), f(x)
        assert not torch.allclose(a, b)  # masks drawn
        m.temporal_conv_nets.eval()  # dropout off: equal to the plain module again
        assert (f(x) - m(x)).abs().max() < 1e-5


def test_invalidating_the_optimizers_parameters_keeps_the_frozen_stacks():
    """After a fused Adam step the trainer invalidates only what the optimizer updates; the output
    follows the new weights and the frozen attention/TCN stacks are not rebuilt."""
    from decoder.training import TrainConfig, make_optimizer

    m = randomise_bn(ATCNet(n_chans=8, n_times=1000, **no_dropout()))
    f = accelerate(m)
    _app_finetune_state(m)
    params = [p for p in m.parameters() if p.requires_grad]
    opt = make_optimizer(params, TrainConfig(lr=1e-2))
    x, y = torch.randn(6, 8, 1000), torch.arange(6) % 4
    for _ in range(2):
        opt.zero_grad(set_to_none=True)
        torch.nn.functional.cross_entropy(f(x), y).backward()
        opt.step()
        f.invalidate(params)
        m.apply_constraints()
        assert {"att", "tcn"} <= set(f._cache)
    tcn_stack = f._cache["tcn"][1]
    with torch.no_grad():
        assert (f(x) - m(x)).abs().max() < 1e-5
    assert f._cache["tcn"][1] is tcn_stack
    m.eval()
    with torch.no_grad():
        assert (f(x) - m(x)).abs().max() < 1e-5
