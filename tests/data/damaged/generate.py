"""Writes the damaged input files of this folder (issue 14: every CLI command over them, no traceback).

Run from the repository root (it needs only numpy, h5py and the standard library)::

    PYTHONPATH=src python tests/data/damaged/generate.py

``tests/test_cli_damaged.py`` runs every command that reads a file over each of them and
expects one line on stderr naming the file or the field, exit code 2, and no traceback.
"""
import io
import json
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GOOD = "time [s],u [V],y [um]\n" + "".join(f"{k * 1e-3:.3f},{np.sin(k / 10):.6f},{np.cos(k / 10):.6f}\n"
                                            for k in range(200))


def main():
    (HERE / "latin1.csv").write_bytes(("time [s],Spannung [\u00b5V],y [um]\n# Messung f\u00fcr Pr\u00fcfstand\n"
                                       + GOOD.split("\n", 1)[1]).encode("latin-1"))
    (HERE / "empty.csv").write_bytes(b"")
    (HERE / "header_only.csv").write_text("time [s],u [V],y [um]\n")
    (HERE / "binary.csv").write_bytes(bytes(range(256)) * 4)
    (HERE / "ragged.csv").write_text("time [s],u [V],y [um]\n0,1,2\n0.001,1\n0.002,1,2,3\n")
    (HERE / "text_cells.csv").write_text(GOOD + "0.200,hello,world\n")
    (HERE / "huge_cell.csv").write_text(GOOD.replace(GOOD.splitlines()[50], "0.049,1e400,0.5"))
    (HERE / "not_hdf5.h5").write_text("this is not an HDF5 file\n")
    (HERE / "truncated.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    (HERE / "not_mat.mat").write_text("MATLAB 5.0 MAT-file, but only text after this header\n")
    (HERE / "truncated.mat").write_bytes(b"MATLAB 5.0 MAT-file, Platform: GLNXA64".ljust(116, b" ")
                                         + bytes(8) + b"\x00\x01IM" + b"\x0e\x00\x00\x00\xff\xff\x00\x00")
    depth = 5_000
    (HERE / "deep.json").write_text("[" * depth + "]" * depth)
    (HERE / "model_invalid.json").write_text('{"format": "piezohybrid-narx-model", "format_version": 1,')
    (HERE / "model_latin1.json").write_bytes('{"format": "piezohybrid-narx-model", "note": "f\u00fcr"}'.encode("latin-1"))
    (HERE / "model_pickled.json").write_text(json.dumps({
        "format": "piezohybrid-narx-model", "format_version": 1, "kind": "arx",
        "spec": {"input_lags": 1, "output_lags": 1, "delay": 1}, "dt": 1e-3, "normalise": "none",
        "x_normaliser": {"method": "none"}, "y_normaliser": {"method": "none"}, "estimator": {},
        "training": {}, "hybrid": None, "npz": "model_pickled.npz",
        "arrays": {name: {"shape": [3], "dtype": "float64", "sha256": "0" * 64}
                   for name in ("estimator.coef", "x_scale", "x_offset", "y_scale", "y_offset", "kernel_params")}}))
    buf = io.BytesIO()
    np.save(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(HERE / "model_pickled.npz", "w") as z:
        z.writestr("estimator.coef.npy", buf.getvalue())
    (HERE / "preset_deep.json").write_text("{" + '"a":{' * depth + "}" * (depth + 1))
    (HERE / "preset_latin1.json").write_bytes('{"name": "b\u00fchne", "kind": "stack"}'.encode("latin-1"))


if __name__ == "__main__":
    main()
