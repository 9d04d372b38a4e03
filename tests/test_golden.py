"""Golden vectors (``lfkernels.golden``): written from the float64 reference, checked on every backend that
``pytest --backends`` selects (tests/_backends.py; test_golden_fixed.py checks the fixed-point model).

One small scene is written once per module (7×7 views of 24×24 pixels: 3×3 used views, 20×20 used
pixels, a 4×4 tiling); every check re-runs a backend through the Backend interface on the stored
inputs with the tolerances of ``tests/test_backends.py``.
"""

import hashlib
import json

import numpy as np
import pytest
from _backends import backend_params

from lfkernels.golden import GoldenError, check_golden, format_results, main, write_golden

SHAPE = (7, 7, 24, 24)


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden")
    manifest = write_golden(out, shape=SHAPE, seed=3)
    return out, manifest


def test_manifest_describes_every_file(golden):
    out, manifest = golden
    assert manifest == json.loads((out / "manifest.json").read_text())
    assert manifest["lfkernels_version"] and "twist" in manifest["conventions"]
    assert "c fastest, then k, l, i, j" in manifest["conventions"]["ray_order"]
    names = {f"{e['stage']}.{e['name']}" for e in manifest["entries"]}
    for need in ("input.L0", "input.L1", "input.H", "filters.P_t", "tables.band_taps", "gradients.L_i",
                 "gradients.L_tau", "gradients.L_s", "rows.a", "rows.b", "normal.tiles", "normal.acc",
                 "solve.twist", "residual.R", "residual.power_db", "mask.mask", "irls.scale", "irls.weights",
                 "irls.acc", "irls.twist"):
        assert need in names, need
    for e in manifest["entries"]:
        raw = (out / e["files"]["bin"]).read_bytes()
        assert hashlib.sha256(raw).hexdigest() == e["sha256"]
        a = np.load(out / e["files"]["npy"])
        assert list(a.shape) == e["shape"] and a.dtype.str in (e["dtype"], "|u1") and a.tobytes() == raw
        assert e["byte_order"] == "little" and e["tolerance"]["rule"] and e["description"]
    T, S, V, U = SHAPE
    e = {f"{x['stage']}.{x['name']}": x for x in manifest["entries"]}
    assert e["input.L0"]["dtype"] == "<f4" and e["input.L0"]["shape"] == [T, S, V, U, 1]
    n = (T - 4) * (S - 4) * (V - 4) * (U - 4)
    assert e["rows.a"]["shape"] == [n, 6] and e["normal.tiles"]["shape"] == [4, 4, 28]


def test_rows_are_in_slab_order_and_sum_to_the_accumulators(golden):
    out, _ = golden
    idx = np.load(out / "rows.index.npy")
    # c fastest, then k, l, i, j: the flat index (((j S + i) V + l) U + k) C + c increases along the rows
    T, S, V, U = SHAPE
    flat = (((idx[:, 0] * S + idx[:, 1]) * V + idx[:, 2]) * U + idx[:, 3]) * 1 + idx[:, 4]
    assert np.all(np.diff(flat) > 0) and np.array_equal(idx[1, :4] - idx[0, :4], [0, 0, 0, 1])
    a, b = np.load(out / "rows.a.npy"), np.load(out / "rows.b.npy")
    acc, tiles = np.load(out / "normal.acc.npy"), np.load(out / "normal.tiles.npy")
    M = a.T @ a
    assert np.allclose(acc[:21], [M[i, j] for i in range(6) for j in range(i, 6)], rtol=1e-12)
    assert np.allclose(acc[21:27], a.T @ b, rtol=1e-12) and np.isclose(acc[27], b @ b, rtol=1e-12)
    assert np.allclose(tiles.sum(axis=(0, 1)), acc, rtol=1e-12, atol=0)


@pytest.mark.parametrize("backend", backend_params("lf", ("reference", "kernel")))
def test_every_backend_passes(golden, backend):
    out, _ = golden
    results = check_golden(out, backend)
    table = format_results(results)
    assert all(r.status in ("pass", "n/a") for r in results), table
    stages = {r.stage for r in results if r.status == "pass"}
    assert {"integrity", "gradients", "normal", "solve", "residual", "mask", "irls"} <= stages
    if backend == "numpy":  # the reference itself: exact up to float64 rounding
        assert max(r.max_rel for r in results if r.status == "pass") < 1e-12, table


def test_cli_writes_and_checks(tmp_path, capsys):
    out = tmp_path / "g"
    assert main(["--out", str(out), "--views", "5", "5", "--size", "20", "20", "--seed", "1"]) == 0
    assert (out / "manifest.json").is_file()
    assert main(["--check", str(out), "--backend", "numpy"]) == 0
    text = capsys.readouterr().out
    assert "irls" in text and "FAIL" not in text and "passed, 0 failed" in text


def test_tampered_file_is_reported(golden, tmp_path, capsys):
    src, manifest = golden
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in src.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    raw = bytearray((bad / "input.L1.bin").read_bytes())
    raw[100] ^= 0x01  # one bit of one float32 sample
    (bad / "input.L1.bin").write_bytes(bytes(raw))
    results = check_golden(bad, "numpy")
    assert [r.stage for r in results] == ["integrity"] and results[0].status == "FAIL"
    assert "input.L1" in results[0].name and "sha256" in results[0].note
    assert main(["--check", str(bad), "--backend", "numpy"]) == 1
    captured = capsys.readouterr()
    assert "altered" in captured.out and "nothing was run" in captured.err


def test_wrong_backend_and_directory_error_clearly(golden, tmp_path, capsys):
    out, _ = golden
    with pytest.raises(ValueError, match="unknown backend 'numpyy'"):
        check_golden(out, "numpyy")
    assert main(["--check", str(out), "--backend", "numpyy"]) == 2
    assert "unknown backend 'numpyy'" in capsys.readouterr().err
    with pytest.raises(GoldenError, match="no manifest.json"):
        check_golden(tmp_path, "numpy")
    with pytest.raises(SystemExit):
        main(["--check", str(out)])  # --backend is required with --check


def test_a_wrong_stage_fails_where_it_arises(golden):
    from lfkernels.reference.backend import NumpyBackend

    class Biased(NumpyBackend):
        """The reference with a residual off by 1e-5 (about 7x the stated bound on this scene)."""

        name = "biased"

        def residual(self, frames, twist, used_only=False):
            return super().residual(frames, twist, used_only) + 1e-5

    out, _ = golden
    results = {(r.stage, r.name): r for r in check_golden(out, Biased())}
    assert results[("residual", "R")].status == "FAIL"
    assert results[("gradients", "L_tau")].status == "pass" and results[("normal", "acc")].status == "pass"
    assert results[("solve", "twist")].status == "pass"
