import numpy as np
import pytest
from scipy import signal

from drivers.eeg.filters import NUMTAPS, StreamingFIR, describe_response, design_highpass, highpass


def test_design_is_the_papers_order_and_removes_dc_exactly():
    taps = design_highpass()
    assert len(taps) == NUMTAPS == 65  # order M = 64
    np.testing.assert_allclose(taps, taps[::-1], atol=1e-15)  # linear phase
    r = describe_response(taps)
    assert r.dc_gain < 1e-12
    # stop band below the 1.64 Hz edge, mu/beta passed nearly untouched
    assert 2.0 < r.f_minus6db < 3.2
    assert r.max_deviation_8_30hz < 0.07


def test_tens_of_millivolts_of_offset_leave_nothing_but_eeg():
    fs = 250
    t = np.arange(20 * fs) / fs
    eeg = 10 * np.sin(2 * np.pi * 10 * t)  # 10 uV alpha
    x = np.stack([eeg + 35_000, eeg - 22_000 + 3 * t], axis=1)  # 35 mV offset, drifting -22 mV
    y = highpass(x)
    steady = y[2 * fs :]
    assert np.abs(steady).max() < 11.5
    # and the alpha passes: amplitude near 10 uV
    assert 8.5 < np.abs(steady[:, 0]).max() < 11.5
    # no start-up ringing from the offset either
    assert np.abs(y[:NUMTAPS]).max() < 15


def test_matches_scipy_lfilter_of_the_whole_signal():  # independent reference implementation
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3000, 4)) * 20 + 500
    taps = design_highpass()
    zi = signal.lfilter_zi(taps, 1.0)[:, None] * x[0]
    ref, _ = signal.lfilter(taps, 1.0, x, axis=0, zi=zi)
    np.testing.assert_allclose(highpass(x), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "sizes",
    [
        [1] * 300,
        [7, 1, 64, 65, 66, 2, 95],
        [250, 50],
        [3] * 100,
        list(np.random.default_rng(9).integers(1, 40, 40)) + [300],
    ],
)
def test_any_chunking_gives_the_same_output_as_one_pass(sizes):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 16)) * 15 + rng.uniform(-40_000, 40_000, size=16)
    whole = highpass(x)
    f = StreamingFIR(16)
    parts, i = [], 0
    for n in sizes:
        n = min(int(n), len(x) - i)
        parts.append(f.process(x[i : i + n]))
        i += n
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_nan_gap_blanks_only_the_filter_memory_then_recovers_exactly():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(1000, 2)) * 10
    x[400:410, 0] = np.nan  # a 10-sample Bluetooth dropout on channel 0
    y = highpass(x)
    assert np.isnan(y[400 : 410 + NUMTAPS - 1, 0]).all()
    assert not np.isnan(y[410 + NUMTAPS - 1 :, 0]).any()
    assert not np.isnan(y[:, 1]).any()  # the other channel is untouched
    # after the gap the output is exactly the filter of the valid samples
    clean = highpass(x[410 - NUMTAPS :])  # any start that fills the memory with valid data
    np.testing.assert_allclose(y[500:, 0], clean[500 - 410 + NUMTAPS :, 0], atol=1e-9)


def test_wrong_shape_is_rejected_with_the_expected_shape():
    with pytest.raises(ValueError, match=r"\(n_samples, 16\)"):
        StreamingFIR(16).process(np.zeros((10, 8)))


@pytest.mark.parametrize("sizes", [[1] * 40, [5] * 8, [3, 7, 64, 65, 200, 1]])
def test_chunks_give_the_sliding_window_product_bit_for_bit(sizes):
    """The live path's direct window view gives numpy's sliding-window product exactly."""
    from numpy.lib.stride_tricks import sliding_window_view

    rng = np.random.default_rng(5)
    x = rng.normal(0, 20, (sum(sizes), 16)) + 20000
    x[30:33, 4] = np.nan
    f = StreamingFIR(16)
    got = np.concatenate([f.process(x[a : a + n]) for a, n in zip(np.cumsum([0] + sizes[:-1]), sizes)])
    ext = np.concatenate([np.repeat(x[:1], NUMTAPS - 1, axis=0), x])
    want = sliding_window_view(ext, NUMTAPS, axis=0) @ np.ascontiguousarray(f.taps[::-1])
    np.testing.assert_array_equal(got, want)
