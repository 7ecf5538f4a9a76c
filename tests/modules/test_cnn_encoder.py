"""Tests for torchrl_oc.modules.cnn_encoder.CNNEncoder and its soft position embedding."""

import pytest
import torch

from torchrl_oc.modules import CNNEncoder, SoftPositionEmbedding, coordinate_grid


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
@pytest.mark.parametrize("strides", [(1, 1), (2, 1), (2, 2)])
def test_token_shapes(batch, strides):
    encoder = CNNEncoder(channels=(8, 8), strides=strides, out_dim=12)
    tokens = encoder(torch.rand(*batch, 3, 16, 20))
    h, w = encoder.output_size(16, 20)
    assert (h, w) == (16 // (strides[0] * strides[1]), 20 // (strides[0] * strides[1]))
    assert tokens.shape == (*batch, h * w, 12)


def test_batched_equals_one_by_one():
    encoder = CNNEncoder(channels=(8, 8), out_dim=12)
    pixels = torch.rand(2, 3, 3, 8, 8)
    tokens = encoder(pixels)
    torch.testing.assert_close(encoder(pixels[1, 2]), tokens[1, 2])


def test_position_embedding_makes_tokens_depend_on_position():
    torch.manual_seed(0)
    encoder = CNNEncoder(channels=(8,), kernel_size=1, out_dim=8)  # 1x1 convs: no border effects
    tokens = encoder(torch.full((3, 6, 6), 0.5))
    assert tokens.std(dim=0).mean() > 1e-3
    with torch.no_grad():
        encoder.position_embedding.proj.weight.zero_()
    tokens = encoder(torch.full((3, 6, 6), 0.5))
    torch.testing.assert_close(tokens, tokens[:1].expand_as(tokens))


def test_soft_position_embedding_is_linear_in_the_grid():
    embed = SoftPositionEmbedding(5)
    grid = coordinate_grid(3, 4)
    assert grid.shape == (4, 3, 4)
    torch.testing.assert_close(grid[0, :, 0], torch.tensor([0.0, 0.5, 1.0]))
    torch.testing.assert_close(grid[2] + grid[0], torch.ones(3, 4))
    expected = torch.einsum("cf,fhw->chw", embed.proj.weight, grid) + embed.proj.bias[:, None, None]
    torch.testing.assert_close(embed(torch.zeros(2, 5, 3, 4)), expected.expand(2, 5, 3, 4))
    with pytest.raises(ValueError, match="feature map"):
        embed(torch.zeros(2, 4, 3, 4))


def test_bad_inputs_raise():
    encoder = CNNEncoder(channels=(8,))
    with pytest.raises(ValueError, match="uint8 images"):
        encoder(torch.zeros(2, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ValueError, match="channels first"):
        encoder(torch.rand(2, 8, 8, 3))
    with pytest.raises(ValueError, match="strides must hold one positive int"):
        CNNEncoder(channels=(8, 8), strides=(2,))
    with pytest.raises(ValueError, match="kernel_size must be a positive odd int"):
        CNNEncoder(kernel_size=4)
    with pytest.raises(ValueError, match="channels must be a non-empty"):
        CNNEncoder(channels=())
