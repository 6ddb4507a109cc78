"""Reference for noir-decode's SSVEP CCA, on real EEG (Kalunga 2016 SSVEP Exoskeleton, CC0).

Takes 12 trials (4 per class) of ../shared/data/eeg/npz/kalunga_s01_k1.npz, the 1 s window starting
0.5 s after onset, and writes them as raw float32 (trial, channel, sample) to
shared/decode/tests/fixtures/kalunga_s01_k1_w1s.f32, with the metadata and this reference's
canonical correlations in kalunga_s01_k1_w1s.json. Definition (the NOIR paper's decoder):
notch at the mains frequency (scipy iirnotch, Q 30, applied with sosfiltfilt to the window),
references sin/cos at f and 2f, canonical correlation = largest singular value of
orth(Xc)^T orth(Yc) with columns centred (exact; rank-deficient data is handled by orth's SVD).

    scripts/setup --reference
    build/venv/bin/python tools/reference/gen_cca_fixture.py
"""

import json
import pathlib

import numpy as np
from scipy import linalg, signal

ROOT = pathlib.Path(__file__).resolve().parents[2]
SRC = ROOT.parent / "shared/data/eeg/npz/kalunga_s01_k1.npz"
OUT = ROOT / "shared/decode/tests/fixtures"
OFFSET_S, WINDOW_S, N_HARMONICS, NOTCH_Q, PER_CLASS = 0.5, 1.0, 2, 30.0, 4


def cca_rho(x, y):
    xc, yc = x - x.mean(0), y - y.mean(0)
    return linalg.svd(linalg.orth(xc).T @ linalg.orth(yc), compute_uv=False)[0]


def trca_filter(trials):
    """Nakanishi 2018: w maximising inter-trial covariance S over the variance Q (centred trials)."""
    xs = [x - x.mean(1, keepdims=True) for x in trials]
    total = sum(xs)
    s = total @ total.T - sum(x @ x.T for x in xs)
    q = sum(x @ x.T for x in xs)
    vals, vecs = linalg.eigh(s, q)
    return vecs[:, np.argmax(vals)]


def corr(a, b):
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def trca_leave_one_out(windows, labels, notch, n_classes):
    """Each trial scored by TRCA and ensemble TRCA fitted on all the other trials."""
    # Notched and centred per channel: only the response's shape matters, not DC offsets (which
    # would otherwise weigh on the ensemble's concatenated correlation).
    x = signal.sosfiltfilt(notch, windows, axis=2)
    x = x - x.mean(axis=2, keepdims=True)
    plain, ensemble = [], []
    for i in range(len(x)):
        keep = [j for j in range(len(x)) if j != i]
        filters, templates = [], []
        for c in range(n_classes):
            trials = [x[j] for j in keep if labels[j] == c]
            filters.append(trca_filter(trials))
            templates.append(np.mean(trials, axis=0))
        w = np.column_stack(filters)
        test = x[i]
        plain.append([corr(filters[c] @ test, filters[c] @ templates[c]) for c in range(n_classes)])
        ensemble.append([corr(w.T @ test, w.T @ templates[c]) for c in range(n_classes)])
    return np.array(plain), np.array(ensemble)


def main() -> None:
    d = np.load(SRC, allow_pickle=False)
    fs = float(d["fs"])
    freqs = [float(f) for f in d["freqs"]]
    meta = json.loads(str(d["meta"]))
    line_hz = float(meta["line_freq"])
    a, n = int(round(OFFSET_S * fs)), int(round(WINDOW_S * fs))
    picks = np.concatenate([np.flatnonzero(d["y"] == c)[:PER_CLASS] for c in range(len(freqs))])
    picks.sort()
    windows = d["X"][picks, :, a : a + n].astype(np.float32)
    t = np.arange(n) / fs
    refs = [
        np.column_stack([fn(2 * np.pi * h * f * t) for h in range(1, N_HARMONICS + 1) for fn in (np.sin, np.cos)])
        for f in freqs
    ]
    notch = signal.tf2sos(*signal.iirnotch(line_hz, NOTCH_Q, fs=fs))
    # FBCCA (Chen et al. 2015 layout and weights; 4th-order Butterworth sub-bands, zero-phase).
    bands = [signal.butter(4, [8.0 * n, 88.0], btype="bandpass", output="sos", fs=fs) for n in range(1, 6)]
    weights = [n ** -1.25 + 0.25 for n in range(1, 6)]
    rhos, fb = [], []
    for w in windows.astype(np.float64):
        notched = signal.sosfiltfilt(notch, w, axis=1)
        x = notched.T  # (n_samples, n_channels)
        rhos.append([float(cca_rho(x, y)) for y in refs])
        scores = np.zeros(len(freqs))
        for sos, wt in zip(bands, weights):
            xb = signal.sosfiltfilt(sos, notched, axis=1).T
            scores += wt * np.array([cca_rho(xb, y) for y in refs]) ** 2
        fb.append(scores.tolist())
    rhos, fb = np.array(rhos), np.array(fb)
    trca, etrca = trca_leave_one_out(windows.astype(np.float64), d["y"][picks], notch, len(freqs))
    OUT.mkdir(parents=True, exist_ok=True)
    windows.tofile(OUT / "kalunga_s01_k1_w1s.f32")
    info = {
        "source": "kalunga_s01_k1.npz (SSVEP Exoskeleton, Kalunga et al. 2016, CC0)",
        "sfreq_hz": fs,
        "freqs_hz": freqs,
        "ch_names": [str(c) for c in d["ch_names"]],
        "line_hz": line_hz,
        "notch_q": NOTCH_Q,
        "n_harmonics": N_HARMONICS,
        "offset_s": OFFSET_S,
        "window_s": WINDOW_S,
        "n_trials": int(len(picks)),
        "n_channels": int(windows.shape[1]),
        "n_samples": int(n),
        "trial_index": picks.tolist(),
        "labels": d["y"][picks].tolist(),
        "rho": rhos.tolist(),
        "predictions": rhos.argmax(1).tolist(),
        "fbcca_scores": fb.tolist(),
        "fbcca_predictions": fb.argmax(1).tolist(),
        "trca_loo_scores": trca.tolist(),
        "etrca_loo_scores": etrca.tolist(),
    }
    (OUT / "kalunga_s01_k1_w1s.json").write_text(json.dumps(info, indent=1))
    acc = float((rhos.argmax(1) == d["y"][picks]).mean())
    fb_acc = float((fb.argmax(1) == d["y"][picks]).mean())
    y = d["y"][picks]
    print(
        f"wrote {len(picks)} trials, reference accuracy CCA {acc:.3f} FBCCA {fb_acc:.3f} "
        f"TRCA {float((trca.argmax(1) == y).mean()):.3f} eTRCA {float((etrca.argmax(1) == y).mean()):.3f} (leave-one-out)"
    )


if __name__ == "__main__":
    main()
