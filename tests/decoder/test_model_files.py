"""Model files and the registry: a wrong, changed or damaged model is refused with a reason."""

import pytest
import torch

from app.storage.db import Database
from decoder.model_files import ModelFileError, load_model, save_model
from decoder.models.atcnet import ATCNet
from drivers.eeg.unicorn import CHANNEL_NAMES


def tiny():
    torch.manual_seed(0)
    return ATCNet(n_chans=16, n_times=250, conv_block_kernel_length_1=32, n_windows=2)


def test_saved_model_loads_with_identical_outputs(tmp_path):
    m = tiny().eval()
    sha = save_model(tmp_path / "m.pt", m, channel_names=CHANNEL_NAMES, meta={"participants": ["A01"]})
    back, info = load_model(tmp_path / "m.pt", expected_sha256=sha, channel_names=CHANNEL_NAMES)
    x = torch.randn(3, 16, 250)
    with torch.no_grad():
        assert torch.equal(m(x), back(x))
    assert info.meta["participants"] == ["A01"] and info.n_times == 250 and not back.training


def test_changed_file_is_refused_by_its_hash(tmp_path):
    p = tmp_path / "m.pt"
    sha = save_model(p, tiny(), channel_names=CHANNEL_NAMES)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="changed or is corrupted"):
        load_model(p, expected_sha256=sha)


def test_damaged_or_foreign_files_are_refused(tmp_path):
    p = tmp_path / "m.pt"
    save_model(p, tiny(), channel_names=CHANNEL_NAMES)
    p.write_bytes(p.read_bytes()[:1000])  # truncated
    with pytest.raises(ModelFileError, match="damaged or not a model file"):
        load_model(p)
    q = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, q)
    with pytest.raises(ModelFileError, match="not a mi-teleop model file"):
        load_model(q)
    with pytest.raises(ModelFileError, match="missing"):
        load_model(tmp_path / "nothing.pt")


def test_model_of_another_montage_is_refused(tmp_path):
    p = tmp_path / "m.pt"
    names = list(CHANNEL_NAMES)
    save_model(p, tiny(), channel_names=names[:15] + ["Oz"])
    with pytest.raises(ModelFileError, match="another montage: it lacks C6; it has Oz instead"):
        load_model(p, channel_names=CHANNEL_NAMES)
    save_model(p, tiny(), channel_names=names[::-1])
    with pytest.raises(ModelFileError, match="another order"):
        load_model(p, channel_names=CHANNEL_NAMES)
    save_model(p, tiny(), channel_names=names, sfreq=160.0)
    with pytest.raises(ModelFileError, match="expects 160 Hz"):
        load_model(p, channel_names=CHANNEL_NAMES)


def test_registry_keeps_lineage_and_metrics(tmp_path):
    db = Database(tmp_path / "s.db")
    a = db.add_model(
        kind="pretrained",
        path="models/A01/p.pt",
        sha256="ab" * 32,
        arch="ATCNet",
        participants=["B02", "A01"],
        days=[0],
        runs=[1, 2],
        hyperparameters={"epochs": 500},
        metrics={"validation": {"balanced_accuracy": 0.8}},
        channel_names=CHANNEL_NAMES,
        n_windows=8640,
    )
    b = db.add_model(
        kind="finetuned",
        path="models/A01/f.pt",
        sha256="cd" * 32,
        arch="ATCNet",
        participants=["A01"],
        days=[1],
        runs=[3],
        hyperparameters={"epochs": 15},
        metrics={},
        channel_names=CHANNEL_NAMES,
        n_windows=1296,
        parent_id=a,
    )
    db.close()
    db = Database(tmp_path / "s.db")
    assert [m["id"] for m in db.models("A01")] == [a, b]
    assert [m["id"] for m in db.models("B02")] == [a]
    row = db.model(b)
    assert row["parent_id"] == a and row["participants"] == ["A01"] and row["hyperparameters"] == {"epochs": 15}
    assert db.model(a)["participants"] == ["A01", "B02"] and row["created_at"]
    with pytest.raises(ValueError, match="pseudonymous|code"):
        db.add_model(
            kind="pretrained",
            path="x",
            sha256="",
            arch="ATCNet",
            participants=["Jane Doe"],
            days=[],
            runs=[],
            hyperparameters={},
            metrics={},
            channel_names=[],
            n_windows=0,
        )
    with pytest.raises(KeyError, match="no model 99"):
        db.model(99)
