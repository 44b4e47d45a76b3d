"""Checkpoints: a round trip gives the same denoiser; bad files are refused with one line."""
import pytest
import torch

from pdmsim.cli import main
from pdmsim.errors import InputError
from planners.diffusion.checkpoint import DEFAULT_CHECKPOINT, FORMAT, load_checkpoint, read_checkpoint, save_checkpoint
from planners.diffusion.conditioning import Conditioning
from planners.diffusion.denoiser import Denoiser, ModelConfig
from planners.diffusion.score_net import NetConfig

TINY = ModelConfig(horizon=16, sigma_data=0.3, net=NetConfig(channels=(8, 8, 16), emb=16, heads=2, groups=4))


def trained_tiny():
    """A tiny denoiser after a few optimizer steps on random straight-ish paths."""
    torch.manual_seed(0)
    model = Denoiser(TINY)
    gen = torch.Generator().manual_seed(0)
    b, n, m = 4, 3, 2
    cond = Conditioning(torch.rand(b, n, 2, generator=gen) * 2 - 1, torch.rand(b, n, 2, generator=gen) * 2 - 1,
                        torch.full((b, n), 0.05), torch.full((b, n), 0.1), torch.ones(b, n, dtype=torch.bool),
                        torch.rand(b, m, 3, generator=gen) * 0.3, torch.ones(b, m, dtype=torch.bool))
    x0 = cond.straight_line(16) + 0.1 * torch.randn(b, n, 16, 2, generator=gen)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    for _ in range(3):
        loss = model.loss(x0, torch.full((b,), 0.3), torch.randn(x0.shape, generator=gen), cond)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval(), x0, cond


@pytest.fixture
def saved(tmp_path):
    model, x0, cond = trained_tiny()
    path = tmp_path / "m.pt"
    save_checkpoint(path, model.state_dict(), TINY, {"command": "test", "steps": 3})
    return path, model, x0, cond


def test_round_trip(saved):
    path, model, x0, cond = saved
    loaded, meta = load_checkpoint(path)
    assert not loaded.training and loaded.config == TINY
    assert meta["command"] == "test" and meta["steps"] == 3 and meta["config"] == TINY.to_dict()
    with torch.no_grad():
        assert torch.equal(loaded(x0, 0.2, cond), model(x0, 0.2, cond))


def _one_line_refusal(path, match):
    with pytest.raises(InputError, match=match) as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_bad_files_are_refused_with_one_line(saved, tmp_path, capsys):
    path, model, _, _ = saved
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    _one_line_refusal(truncated, "corrupt or truncated")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all" * 10)
    _one_line_refusal(garbage, "corrupt or truncated")
    _one_line_refusal(tmp_path / "missing.pt", "no such")

    obj = torch.load(path, weights_only=True)
    other = tmp_path / "other-version.pt"
    torch.save({**obj, "format": "pdmsim.checkpoint/2"}, other)
    _one_line_refusal(other, "format")
    wider = ModelConfig.from_dict({**TINY.to_dict(), "net": {**TINY.net.to_dict(), "channels": [16, 16, 16]}})
    mismatched = tmp_path / "mismatched.pt"
    save_checkpoint(mismatched, model.state_dict(), wider, {})
    _one_line_refusal(mismatched, "other shapes")
    not_dict = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), not_dict)
    _one_line_refusal(not_dict, "not a pdmsim checkpoint")

    # the command: exit 2 and one line on stderr, no output file
    out = tmp_path / "out.pt"
    for bad in (truncated, other, mismatched):
        assert main(["train", "unused.npz", "-o", str(out), "--resume", str(bad), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(bad) in err[0]
    assert not out.exists()


def test_default_checkpoint_ships_and_loads():
    model, meta = load_checkpoint(DEFAULT_CHECKPOINT)
    assert DEFAULT_CHECKPOINT.stat().st_size <= 20 * 2**20
    assert "train_state" not in torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    assert model.horizon == 64 and meta["datasets"] and meta["steps"] > 0
    assert read_checkpoint(DEFAULT_CHECKPOINT)["format"] == FORMAT
