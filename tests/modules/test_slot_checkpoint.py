import pytest
import torch

from torchrl_oc.modules import SlotAutoencoder, load_slot_model, save_slot_model


def test_round_trip_gives_the_same_outputs(tmp_path):
    torch.manual_seed(0)
    model = SlotAutoencoder.build(
        16, num_slots=3, slot_dim=8, hidden=8, encoder_strides=(1, 1, 1, 1)
    ).eval()
    path = save_slot_model(tmp_path / "sub" / "slots.pt", model, config={"lr": 4e-4})
    loaded, meta = load_slot_model(path)
    assert meta["config"] == {"lr": 4e-4} and meta["model"] == "SlotAutoencoder"
    assert loaded.build_kwargs["encoder_strides"] == (1, 1, 1, 1)
    pixels = torch.rand(2, 3, 16, 16)
    init = torch.randn(2, 3, 8)
    torch.testing.assert_close(loaded(pixels, init).recon, model(pixels, init).recon)
    assert not (tmp_path / "sub" / "slots.pt.tmp").exists()


def test_bad_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no slot-model checkpoint"):
        load_slot_model(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a slot-model checkpoint"):
        load_slot_model(tmp_path / "other.pt")
    model = SlotAutoencoder.build(16, num_slots=3, slot_dim=8, hidden=8)
    path = save_slot_model(tmp_path / "slots.pt", model)
    payload = torch.load(path, weights_only=False)
    payload["build_kwargs"]["hidden"] = 16  # weights of another architecture
    torch.save(payload, path)
    with pytest.raises(ValueError, match="do not fit SlotAutoencoder"):
        load_slot_model(path)


def test_a_model_not_built_by_build_is_refused(tmp_path):
    model = SlotAutoencoder.build(16, num_slots=3, slot_dim=8, hidden=8)
    del model.build_kwargs
    with pytest.raises(ValueError, match="no build_kwargs"):
        save_slot_model(tmp_path / "slots.pt", model)
    with pytest.raises(TypeError, match="not a registered slot model"):
        save_slot_model(tmp_path / "slots.pt", torch.nn.Linear(2, 2))
