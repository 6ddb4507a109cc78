#!/usr/bin/env python3
"""Convert the SSD-MobileNetV2 (Open Images V4) detector of npm `@mediapipe/objectron`
0.4.1675468480 to ONNX (opset 11) with PyPI `tflite2onnx` 0.4.1, and write its label map.

The package packs its assets into `objectron_solution_packed_assets.data`: bytes 0..184 are the
24-entry label map (`labelmap.txt`), bytes 184..9987912 the TFLite model
`object_detection_ssd_mobilenetv2_oidv4_fp16.tflite`. tflite2onnx turns the fp16 weights into
float32 and the layout into NCHW: input `normalized_input_image_tensor` [1,3,300,300], outputs
`raw_outputs/box_encodings` [1,1917,4] and `raw_outputs/class_predictions` [1,1917,24].

Usage: ssd_oidv4.py PACKAGE.tgz|ASSETS.data OUT_DIR
(writes OUT_DIR/ssd_oidv4.onnx and OUT_DIR/labelmap.txt)
"""

import logging
import os
import sys
import tarfile
import tempfile
from pathlib import Path

ASSETS_MEMBER = "package/objectron_solution_packed_assets.data"
ASSETS_SIZE = 9987912
LABELS_END = 184
MODEL_FILE = "ssd_oidv4.onnx"
LABELS_FILE = "labelmap.txt"
N_LABELS = 24


def read_assets(path):
    """The packed assets' bytes, from the npm tarball or the extracted .data file."""
    path = Path(path)
    if tarfile.is_tarfile(path):
        with tarfile.open(path) as tar:
            try:
                member = tar.extractfile(ASSETS_MEMBER)
            except KeyError:
                member = None
            if member is None:
                raise ValueError(f"{path} has no {ASSETS_MEMBER}")
            data = member.read()
    else:
        data = path.read_bytes()
    if len(data) != ASSETS_SIZE:
        raise ValueError(f"{path}: packed assets are {len(data)} bytes, expected {ASSETS_SIZE} (another package version?)")
    return data


def convert(source, out_dir):
    data = read_assets(source)
    labels, model = data[:LABELS_END], data[LABELS_END:]
    n_labels = len(labels.decode("utf-8").splitlines())
    if n_labels != N_LABELS:
        raise ValueError(f"{source}: label map has {n_labels} lines, expected {N_LABELS}")
    if model[4:8] != b"TFL3":
        raise ValueError(f"{source}: bytes {LABELS_END}.. are not a TFLite model")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # tflite2onnx warns about every fp16 tensor it widens; the conversion is checked instead.
    logging.disable(logging.WARNING)
    import tflite2onnx

    with tempfile.TemporaryDirectory() as tmp:
        tflite_path = os.path.join(tmp, "ssd.tflite")
        Path(tflite_path).write_bytes(model)
        part = out_dir / (MODEL_FILE + ".part")
        tflite2onnx.convert(tflite_path, str(part))
        part.replace(out_dir / MODEL_FILE)
    # Through a new file: the old one may be a link into a read-only folder.
    part = out_dir / (LABELS_FILE + ".part")
    part.write_bytes(labels)
    part.replace(out_dir / LABELS_FILE)


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-2], file=sys.stderr)
        return 2
    convert(argv[0], argv[1])
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except (OSError, ValueError, tarfile.TarError) as e:
        print(f"ssd_oidv4.py: {e}", file=sys.stderr)
        sys.exit(1)
