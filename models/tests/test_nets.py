import pytest
import torch
import torch.nn.functional as F

from geeco_models.nets import (VARIANTS, Encoder, build, count_params, encoder_plan,
                               lift_unshuffle, loss_fn, state_columns, tf_same_pads,
                               transfer_weights)


@pytest.mark.parametrize("res,layers", [(16, 4), (32, 5), (64, 6), (128, 7), (256, 8)])
def test_encoder_plan(res, layers):
    plan = encoder_plan(res)
    assert len(plan) == layers
    assert [p[2] for p in plan] == [1] + [2] * (layers - 1)
    assert [p[1] for p in plan] == [32, 48, 64, 128, 192, 256, 256, 256][:layers]
    assert plan[-1][5] == 2
    assert (plan[0][3], plan[0][4]) == (1, 1)  # stride 1: SAME pads 1 / 1
    assert all((p[3], p[4]) == (0, 1) for p in plan[1:])  # stride 2, even: 0 before, 1 after


def test_tf_same_padding_semantics():
    assert tf_same_pads(64, 2) == (0, 1, 32)
    assert tf_same_pads(5, 2) == (1, 1, 3)
    assert tf_same_pads(7, 1) == (1, 1, 7)
    enc = Encoder(8, width=1 / 32)
    x = torch.rand(2, 3, 8, 8)
    # reference: explicit TF SAME (pad right/bottom by one at stride 2) with the same weights
    y = x * 2 - 1
    for layer in enc.layers:
        conv = layer.conv
        if conv.stride[0] == 1:
            y = F.relu(F.conv2d(F.pad(y, (1, 1, 1, 1)), conv.weight, conv.bias))
        else:
            y = F.relu(F.conv2d(F.pad(y, (0, 1, 0, 1)), conv.weight, conv.bias, stride=2))
    assert torch.allclose(enc(x), y, atol=1e-6)


def test_paper_sizes():
    net = build(variant="geeco-f", res=256)
    assert count_params(net.enc_obs) == 1960496  # "about 1.96 M per encoder"
    assert abs(count_params(net) - 7.55e6) < 0.02e6  # "7.55 M in all"
    assert net.state_size == 3100  # 2 x 2 x 775
    with torch.no_grad():
        assert net.enc_obs(torch.rand(1, 3, 256, 256)).shape == (1, 256, 2, 2)


def inputs(net, b, l):
    r, k = net.cfg.res, net.cfg.k
    img = lambda: torch.rand(b, l, 3, r, r)
    return {
        "geeco-f": lambda: {"obs": img(), "dyn": img(), "diff": img(), "joints": torch.rand(b, l, 7)},
        "geeco-d": lambda: {"obs": img(), "diff": img(), "joints": torch.rand(b, l, 7)},
        "geeco-r": lambda: {"frames": torch.rand(b, l, k, 3, r, r), "target": img(),
                            "joints_seq": torch.rand(b, l, k, 7)},
        "e2evmc": lambda: {"frames": torch.rand(b, l, k, 3, r, r), "joints_seq": torch.rand(b, l, k, 7)},
    }[net.cfg.variant]()


CASES = [(v, r, 1.0) for v in VARIANTS for r in (16, 64)] + [
    ("geeco-f", 128, 1.0), ("geeco-f", 256, 1.0), ("geeco-d", 128, 0.25), ("geeco-r", 128, 0.25),
    ("e2evmc", 128, 0.25)]


@pytest.mark.parametrize("variant,res,width", CASES)
def test_output_shapes(variant, res, width):
    net = build(variant=variant, res=res, width=width).eval()
    b, l = (1, 1) if res == 256 else (2, 3)
    h, c = net.zero_state(b)
    with torch.no_grad():
        out, h2, c2 = net(inputs(net, b, l), h, c)
    for k in ("dee", "grip_logits", "aux_ee", "aux_obj"):
        assert out[k].shape == (b, l, 3), k
    assert h2.shape == (b, 128) and c2.shape == (b, 128)
    enc_c = net.enc_obs.out_channels
    n_enc = {"geeco-f": 3, "geeco-d": 2, "geeco-r": 2, "e2evmc": 1}[variant]
    assert net.state_size == (n_enc * enc_c + 7) * 4


@pytest.mark.parametrize("variant", VARIANTS)
def test_sequence_equals_steps_and_reset(variant):
    torch.manual_seed(0)
    net = build(variant=variant, res=16, width=1 / 8, hidden=16).eval()
    inp = inputs(net, 2, 3)
    h0 = torch.rand(2, 16)
    c0 = torch.rand(2, 16)
    with torch.no_grad():
        out, h, c = net(inp, h0, c0)
        hs, cs = h0, c0
        for t in range(3):
            o, hs, cs = net({k: v[:, t:t + 1] for k, v in inp.items()}, hs, cs)
            assert torch.allclose(o["dee"][:, 0], out["dee"][:, t], atol=1e-6)
        assert torch.allclose(h, hs, atol=1e-6) and torch.allclose(c, cs, atol=1e-6)
        # reset at t = 1 == starting the sequence from t = 1 with a zero state
        reset = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
        out_r, _, _ = net(inp, h0, c0, reset)
        z = torch.zeros(2, 16)
        o1, _, _ = net({k: v[:, 1:] for k, v in inp.items()}, z, z)
        assert torch.allclose(out_r["dee"][0, 1:], o1["dee"][0], atol=1e-6)
        assert torch.allclose(out_r["dee"][1], out["dee"][1], atol=1e-6)


def test_lstm_cell_matches_torch():
    net = build(variant="geeco-f", res=16, width=1 / 8, hidden=16)
    cell = net.cell
    ref = torch.nn.LSTMCell(net.state_size, 16)
    with torch.no_grad():
        ref.weight_ih.copy_(cell.ih.weight)
        ref.bias_ih.copy_(cell.ih.bias)
        ref.weight_hh.copy_(cell.hh.weight)
        ref.bias_hh.zero_()
        x = torch.rand(3, net.state_size)
        h, c = torch.rand(3, 16), torch.rand(3, 16)
        h1, c1 = cell.step(cell.project(x), h, c)
        h2, c2 = ref(x, (h, c))
    assert torch.allclose(h1, h2, atol=1e-6) and torch.allclose(c1, c2, atol=1e-6)


def test_loss_terms():
    out = {k: torch.zeros(2, 1, 3) for k in ("dee", "grip_logits", "aux_ee", "aux_obj")}
    tgt = {"dee": torch.ones(2, 1, 3), "grip": torch.tensor([[0], [2]]),
           "aux_ee": torch.full((2, 1, 3), 2.0), "aux_obj": torch.zeros(2, 1, 3)}
    l0, p = loss_fn(out, tgt, 0.0)
    l1, _ = loss_fn(out, tgt, 1.0)
    ce = torch.log(torch.tensor(3.0))
    assert torch.isclose(l0, 1.0 + ce) and torch.isclose(l1, 1.0 + ce + 4.0)
    tgt["mask"] = torch.tensor([[1.0], [0.0]])
    lm, _ = loss_fn(out, tgt, 1.0)
    assert torch.isclose(lm, 1.0 + ce + 4.0)


@pytest.mark.parametrize("dst_variant", ["geeco-d", "geeco-r", "e2evmc"])
def test_transfer_from_geeco_f_keeps_the_shared_weights(dst_variant):
    torch.manual_seed(0)
    src = build(variant="geeco-f", res=16, width=1 / 8, hidden=16).eval()
    dst = build(variant=dst_variant, res=16, width=1 / 8, hidden=16).eval()
    sd, fresh = transfer_weights(src.state_dict(), "geeco-f", dst)
    dst.load_state_dict(sd)
    for name in ("enc_obs.layers.0.conv.weight", "cell.hh.weight", "cell.ih.bias", "fc.weight",
                 "head_dee.weight", "head_grip.bias"):
        assert torch.equal(sd[name], src.state_dict()[name]), name
    expected_fresh = {"geeco-d": [], "geeco-r": ["cell.ih.weight[target_minus_obs]"],
                      "e2evmc": []}[dst_variant]
    assert fresh == expected_fresh
    if dst_variant == "geeco-d":
        # The LSTM input of D on a window equals F's on the same window with psi_DYN's block
        # zeroed: every shared column went to the right place.
        inp = inputs(src, 2, 1)
        with torch.no_grad():
            s_f = src.states(inp)[:, :, 0]
            s_d = dst.states({k: inp[k] for k in ("obs", "diff", "joints")})[:, :, 0]
            s_f[..., state_columns("geeco-f", src.enc_channels)["dyn"]] = 0
            assert torch.allclose(dst.cell.project(s_d), src.cell.project(s_f), atol=1e-5)


def test_transfer_refuses_an_lstm_input_of_another_size():
    src = build(variant="geeco-f", res=16, width=1 / 8, hidden=16)
    dst = build(variant="geeco-d", res=16, width=1 / 4, hidden=16)
    with pytest.raises(ValueError, match="cell.ih.weight"):
        transfer_weights(src.state_dict(), "geeco-f", dst)


def test_unshuffle_encoder_runs_the_layers_of_the_smaller_grid():
    enc = Encoder(32, width=1 / 8, unshuffle=2)
    assert enc.plan == encoder_plan(16, 1 / 8)
    assert enc.layers[0].conv.in_channels == 12
    assert enc(torch.rand(2, 3, 32, 32)).shape == (2, enc.out_channels, 2, 2)
    with pytest.raises(ValueError, match="unshuffle 3 does not divide the resolution 32"):
        Encoder(32, unshuffle=3)


@pytest.mark.parametrize("variant", VARIANTS)
def test_lifted_network_equals_the_small_one_on_block_averaged_images(variant):
    """A 16 px network lifted to 32 px with unshuffle 2 computes, on any 32 px input, what the
    16 px network computes on that input averaged over 2 x 2 blocks: the warm start changes
    nothing until training does."""
    torch.manual_seed(1)
    small = build(variant=variant, res=16, width=1 / 8, hidden=16).eval()
    big = build(variant=variant, res=32, width=1 / 8, hidden=16, unshuffle=2).eval()
    big.load_state_dict(lift_unshuffle(small.state_dict(), 2))
    inp = inputs(big, 2, 3)
    pooled = {k: (F.avg_pool2d(v.flatten(0, -4), 2).reshape(*v.shape[:-2], 16, 16)
                  if v.dim() >= 5 else v) for k, v in inp.items()}
    h, c = small.zero_state(2)
    with torch.no_grad():
        a, _, _ = small(pooled, h, c)
        b, _, _ = big(inp, h, c)
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-5), k
