"""Training: a step lowers the loss on a fixed batch; ``pdmsim train`` runs, resumes exactly."""
import numpy as np
import pytest
import torch

from pdmsim.cli import main
from pdmsim.dataset import build_dataset
from planners.diffusion.checkpoint import load_checkpoint, read_checkpoint
from planners.diffusion.data import Batcher, deviation_std, load_training_set, split
from planners.diffusion.denoiser import Denoiser, ModelConfig
from planners.diffusion.score_net import NetConfig

TINY_CHANNELS = "8,8,16"


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    a = build_dataset("circle-swap", 3, d / "cs.npz", n_agents=2, workers=1, progress=False)
    b = build_dataset("obstacle-dense", 3, d / "od.npz", n_agents=3, n_obstacles=3, seed=1,
                      workers=1, progress=False)
    assert a["solved"] >= 2 and b["solved"] >= 2
    return [str(d / "cs.npz"), str(d / "od.npz")]


def test_training_steps_lower_the_loss_on_a_fixed_batch(datasets):
    items, _ = load_training_set(datasets, 16)
    torch.manual_seed(0)
    model = Denoiser(ModelConfig(horizon=16, sigma_data=deviation_std(items),
                                 net=NetConfig(channels=(8, 8, 16), emb=16, heads=2, groups=4)))
    x0, cond = Batcher(items, 16, np.random.default_rng(0)).next()
    gen = torch.Generator().manual_seed(0)
    sigma = torch.exp(torch.randn(x0.shape[0], generator=gen) - 1.0)
    noise = torch.randn(x0.shape, generator=gen)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        loss = model.loss(x0, sigma, noise, cond)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[1] < losses[0]
    assert losses[-1] < 0.8 * losses[0]


def test_data_pipeline_resamples_splits_and_masks(datasets):
    items, records = load_training_set(datasets, 16)
    assert [r["resampled"] for r in records] == [r["instances"] for r in records]  # 64 -> 16
    assert all(it.sample.trajectories.shape[1] == 16 for it in items)
    train, val = split(items, 0.2, seed=0)
    assert len(val) >= 1 and len(train) + len(val) == len(items)
    assert not {id(i) for i in train} & {id(i) for i in val}
    x0, cond = Batcher(items, 64, np.random.default_rng(1)).next()
    assert torch.isfinite(x0).all() and torch.isfinite(cond.obstacles).all()
    assert x0.abs().max() <= 1.0  # unit coordinates: the workspace is [-1, 1]^2


def _train(datasets, out, *extra):
    return main(["train", *datasets, "-o", str(out), "--channels", TINY_CHANNELS, "--horizon", "16",
                 "--agents-per-batch", "12", "--eval-every", "2", "--save-every", "2", "--warmup", "2",
                 "--val-fraction", "0.2", "--threads", "1", "--no-progress", *extra])


def test_train_command_writes_a_checkpoint_and_resumes_exactly(datasets, tmp_path, capsys):
    straight, part = tmp_path / "straight.pt", tmp_path / "part.pt"
    assert _train(datasets, straight, "--steps", "4") == 0
    assert _train(datasets, part, "--steps", "2") == 0
    assert _train(datasets, part, "--steps", "4", "--resume", str(part)) == 0
    a, b = read_checkpoint(straight), read_checkpoint(part)
    assert a["meta"]["steps"] == b["meta"]["steps"] == 4
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    for k in a["train_state"]["model"]:
        assert torch.equal(a["train_state"]["model"][k], b["train_state"]["model"][k]), k
    model, meta = load_checkpoint(straight)
    assert not model.training and model.horizon == 16
    assert [d["path"] for d in meta["datasets"]] == datasets
    assert all(len(d["sha256"]) == 64 for d in meta["datasets"])
    assert meta["val_loss"] > 0 and meta["train_loss"] > 0 and meta["val_instances"] >= 1
    assert [h["step"] for h in meta["history"]] == [2, 4]
    # shipping: re-write without the training state, nothing trained further
    shipped = tmp_path / "shipped.pt"
    assert _train(datasets, shipped, "--steps", "4", "--resume", str(straight), "--weights-only") == 0
    c = read_checkpoint(shipped)
    assert "train_state" not in c and c["meta"]["steps"] == 4 and c["meta"]["val_loss"] == meta["val_loss"]
    assert all(torch.equal(c["state_dict"][k], a["state_dict"][k]) for k in a["state_dict"])
    assert len(c["meta"]["commands"]) == 2


def test_periodic_checkpoints_land_while_the_command_runs(datasets, tmp_path, monkeypatch):
    # the command holds its outputs back until it ends (pdmsim.fileio.deferred_commits); a
    # training run's resume points must not wait: a killed run resumes from the last one
    import planners.diffusion.train as train

    out, seen = tmp_path / "run.pt", []
    real = train.save_checkpoint

    def save_and_look(path, *args, **kwargs):
        real(path, *args, **kwargs)
        seen.append(read_checkpoint(path)["meta"]["steps"])

    monkeypatch.setattr(train, "save_checkpoint", save_and_look)
    assert _train(datasets, out, "--steps", "4") == 0
    assert seen == [2, 4, 4]  # every --save-every 2, then the final write
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pt"]  # no temporary left


def test_init_starts_a_new_run_from_a_checkpoints_weights(datasets, tmp_path):
    base, tuned = tmp_path / "base.pt", tmp_path / "tuned.pt"
    assert _train(datasets, base, "--steps", "4") == 0
    # a zero learning rate leaves the loaded weights as they are: the run started from them
    assert _train(datasets[:1], tuned, "--steps", "2", "--init", str(base), "--lr", "0", "--seed", "3") == 0
    a, b = read_checkpoint(base), read_checkpoint(tuned)
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    assert b["meta"]["steps"] == 2 and b["config"] == a["config"]
    assert b["meta"]["init"]["steps"] == 4 and len(b["meta"]["init"]["sha256"]) == 64
    assert [d["path"] for d in b["meta"]["init"]["datasets"]] == datasets
    assert [d["path"] for d in b["meta"]["datasets"]] == datasets[:1]
    # and it trains from there
    assert _train(datasets[:1], tuned, "--steps", "2", "--init", str(base)) == 0
    c = read_checkpoint(tuned)
    assert any(not torch.equal(a["state_dict"][k], c["state_dict"][k]) for k in a["state_dict"])


def test_init_optimizer_carries_a_runs_moments_to_new_data(datasets, tmp_path, capsys):
    run, tuned = tmp_path / "run.pt", tmp_path / "tuned.pt"
    assert _train(datasets, run, "--steps", "3") == 0
    assert _train(datasets[:1], tuned, "--steps", "1", "--init", str(run), "--init-optimizer", "--lr", "0") == 0
    a, b = read_checkpoint(run), read_checkpoint(tuned)
    # the online weights are the run's (lr 0 keeps them), and so are Adam's moments, advanced one step
    assert all(torch.equal(a["train_state"]["model"][k], b["train_state"]["model"][k]) for k in a["state_dict"])
    sa, sb = a["train_state"]["optimizer"]["state"], b["train_state"]["optimizer"]["state"]
    assert int(sb[0]["step"]) == int(sa[0]["step"]) + 1 and b["meta"]["init"]["optimizer"] is True
    shipped_like = tmp_path / "w.pt"
    assert _train(datasets, shipped_like, "--steps", "1", "--weights-only") == 0
    capsys.readouterr()
    assert _train(datasets, tuned, "--init", str(shipped_like), "--init-optimizer") == 2
    assert _train(datasets, tuned, "--init-optimizer") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "training state" in err[0] and "--init" in err[1]


def test_init_optimizer_widens_a_narrower_runs_weights_and_moments(datasets, tmp_path):
    """A run whose network read fewer obstacle token fields starts a fine-tune with its online
    weights and Adam moments carried over, the new columns at zero (weights and moments)."""
    from planners.diffusion.score_net import TOKEN_WEIGHT

    run, narrow, tuned = tmp_path / "run.pt", tmp_path / "narrow.pt", tmp_path / "tuned.pt"
    assert _train(datasets, run, "--steps", "2") == 0
    ck = torch.load(run, weights_only=False)
    ck["config"]["net"]["token_dim"] = 3
    ck["state_dict"][TOKEN_WEIGHT] = ck["state_dict"][TOKEN_WEIGHT][:, :3].clone()
    ts = ck["train_state"]
    ts["model"][TOKEN_WEIGHT] = ts["model"][TOKEN_WEIGHT][:, :3].clone()
    index = list(n for n, _ in Denoiser(read_checkpoint(run)["config"]).named_parameters()).index(TOKEN_WEIGHT)
    for key in ("exp_avg", "exp_avg_sq"):
        ts["optimizer"]["state"][index][key] = ts["optimizer"]["state"][index][key][:, :3].clone()
    torch.save(ck, narrow)
    assert _train(datasets, tuned, "--steps", "1", "--init", str(narrow), "--init-optimizer", "--lr", "0") == 0
    out = read_checkpoint(tuned)
    w = out["train_state"]["model"][TOKEN_WEIGHT]
    assert torch.equal(w[:, :3], ts["model"][TOKEN_WEIGHT]) and not w[:, 3:].any()
    moments = out["train_state"]["optimizer"]["state"][index]
    assert moments["exp_avg"].shape == w.shape and not moments["exp_avg_sq"][:, 3:].any()


def test_train_refuses_bad_input_with_one_line(datasets, tmp_path, capsys):
    out = tmp_path / "x.pt"
    assert _train(datasets, out, "--steps", "0") == 2
    assert _train(datasets, out, "--horizon", "15") == 2
    assert _train([str(tmp_path / "missing.npz")], out) == 2
    assert _train(datasets, out, "--init", str(tmp_path / "a.pt"), "--resume", str(tmp_path / "b.pt")) == 2
    if not torch.cuda.is_available():
        assert _train(datasets, out, "--device", "cuda") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 + (not torch.cuda.is_available())
    assert not out.exists()
