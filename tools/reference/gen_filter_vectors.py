"""Reference vectors for noir-decode's filters, from scipy.signal.

Writes shared/decode/tests/fixtures/scipy_filters.json: one seeded input signal, and for each
filter case the design parameters, scipy's frequency response, and the outputs of sosfilt and
sosfiltfilt on that input. Regenerate with:

    scripts/setup --reference
    build/venv/bin/python tools/reference/gen_filter_vectors.py
"""

import json
import pathlib

import numpy as np
import scipy
from scipy import signal

ROOT = pathlib.Path(__file__).resolve().parents[2]
OUT = ROOT / "shared/decode/tests/fixtures/scipy_filters.json"

N_SAMPLES = 600
N_FREQS = 64


def main() -> None:
    rng = np.random.default_rng(20261213)
    cases = []
    for name, kind, order, cutoff, fs in [
        ("lowpass_4_30hz_250", "lowpass", 4, 30.0, 250.0),
        ("lowpass_5_40hz_1000", "lowpass", 5, 40.0, 1000.0),
        ("highpass_2_1hz_250", "highpass", 2, 1.0, 250.0),
        ("highpass_3_0.5hz_256", "highpass", 3, 0.5, 256.0),
        ("bandpass_4_8_30hz_250", "bandpass", 4, [8.0, 30.0], 250.0),
        ("bandpass_3_6_15hz_256", "bandpass", 3, [6.0, 15.0], 256.0),
        ("bandpass_2_5_40hz_160", "bandpass", 2, [5.0, 40.0], 160.0),
    ]:
        sos = signal.butter(order, cutoff, btype=kind, output="sos", fs=fs)
        cases.append(case(name, {"kind": kind, "order": order, "cutoff_hz": cutoff}, sos, fs, rng))
    for name, f0, q, fs in [("notch_50hz_q30_250", 50.0, 30.0, 250.0), ("notch_60hz_q35_256", 60.0, 35.0, 256.0)]:
        b, a = signal.iirnotch(f0, q, fs=fs)
        sos = signal.tf2sos(b, a)
        c = case(name, {"kind": "notch", "freq_hz": f0, "q": q}, sos, fs, rng)
        c["b"], c["a"] = b.tolist(), a.tolist()
        cases.append(c)
    OUT.write_text(json.dumps({"scipy_version": scipy.__version__, "cases": cases}, indent=None))
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes, {len(cases)} cases)")


def case(name, design, sos, fs, rng):
    t = np.arange(N_SAMPLES) / fs
    # Broadband noise plus tones in and out of every pass band, and an offset (tests edges).
    x = rng.standard_normal(N_SAMPLES) + 3.0 + np.sin(2 * np.pi * 10 * t) + 0.5 * np.sin(2 * np.pi * 50 * t)
    freqs_hz = np.linspace(0.0, fs / 2, N_FREQS, endpoint=False)
    _, h = signal.sosfreqz(sos, worN=freqs_hz, fs=fs)
    return {
        "name": name,
        "sfreq_hz": fs,
        "design": design,
        "x": x.tolist(),
        "freqs_hz": freqs_hz.tolist(),
        "h_re": h.real.tolist(),
        "h_im": h.imag.tolist(),
        "sosfilt": signal.sosfilt(sos, x).tolist(),
        "sosfiltfilt": signal.sosfiltfilt(sos, x).tolist(),
    }


if __name__ == "__main__":
    main()
