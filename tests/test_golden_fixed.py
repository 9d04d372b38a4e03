"""Bit-exact golden vectors of the fixed-point model (``lfkernels.golden``, ``write_golden(..., fixed=SPEC)``).

One small scene (7×7 views of 24×24 pixels: 3×3 used views, 20×20 used pixels, a 4×4 tiling) is written
once per module with the fixed defaults; the checks re-run the fixed model and compare every integer
word exactly. Tampering tests work on copies.
"""

import hashlib
import json
import shutil

import numpy as np
import pytest

from lfkernels.fixed import DEFAULTS, FixedBackend
from lfkernels.fixed.normal import PAIRS
from lfkernels.fixed.qformat import rshift
from lfkernels.golden import FIXED_STAGES, GoldenError, check_golden, format_results, main, write_golden
from lfkernels.pipeline import prepare_frames
from lfkernels.reference.normal import pack

SHAPE = (7, 7, 24, 24)


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden_fixed")
    manifest = write_golden(out, shape=SHAPE, seed=3, fixed="")
    return out, manifest


def _entries(manifest):
    return {f"{e['stage']}.{e['name']}": e for e in manifest["entries"]}


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _flip(directory, key, byte=3, fix_sha=True):
    """Flip the lowest bit of one byte of ``key``'s .bin (and, with ``fix_sha``, update its .npy and sha256)."""
    manifest = json.loads((directory / "manifest.json").read_text())
    e = _entries(manifest)[key]
    f = directory / e["files"]["bin"]
    raw = bytearray(f.read_bytes())
    raw[byte] ^= 0x01
    f.write_bytes(bytes(raw))
    if fix_sha:
        a = np.frombuffer(bytes(raw), dtype=np.dtype(e["dtype"])).reshape(e["shape"])
        np.save(directory / e["files"]["npy"], a)
        e["sha256"] = hashlib.sha256(bytes(raw)).hexdigest()
        (directory / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")


def test_write_and_check_pass_exactly(golden):
    out, manifest = golden
    results = check_golden(out, "fixed")
    table = format_results(results)
    assert all(r.status in ("pass", "n/a") for r in results), table
    passed = [r for r in results if r.status == "pass"]
    assert {r.stage for r in passed} == {"integrity", *FIXED_STAGES}, table
    ints = [r for r in passed if r.tolerance == "exact"]
    assert ints and all(r.max_abs == 0 for r in ints)
    # every fixed entry of the manifest was compared, and the float entries are one n/a line
    n_fixed = sum(e.get("model") == "fixed" for e in manifest["entries"])
    assert len(passed) - 1 == n_fixed == manifest["fixed"]["integer_entries"] + 5
    assert [r.stage for r in results if r.status == "n/a"] == ["float"]


def test_manifest_records_formats_and_configuration(golden):
    out, manifest = golden
    cfg = manifest["fixed"]
    assert cfg["params"] == DEFAULTS and cfg["input_range"] == "pair" and cfg["spec"] == "fixed:10,48"
    assert cfg["lsb"] == (cfg["range"][1] - cfg["range"][0]) / (2 ** DEFAULTS["input_bits"] - 1)
    e = _entries(manifest)
    names = set(e)
    for need in ("fixed_input.q0", "fixed_input.q1", "fixed_input.range", "fixed_taps.P_t", "fixed_taps.band_D_u",
                 "fixed_gradients.M2", "fixed_gradients.Delta", "fixed_gradients.PsDt_M", "fixed_gradients.L_i",
                 "fixed_gradients.L_j", "fixed_gradients.L_k", "fixed_gradients.L_l", "fixed_gradients.L_tau",
                 "fixed_geometry.chain", "fixed_geometry.rays", "fixed_rows.a", "fixed_rows.b", "fixed_normal.shifts",
                 "fixed_normal.acc", "fixed_normal.tiles", "fixed_normal.scale", "fixed_solve.twist",
                 "fixed_irls.w_q", "fixed_irls.acc", "fixed_irls.twist"):
        assert need in names, need
    for key, x in e.items():
        if x.get("model") != "fixed" or x["dtype"] == "<f8":
            continue
        assert x["tolerance"]["rule"] == "exact" and np.dtype(x["dtype"]).kind in "iu", key
        fmts = x["qformat"] if isinstance(x["qformat"], list) else [x["qformat"]]
        if isinstance(x["qformat"], list):
            assert len(fmts) == x["shape"][x["qformat_axis"]], key
        width = 8 * np.dtype(x["dtype"]).itemsize
        for f in fmts:
            assert set(f) >= {"q", "signed", "int_bits", "frac", "bits", "bound"}, key
            assert f["bits"] == f["int_bits"] + f["frac"] + f["signed"] and f["bits"] <= width, key
        a = np.load(out / x["files"]["npy"])
        raw = np.frombuffer((out / x["files"]["bin"]).read_bytes(), dtype=np.dtype(x["dtype"]).newbyteorder("<"))
        assert np.array_equal(a.reshape(-1), raw) and list(a.shape) == x["shape"], key
        assert hashlib.sha256(raw.tobytes()).hexdigest() == x["sha256"]
    # formats at the defaults (kernels/README.md): 10-bit codes, 15-bit pass words, 18-bit rows, 16-bit coefficients
    assert e["fixed_input.q0"]["qformat"]["q"] == "uQ10.0" and e["fixed_input.q0"]["dtype"] == "<u2"
    assert e["fixed_gradients.L_tau"]["qformat"]["q"] == "sQ10.4"
    assert e["fixed_gradients.L_i"]["qformat_used_slab"]["bits"] == 14
    assert [f["bits"] for f in e["fixed_rows.a"]["qformat"]] == [18] * 6 and e["fixed_rows.a"]["qformat_axis"] == 1
    assert [f["bits"] for f in e["fixed_geometry.rays"]["qformat"]] == [16] * 4
    assert all(f["bits"] <= 48 for f in e["fixed_normal.acc"]["qformat"]) and e["fixed_normal.acc"]["dtype"] == "<i8"
    table = {f["name"]: f["q"] for f in cfg["formats"]}
    assert [f["q"] for f in e["fixed_normal.acc"]["qformat"]] == [table[f"S[{x},{y}]"] for x, y in PAIRS]


def test_words_are_the_models_and_reproduce_by_hand(golden):
    """A port's own diff: the stored rows and shifts give the stored sums, which give the model's system."""
    out, manifest = golden
    ld = lambda k: np.load(out / f"{k}.npy").astype(np.int64)  # noqa: E731
    a, b, k = ld("fixed_rows.a"), ld("fixed_rows.b"), ld("fixed_normal.shifts")
    cols = [a[:, i] for i in range(6)] + [b]
    S = np.array([rshift(cols[x] * cols[y], int(k[n])).sum() for n, (x, y) in enumerate(PAIRS)])
    assert np.array_equal(S, ld("fixed_normal.acc"))
    assert np.array_equal(ld("fixed_normal.tiles").sum(axis=(0, 1)), S)  # tiles share the whole slab's shifts
    idx = np.load(out / "rows.index.npy")  # ray order: the float rows' (j, i, l, k, c)
    m = manifest["options"]["margin"]
    Ltau = ld("fixed_gradients.L_tau")
    assert np.array_equal(b, Ltau[idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3], idx[:, 4]])  # b fits unrounded here
    assert Ltau.shape == (*SHAPE, 1) and m == [2, 2, 2, 2]
    L0, L1 = np.load(out / "input.L0.npy"), np.load(out / "input.L1.npy")
    from lfkernels import Intrinsics

    K = Intrinsics(np.load(out / "input.H.npy"), float(np.load(out / "input.D.npy")[0]))
    be = FixedBackend()
    ne = be.normal_equations(prepare_frames(L0, L1, K, backend=be))
    assert np.array_equal(S * np.load(out / "fixed_normal.scale.npy"), pack(ne))


def test_value_mismatch_fails_on_that_stage(golden, tmp_path):
    out, _ = golden
    bad = _copy(out, tmp_path / "rows")
    _flip(bad, "fixed_rows.a")  # sha256 and .npy updated: the files are consistent, the value is wrong
    results = check_golden(bad, "fixed")
    failed = [(r.stage, r.name) for r in results if r.status == "FAIL"]
    assert failed == [("fixed_rows", "a")], format_results(results)
    r = next(r for r in results if r.status == "FAIL")
    assert r.max_abs > 0 and "1 of" in r.note and "words differ" in r.note
    assert main(["--check", str(bad), "--backend", "fixed"]) == 1
    bad = _copy(out, tmp_path / "acc")
    _flip(bad, "fixed_normal.acc", byte=8 * 27)  # the low bit of E
    results = check_golden(bad, "fixed")
    failed = [r for r in results if r.status == "FAIL"]
    assert [(r.stage, r.name, r.max_abs) for r in failed] == [("fixed_normal", "acc", 1.0)]
    assert "(27,)" in failed[0].note
    # the codes are the datapath's input: a wrong code fails at the quantisation and everything it feeds
    bad = _copy(out, tmp_path / "q0")
    _flip(bad, "fixed_input.q0", byte=2 * 2000)
    results = {(r.stage, r.name): r.status for r in check_golden(bad, "fixed")}
    assert results[("fixed_input", "q0")] == "FAIL" and results[("fixed_input", "q1")] == "pass"
    assert results[("fixed_gradients", "M2")] == "FAIL" and results[("fixed_taps", "P_t")] == "pass"


def test_integrity_failure_runs_nothing(golden, tmp_path, capsys):
    out, _ = golden
    bad = _copy(out, tmp_path / "sha")
    _flip(bad, "fixed_gradients.L_k", fix_sha=False)
    results = check_golden(bad, "fixed")
    assert [(r.stage, r.status) for r in results] == [("integrity", "FAIL")]
    assert "fixed_gradients.L_k" in results[0].name and "sha256" in results[0].note
    assert main(["--check", str(bad)]) == 1  # --backend defaults to fixed for a fixed directory
    captured = capsys.readouterr()
    assert "altered" in captured.out and "nothing was run" in captured.err


def test_other_configuration_is_refused(golden, capsys):
    out, _ = golden
    with pytest.raises(GoldenError, match=r"input_bits=12 \(stored 10\)"):
        check_golden(out, "fixed:12")
    with pytest.raises(GoldenError, match="input_range"):
        check_golden(out, FixedBackend(input_range=(0.0, 1.0)))
    assert main(["--check", str(out), "--backend", "fixed:10,40"]) == 2
    assert "acc_bits=40 (stored 48)" in capsys.readouterr().err
    assert all(r.status != "FAIL" for r in check_golden(out, "fixed:10,48"))  # the same configuration, spelled out
    assert all(r.status != "FAIL" for r in check_golden(out, FixedBackend()))


def test_float_backend_checks_the_float_entries(golden):
    out, _ = golden
    results = check_golden(out, "numpy")
    assert all(r.status in ("pass", "n/a") for r in results), format_results(results)
    fixed = [r for r in results if r.stage == "fixed"]
    assert len(fixed) == 1 and fixed[0].status == "n/a" and "--backend fixed" in fixed[0].note
    assert not any(r.stage.startswith("fixed_") for r in results)


def test_cli_spec_and_input_range(tmp_path, capsys):
    out = tmp_path / "g"
    argv = ["--out", str(out), "--views", "5", "5", "--size", "20", "20", "--seed", "1",
            "--fixed", "10,acc_bits=40,row_bits=16", "--input-range", "-0.5", "1.5"]
    assert main(argv) == 0
    assert "bit-exact integer words of fixed:10,40,row_bits=16" in capsys.readouterr().out
    cfg = json.loads((out / "manifest.json").read_text())["fixed"]
    assert cfg["params"] == {**DEFAULTS, "acc_bits": 40, "row_bits": 16} and cfg["input_range"] == [-0.5, 1.5]
    assert cfg["range"] == [-0.5, 1.5]
    assert main(["--check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "fixed_normal" in text and "FAIL" not in text and " 0 failed" in text
    with pytest.raises(SystemExit):  # --fixed goes with --out
        main(["--check", str(out), "--fixed", "10"])
    with pytest.raises(SystemExit):  # --input-range needs --fixed
        main(["--out", str(tmp_path / "h"), "--input-range", "0", "1"])
    assert main(["--out", str(tmp_path / "h"), "--fixed", "10,acc_bits=99"]) == 2
    assert "acc_bits" in capsys.readouterr().err


def test_fixed_backend_on_float_vectors_says_why(tmp_path):
    out = tmp_path / "float"
    write_golden(out, shape=(5, 5, 20, 20), seed=1)
    results = check_golden(out, "fixed")
    assert results[1].stage == "fixed" and results[1].status == "n/a" and "--fixed" in results[1].note
    assert any(r.status == "FAIL" for r in results)  # by design: quantisation error above the float tolerances


def test_a_changed_model_fails_where_it_changes(golden, monkeypatch):
    import lfkernels.fixed.backend as fb

    real = fb.accumulate

    def off_by_one(words, plan, w_q=None, weight_bits=0, region=()):
        S = real(words, plan, w_q, weight_bits, region)
        S[27] += 1  # E one LSB off, every call (whole, tiles, weighted)
        return S

    monkeypatch.setattr(fb, "accumulate", off_by_one)
    out, _ = golden
    results = check_golden(out, "fixed")
    failed = {(r.stage, r.name) for r in results if r.status == "FAIL"}
    assert failed == {("fixed_normal", "acc"), ("fixed_normal", "tiles"), ("fixed_irls", "acc")}, \
        format_results(results)
