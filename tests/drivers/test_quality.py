import numpy as np

from drivers.eeg.quality import assess, bad_channels

FS = 250
NAMES = ["C3", "Cz", "C4", "AF3", "AF4"]


def signal(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(2 * FS) / FS
    x = np.stack([8 * np.sin(2 * np.pi * 10 * t + k) + rng.normal(0, 3, len(t)) for k in range(5)], axis=1)
    return x, t


def test_clean_eeg_is_good_and_each_fault_gets_its_verdict():
    x, t = signal()
    x[:, 1] = 0.01 * np.random.default_rng(1).normal(size=len(t))  # flat
    x[100, 2] = 80.0  # one excursion beyond +-50 uV
    x[:, 3] += 20 * np.sin(2 * np.pi * 50 * t)  # mains dominates, still within 50 uV
    x[200:210, 4] = np.nan  # a dropout
    q = {c.channel: c for c in assess(x, NAMES, FS)}
    assert q["C3"].verdict == "good" and q["C3"].peak_uv < 50
    assert q["Cz"].verdict == "flat"
    assert q["C4"].verdict == "out_of_range" and q["C4"].peak_uv == 80.0
    assert q["AF3"].verdict == "line_noise" and q["AF3"].peak_uv < 50
    assert q["AF4"].verdict == "gaps" and abs(q["AF4"].nan_fraction - 10 / 500) < 1e-9
    assert [c.channel for c in bad_channels(list(q.values()))] == ["Cz", "C4", "AF3", "AF4"]


def test_only_the_last_two_seconds_count():
    x, _ = signal()
    old = np.full((1000, 5), 500.0)  # a bad stretch 6 s ago no longer matters
    q = assess(np.concatenate([old, x]), NAMES, FS)
    assert all(c.good for c in q)


def test_too_little_data_is_not_called_good():
    x, _ = signal()
    q = assess(x[:100], NAMES, FS)
    assert all(c.verdict == "gaps" for c in q)
