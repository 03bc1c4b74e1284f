"""Neural up-resing, training side: graphs, a short training run, resume, save/load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from neural_pairs import make_tiny_dataset

from embrun.errors import ModelError, SequenceError
from embrun.neural.data import Normalisation
from embrun.neural.graph import radius_graph
from embrun.neural.model import ModelConfig, UpresNet, load_model, save_model
from embrun.neural.train import TrainParams, initial_model, load_items, train


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.getbasetemp() / "neural_tiny")


@pytest.fixture(scope="module")
def items(tiny):
    return load_items(tiny)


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


def test_several_datasets_keep_each_ones_split(tiny, tmp_path):
    """Two dataset folders: the training items are each folder's training items, the held-out
    items each folder's held-out ones (a second index over the same runs with the splits
    swapped: every run is held out in exactly one of them), in the given order."""
    index = json.loads((tiny / "dataset.json").read_text())
    other = tmp_path / "swapped"
    other.mkdir()
    for s in index["samples"]:
        s["split"] = "train" if s["split"] == "test" else "test"
        for key in ("lr", "hr", "correspondence"):
            s[key] = str(tiny / s[key])
    (other / "dataset.json").write_text(json.dumps(index))
    one, two = load_items(tiny), load_items(other)
    both = load_items([tiny, other])
    names = [[it.name for it in part] for part in both]
    assert names == [[it.name for it in one[0] + two[0]], [it.name for it in one[1] + two[1]]]
    assert {it.name for it in one[0]}.isdisjoint(it.name for it in one[1])
    assert {it.name for it in one[0]} == {it.name for it in two[1]}
    for s in index["samples"]:
        s["split"] = "test"
    (other / "dataset.json").write_text(json.dumps(index))
    with pytest.raises(SequenceError, match="swapped' has no finished training samples"):
        load_items([other])


def test_training_from_a_model_file_starts_from_its_weights(items, tmp_path):
    """``init``: the model starts with the file's weights and normalisation (not random weights,
    not the normalisation of the new items); a file of another config is refused, and so is a
    resume with another starting file."""
    torch.manual_seed(3)
    start = UpresNet(ModelConfig(), Normalisation(velocity=0.123, density=0.0456))
    for p in start.parameters():
        torch.nn.init.normal_(p, std=0.1)
    save_model(start, tmp_path / "start.pt")
    model = initial_model(TrainParams(init=str(tmp_path / "start.pt")), items[0])
    assert model.norm == start.norm != Normalisation.of(items[0])
    assert all(torch.equal(v, start.state_dict()[k]) for k, v in model.state_dict().items())
    with pytest.raises(SequenceError, match="has config"):
        initial_model(TrainParams(init=str(tmp_path / "start.pt"), config=ModelConfig(hidden=8)), items[0])
    data = (items[0][:2], items[1][:1])
    train(data, tmp_path / "m.pt", TrainParams(epochs=1, init=str(tmp_path / "start.pt")))
    save_model(UpresNet(), tmp_path / "other.pt")
    with pytest.raises(SequenceError, match="other parameters"):
        train(data, tmp_path / "m.pt", TrainParams(epochs=2, init=str(tmp_path / "other.pt")), resume=True)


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
