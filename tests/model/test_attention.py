"""HyCTAS's cells: the SAGAN attention maths, and what a fresh cell does."""

import torch

from model.net.attention import LightConvBlock, LightSelfAttention, SAGANAttention


def test_attention_matches_the_written_out_sagan_formula():
    torch.manual_seed(0)
    block = SAGANAttention(16)
    with torch.no_grad():
        block.gamma.fill_(0.7)
    x = torch.randn(2, 16, 5, 3)
    q = block.query(x).flatten(2)  # (B, 2, N)
    k = block.key(x).flatten(2)
    v = block.value(x).flatten(2)  # (B, 16, N)
    weights = torch.softmax(q.transpose(1, 2) @ k, dim=-1)  # (B, N, N), rows sum to 1
    expected = 0.7 * (v @ weights.transpose(1, 2)).view_as(x) + x
    assert torch.allclose(block(x), expected, atol=1e-5)
    assert (block.query.out_channels, block.value.out_channels) == (2, 16)


def test_fresh_attention_cell_passes_its_input_through():
    torch.manual_seed(0)
    cell = LightSelfAttention(8).eval()
    assert cell.attention.gamma.item() == 0.0
    assert torch.all(cell.net3[1].weight == 0)
    x = torch.randn(1, 8, 7, 9)  # odd sizes come back to their own size
    assert torch.equal(cell(x), torch.relu(x))


def test_light_conv_block_keeps_the_shape_and_its_shortcut_matters():
    torch.manual_seed(0)
    block = LightConvBlock(8).eval()
    x = torch.randn(2, 8, 11, 6)
    y = block(x)
    assert y.shape == x.shape and torch.all(y >= 0)
    with torch.no_grad():
        block.shortcut[0].weight.zero_()
    assert not torch.allclose(block(x), y)


def test_attention_gets_gradients_for_every_parameter():
    torch.manual_seed(0)
    cell = LightSelfAttention(8)
    with torch.no_grad():
        cell.attention.gamma.fill_(0.5)
        cell.net3[1].weight.fill_(1.0)
    cell(torch.randn(2, 8, 8, 8)).sum().backward()
    # The key projection's bias adds q.b to every logit of query q alike, and a softmax over
    # the keys ignores that: its true gradient is zero (what shows is rounding noise, exactly
    # 0.0 on one thread), so it is the one parameter left out.
    blind = {"attention.key.bias"}
    assert all(p.grad is not None and p.grad.abs().sum() > 0
               for name, p in cell.named_parameters() if name not in blind)
