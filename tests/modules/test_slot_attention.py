"""Tests for torchrl_oc.modules.slot_attention.SlotAttention."""

import pytest
import torch

from torchrl_oc.modules import SlotAttention


def _sa(**kw):
    torch.manual_seed(0)
    return SlotAttention(**{"num_slots": 4, "dim": 8, "input_dim": 6, **kw})


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_shapes_any_batch(batch):
    sa = _sa()
    inputs = torch.randn(*batch, 20, 6)
    slots, attention = sa(inputs)
    assert slots.shape == (*batch, 4, 8) and attention.shape == (*batch, 4, 20)
    torch.testing.assert_close(attention.sum(-2), torch.ones(*batch, 20))
    assert (attention >= 0).all()


@pytest.mark.parametrize("num_slots", [1, 2, 7])
def test_number_of_slots_changes_at_inference(num_slots):
    sa = _sa()
    slots, attention = sa(torch.randn(2, 20, 6), num_slots=num_slots)
    assert slots.shape == (2, num_slots, 8) and attention.shape == (2, num_slots, 20)
    torch.testing.assert_close(attention.sum(-2), torch.ones(2, 20))
    assert sa.sample_slots((5,), num_slots).shape == (5, num_slots, 8)


def test_batched_equals_one_by_one():
    sa = _sa().double()
    inputs, init = torch.randn(2, 3, 20, 6).double(), torch.randn(2, 3, 4, 8).double()
    slots, attention = sa(inputs, init)
    for i in range(2):
        for j in range(3):
            s, a = sa(inputs[i, j], init[i, j])
            torch.testing.assert_close(s, slots[i, j])
            torch.testing.assert_close(a, attention[i, j])


def test_equivariant_to_permutations_of_initial_slots():
    sa = _sa().double()
    inputs, init = torch.randn(3, 20, 6).double(), torch.randn(3, 4, 8).double()
    perm = torch.tensor([2, 0, 3, 1])
    slots, attention = sa(inputs, init)
    slots_p, attention_p = sa(inputs, init[:, perm])
    torch.testing.assert_close(slots_p, slots[:, perm])
    torch.testing.assert_close(attention_p, attention[:, perm])
    assert not torch.allclose(slots_p, slots)  # the permutation did move the slots


def test_invariant_to_the_order_of_inputs():
    sa = _sa().double()
    inputs, init = torch.randn(3, 20, 6).double(), torch.randn(3, 4, 8).double()
    perm = torch.randperm(20, generator=torch.Generator().manual_seed(1))
    slots, attention = sa(inputs, init)
    slots_p, attention_p = sa(inputs[:, perm], init)
    torch.testing.assert_close(slots_p, slots)
    torch.testing.assert_close(attention_p, attention[..., perm])


def test_sampled_slots_reproducible_with_generator_and_learned():
    sa = _sa()
    inputs = torch.randn(2, 20, 6)
    a = sa(inputs, generator=torch.Generator().manual_seed(3))[0]
    b = sa(inputs, generator=torch.Generator().manual_seed(3))[0]
    c = sa(inputs, generator=torch.Generator().manual_seed(4))[0]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
    a.pow(2).sum().backward()
    assert sa.slots_mu.grad.abs().sum() > 0 and sa.slots_log_sigma.grad.abs().sum() > 0
    assert sa.to_k.weight.grad.abs().sum() > 0


def test_passed_slots_broadcast_and_iterations_matter():
    sa = _sa()
    inputs, init = torch.randn(5, 20, 6), torch.randn(4, 8)
    slots, _ = sa(inputs, init)  # one set of initial slots for the whole batch
    assert slots.shape == (5, 4, 8)
    torch.testing.assert_close(slots[2], sa(inputs[2], init)[0])
    sa.num_iterations = 1
    assert not torch.allclose(sa(inputs, init)[0], slots)


def test_bad_arguments_raise():
    for kw, match in [
        ({"num_slots": 0}, "num_slots must be a positive int"),
        ({"dim": -1}, "dim must be a positive int"),
        ({"num_iterations": 0}, "num_iterations must be a positive int"),
        ({"eps": 0.0}, "eps must be a positive float"),
        ({"mlp_hidden_dim": 0}, "mlp_hidden_dim"),
    ]:
        with pytest.raises(ValueError, match=match):
            _sa(**kw)
    sa = _sa()
    with pytest.raises(ValueError, match="input_dim=6"):
        sa(torch.randn(2, 20, 5))
    with pytest.raises(ValueError, match="dim=8"):
        sa(torch.randn(2, 20, 6), torch.randn(2, 4, 7))
    with pytest.raises(ValueError, match="not both"):
        sa(torch.randn(2, 20, 6), torch.randn(2, 4, 8), num_slots=4)
    with pytest.raises(ValueError, match="does not broadcast"):
        sa(torch.randn(2, 20, 6), torch.randn(3, 4, 8))
    with pytest.raises(ValueError, match="num_slots must be a positive int"):
        sa(torch.randn(2, 20, 6), num_slots=0)


def test_learned_queries_bo_qsa():
    torch.manual_seed(0)
    sa = SlotAttention(num_slots=3, dim=8, input_dim=6, init="learned")
    inputs = torch.randn(4, 20, 6)
    # no draw: every call and every batch element starts from the same queries
    a, b = sa(inputs)[0], sa(inputs)[0]
    assert torch.equal(a, b)
    assert torch.equal(sa.sample_slots((2,))[0], sa.slots_init[0])
    # training: the queries get gradients, straight through the last iteration only
    sa.train()
    sa(inputs)[0].square().sum().backward()
    assert sa.slots_init.grad is not None and sa.slots_init.grad.abs().sum() > 0
    assert sa.slots_mu.grad is None  # the Gaussian is not used
    # the straight-through step does not change the forward value
    sa.eval()
    with torch.no_grad():
        assert torch.allclose(sa(inputs)[0], a)
    with pytest.raises(ValueError, match="3 learned initial slots"):
        sa(inputs, num_slots=5)
    with pytest.raises(ValueError, match="init must be 'gaussian' or 'learned'"):
        SlotAttention(3, 8, init="zeros")


def test_learned_queries_round_trip_through_a_checkpoint(tmp_path):
    from torchrl_oc.modules import SlotSegmenter, load_slot_model, save_slot_model

    model = SlotSegmenter.build(16, 3, slot_dim=8, hidden=8, slot_init="learned")
    path = save_slot_model(tmp_path / "s.pt", model)
    loaded, meta = load_slot_model(path)
    assert meta["build_kwargs"]["slot_init"] == "learned"
    assert torch.equal(loaded.slot_attention.slots_init, model.slot_attention.slots_init)


def test_normed_gru_state_is_one_iteration_by_hand():
    """gru_state="normed": the GRU updates the LayerNorm-ed slots (martius-lab/videosaur)."""
    sa = _sa(num_iterations=1, gru_state="normed")
    raw = _sa(num_iterations=1)
    raw.load_state_dict(sa.state_dict())  # the same weights, only the GRU state differs
    inputs, slots = torch.randn(2, 5, 6), torch.randn(2, 4, 8)
    x = sa.norm_inputs(inputs)
    normed = sa.norm_slots(slots)
    logits = sa.to_q(normed) @ (sa.to_k(x) * sa.dim**-0.5).transpose(1, 2)
    weights = logits.softmax(-2) + sa.eps
    updates = (weights / weights.sum(-1, keepdim=True)) @ sa.to_v(x)
    expected = sa.gru(updates.reshape(-1, 8), normed.reshape(-1, 8)).reshape(2, 4, 8)
    expected = expected + sa.mlp(sa.norm_mlp(expected))
    torch.testing.assert_close(sa(inputs, slots)[0], expected)
    assert not torch.allclose(raw(inputs, slots)[0], expected)


def test_init_std_and_the_videosaur_style():
    sa = SlotAttention(4, 16, init_std=0.1)
    assert torch.equal(sa.slots_mu, torch.zeros(1, 1, 16))
    torch.testing.assert_close(sa.slots_log_sigma.exp(), torch.full((1, 1, 16), 0.1))
    draws = sa.sample_slots((2000,), generator=torch.Generator().manual_seed(0))
    assert abs(draws.std().item() - 0.1) < 0.005
    queries = SlotAttention(64, 16, init="learned", init_std=0.1).slots_init
    assert abs(queries.std().item() - 0.1) < 0.02
    authors = SlotAttention.build(4, 16, input_dim=6, style="videosaur", num_iterations=2)
    assert (authors.mlp[0].out_features, authors.gru_state, authors.num_iterations) == (
        64, "normed", 2
    )  # fmt: skip
    torch.testing.assert_close(authors.slots_log_sigma.exp(), torch.full((1, 1, 16), 0.25))
    default = SlotAttention.build(4, 16)
    assert (default.mlp[0].out_features, default.gru_state) == (32, "raw")
    with pytest.raises(ValueError, match="unknown Slot Attention style 'slate'"):
        SlotAttention.build(4, 16, style="slate")
    with pytest.raises(ValueError, match="gru_state must be 'raw' or 'normed'"):
        SlotAttention(4, 16, gru_state="layernorm")
    with pytest.raises(ValueError, match="init_std must be a positive float"):
        SlotAttention(4, 16, init_std=0.0)
