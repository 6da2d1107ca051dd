"""EDF/BDF import (decoder.edf_import) on real PhysioNet eegmmidb files, and EEGNet's shapes."""

from __future__ import annotations

import collections

import mne
import numpy as np
import pytest
import torch
from scipy import signal

from decoder import edf_import
from drivers.eeg.unicorn import CHANNEL_NAMES
from tests import SHARED_DATA

EEGMMIDB = SHARED_DATA / "eegmmidb"
R04 = EEGMMIDB / "S001" / "S001R04.edf"


@pytest.fixture(scope="module")
def source():
    return mne.io.read_raw_edf(R04, preload=True, verbose="error")


@pytest.fixture(scope="module")
def imported():
    return edf_import.read_labelled_edf(R04, edf_import.eegmmidb_event_map(4))


def test_montage_rate_duration(imported, source):
    assert imported.data.shape[1] == 16 and imported.data.dtype == np.float64
    assert imported.channel_names == list(CHANNEL_NAMES)
    assert imported.sfreq == 250.0 and imported.source_sfreq == 160.0
    assert len(imported.source_channels) == 64 and "C3.." in imported.source_channels
    assert abs(len(imported.data) / 250.0 - source.n_times / 160.0) <= 1 / 250.0
    assert imported.source == R04


def test_cue_annotations_match_source_events(imported, source):
    src = collections.Counter(source.annotations.description)
    texts = collections.Counter(t for _, _, t in imported.annotations)
    assert texts["cue/L"] == src["T1"] and texts["cue/R"] == src["T2"] and texts["cue/N"] == src["T0"]
    assert texts["cue/end"] == src["T0"] + src["T1"] + src["T2"]
    assert set(texts) == {"cue/L", "cue/R", "cue/N", "cue/end"}
    # onsets and durations carried over; each cue closed at its end
    cues = [a for a in imported.annotations if a[2] != "cue/end"]
    ends = {round(a[0], 6) for a in imported.annotations if a[2] == "cue/end"}
    np.testing.assert_allclose(sorted(c[0] for c in cues), sorted(source.annotations.onset), atol=1e-9)
    assert all(round(on + dur, 6) in ends for on, dur, _ in cues)
    cls = {"T0": "N", "T1": "L", "T2": "R"}
    assert [c[2] for c in imported.cues()] == [cls[d] for d in source.annotations.description]


def test_values_in_microvolts_and_resampled_faithfully(imported, source):
    rms = np.sqrt(np.mean((imported.data - imported.data.mean(0)) ** 2, axis=0))
    assert np.all((rms > 5) & (rms < 200)), rms
    for k, name in ((0, "C3.."), (7, "Poz."), (15, "C6..")):
        x = source.get_data(picks=[name])[0] * 1e6
        ref = signal.resample(x, len(imported.data))
        y = imported.data[:, k]
        # edges aside (FFT resampling wraps around), the two resamplers agree
        r = np.corrcoef(ref[250:-250], y[250:-250])[0, 1]
        assert r > 0.99, (name, r)
        assert abs(y.mean() - x.mean()) < 1.0


def test_unmapped_events_are_noted():
    run = edf_import.read_labelled_edf(
        EEGMMIDB / "S001" / "S001R06.edf", edf_import.eegmmidb_event_map(6), describe=edf_import.eegmmidb_describe(6)
    )
    texts = collections.Counter(t for _, _, t in run.annotations)
    assert texts["cue/K"] > 0 and texts["cue/N"] > 0 and "cue/L" not in texts and "cue/R" not in texts
    assert any("T1" in n and "not mapped" in n and "run 6" in n for n in run.notes), run.notes


def test_missing_channel_names_it(tmp_path):
    raw = bytearray(R04.read_bytes())
    ns = int(raw[252:256].decode())
    labels = [raw[256 + 16 * i : 256 + 16 * (i + 1)].decode().strip() for i in range(ns)]
    i = labels.index("C3..")
    raw[256 + 16 * i : 256 + 16 * (i + 1)] = b"Xx1.".ljust(16)
    bad = tmp_path / "no_c3.edf"
    bad.write_bytes(bytes(raw))
    with pytest.raises(edf_import.EdfImportError) as exc:
        edf_import.read_labelled_edf(bad, {"T0": "N"})
    msg = str(exc.value)
    assert "no_c3.edf" in msg and "C3" in msg and "missing" in msg and "Xx1." in msg and "Fc5." in msg
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("how", ["half", "header", "garbage"])
def test_corrupt_files_name_the_file(tmp_path, how):
    data = R04.read_bytes()
    path = tmp_path / f"broken_{how}.edf"
    path.write_bytes({"half": data[: len(data) // 2], "header": data[:1000], "garbage": b"not an edf " * 50}[how])
    with pytest.raises(edf_import.EdfImportError, match=f"broken_{how}.edf"):
        edf_import.read_labelled_edf(path, {"T0": "N"})
    with pytest.raises(FileNotFoundError, match="nope.edf"):
        edf_import.read_labelled_edf(tmp_path / "nope.edf", {"T0": "N"})


def test_bdf_with_other_order_and_labels(tmp_path):
    from drivers.eeg.recording import RecordingWriter

    names = ["EEG " + n + "-REF" for n in CHANNEL_NAMES[::-1]] + ["EOG"]
    rng = np.random.default_rng(0)
    data = rng.normal(0, 20, (1000, len(names)))
    path = tmp_path / "rec.bdf"
    with RecordingWriter(path, names) as w:
        w.annotate(250, 500, "T2")  # markers first: they go into the records that hold them
        w.annotate(750, 0, "T9")
        w.append(data)
    run = edf_import.read_labelled_edf(path, {"T2": "K"})
    assert run.source_sfreq == 250.0 and run.data.shape == (1000, 16)
    np.testing.assert_allclose(run.data, data[:, :16][:, ::-1], atol=0.1)  # 24-bit quantisation
    assert run.annotations == [(1.0, 2.0, "cue/K"), (3.0, 0.0, "cue/end")]
    assert any("T9" in n for n in run.notes)


def test_eegmmidb_maps_and_layout():
    m = edf_import.eegmmidb_event_map
    assert m(4) == m(8) == m(12) == {"T0": "N", "T1": "L", "T2": "R"}
    assert m(6) == m(10) == m(14) == {"T0": "N", "T2": "K"}
    assert all(m(r) is None for r in (1, 2, 3, 5, 7, 9, 11, 13))
    if EEGMMIDB.is_dir():
        runs = edf_import.eegmmidb_runs(EEGMMIDB, "S002")
        assert list(runs) == [1, 2, 4, 6, 8, 10, 12, 14]
        assert runs[4].name == "S002R04.edf"
        assert edf_import.eegmmidb_runs(EEGMMIDB, 1)[14].name == "S001R14.edf"
    with pytest.raises(FileNotFoundError, match="S999"):
        edf_import.eegmmidb_runs(EEGMMIDB, "S999")


def test_channel_name_normalisation():
    n = edf_import.normalise_channel_name
    assert n("C3..") == n("EEG C3-REF") == n("c3") == n(" C3 ") == "C3"
    assert n("Poz.") == "POZ" and n("FC3-A1") == "FC3" and n("C3-C4") != "C3"


def test_eegnet_shapes_and_constraints():
    from decoder.models.eegnet import EEGNet

    torch.manual_seed(0)
    m = EEGNet(n_chans=16, n_outputs=4, n_times=1000)
    assert m(torch.randn(3, 16, 1000)).shape == (3, 4)
    n_params = sum(p.numel() for p in m.parameters() if p.requires_grad)
    assert 2000 < n_params < 5000, n_params
    again = EEGNet(**m.hparams)
    again.load_state_dict(m.state_dict())
    with torch.no_grad():
        m.conv_spatial.weight.mul_(10)
        m.classifier.weight.mul_(10)
    m.apply_constraints()
    with torch.no_grad():
        assert float(m.conv_spatial.weight.flatten(1).norm(dim=1).max()) <= 1.0 + 1e-5
        assert float(m.classifier.weight.norm(dim=1).max()) <= 0.25 + 1e-5
    with pytest.raises(ValueError):
        EEGNet(n_times=16)
