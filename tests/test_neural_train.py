"""Neural up-resing, training side: graphs, a short training run, resume, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from neural_pairs import make_tiny_dataset

from embrun.errors import ModelError, SequenceError
from embrun.neural.graph import radius_graph
from embrun.neural.model import ModelConfig, UpresNet, load_model, save_model
from embrun.neural.train import TrainParams, load_items, train


@pytest.fixture(scope="module")
def items(tmp_path_factory):
    return load_items(make_tiny_dataset(tmp_path_factory.getbasetemp() / "neural_tiny"))


def test_radius_graph_is_every_pair_within_the_radius():
    """The cell-grid graph holds exactly the pairs a direct search finds, between two point sets."""
    rng = np.random.default_rng(3)
    q, p = rng.random((300, 3)), rng.random((700, 3))
    g = radius_graph(q, p, 0.15)
    d = np.linalg.norm(q[:, None] - p[None], axis=2)
    want = {tuple(e) for e in np.argwhere(d < 0.15)}
    got = set(zip(g.target.tolist(), g.source.tolist(), strict=True))
    assert got == want
    np.testing.assert_allclose(g.offset.numpy(), (p[g.source] - q[g.target]), atol=1e-6)


def test_untrained_children_lie_on_the_sub_lattice(items):
    """Zero-initialised heads: no displacement, the children at the octant centres of each
    particle's cube (the sub-lattice baseline), so training starts from it."""
    model = UpresNet()
    it = items[0][3]
    with torch.no_grad():
        d, children = model(model.prepare(it))
    assert float(d.abs().max()) == 0.0
    offsets = (children.numpy() - it.position[:, None, :]) / it.radius
    np.testing.assert_allclose(np.sort(np.abs(offsets).reshape(-1)), 0.5, atol=1e-5)


def test_a_short_training_run_lowers_the_loss(items, tmp_path):
    """Five epochs on the tiny pairs: the training loss falls by more than 5 % and the
    held-out Chamfer distance to HR does not rise."""
    r = train((items[0][::2], items[1][::4]), tmp_path / "m.pt", TrainParams(epochs=5, learning_rate=3e-3))
    first, last = r.metrics[0], r.metrics[-1]
    assert last["loss"] < 0.95 * first["loss"]
    assert last["test_chamfer_m"] <= first["test_chamfer_m"] * 1.01
    assert (tmp_path / "m.train" / "metrics.csv").read_text().count("\n") == 6
    assert (tmp_path / "m.train" / "loss.png").stat().st_size > 1000


def test_resumed_training_gives_the_same_weights(items, tmp_path):
    """2 epochs, then a resume to 3, ends with bitwise the weights of 3 epochs in one go."""
    train_items, test_items = items[0][2:6], items[1][:1]
    whole = train((train_items, test_items), tmp_path / "a.pt", TrainParams(epochs=3))
    train((train_items, test_items), tmp_path / "b.pt", TrainParams(epochs=2))
    resumed = train((train_items, test_items), tmp_path / "b.pt", TrainParams(epochs=3), resume=True)
    assert resumed.epochs_run == [3] and whole.epochs_run == [1, 2, 3]
    a, b = load_model(tmp_path / "a.pt").state_dict(), load_model(tmp_path / "b.pt").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [m["loss"] for m in resumed.metrics] == [m["loss"] for m in whole.metrics]
    with pytest.raises(SequenceError, match="other parameters"):
        train((train_items, test_items), tmp_path / "b.pt", TrainParams(epochs=4, learning_rate=0.01), resume=True)
    with pytest.raises(SequenceError, match="holds a training checkpoint"):
        train((train_items, test_items), tmp_path / "b.pt", TrainParams(epochs=1))


def test_save_and_load_give_identical_outputs(items, tmp_path):
    """A model written and read back predicts bitwise the same displacements and children."""
    torch.manual_seed(5)
    model = UpresNet(ModelConfig(hidden=8))
    for p in model.parameters():  # non-zero heads, so the outputs depend on every weight
        torch.nn.init.normal_(p, std=0.1)
    save_model(model, tmp_path / "m.pt")
    again = load_model(tmp_path / "m.pt")
    it = items[0][5]
    with torch.no_grad():
        d1, c1 = model.eval()(model.prepare(it))
        d2, c2 = again(again.prepare(it))
    assert torch.equal(d1, d2) and torch.equal(c1, c2) and float(d1.abs().max()) > 0


def test_a_file_that_is_not_a_model_is_refused(tmp_path):
    """Missing files, other files and other torch files: ModelError naming the file."""
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "none.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(ModelError, match="is not an embrun up-resing model"):
        load_model(tmp_path / "text.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="no format marker"):
        load_model(tmp_path / "other.pt")
