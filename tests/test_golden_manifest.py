"""Validation of a golden directory's manifest (issue 14): schema, complete entries, the library's rules.

One small float directory and one with the fixed model's words are written per module; every test edits a
copy of ``manifest.json`` and expects a one-line refusal (``GoldenError``; ``golden --check`` exit code 2,
no traceback) — never a KeyError, a "cannot reshape", or a check that passes on loosened tolerances.
"""

import json
import shutil

import numpy as np
import pytest

from lfkernels.cli import main as cli_main
from lfkernels.golden import (
    RULE_TABLE,
    RULES_SHA256,
    GoldenError,
    _rules_material,
    _sha256_json,
    check_golden,
    write_golden,
)

SHAPE = (5, 5, 20, 20)


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden_manifest")
    write_golden(out, shape=SHAPE, seed=1)
    return out


@pytest.fixture(scope="module")
def golden_fixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden_manifest_fixed")
    write_golden(out, shape=SHAPE, seed=1, fixed="")
    return out


def _edited(src, dst, edit):
    shutil.copytree(src, dst)
    m = json.loads((dst / "manifest.json").read_text())
    edit(m)
    (dst / "manifest.json").write_text(json.dumps(m, indent=1))
    return dst


def _entry(m, key):
    return next(e for e in m["entries"] if f"{e['stage']}.{e['name']}" == key)


def _refused(directory, capsys, backend="numpy", match=""):
    """``check_golden`` raises GoldenError; ``lfkernels golden --check`` exits 2 with one line on stderr."""
    with pytest.raises(GoldenError, match=match):
        check_golden(directory, backend)
    code = cli_main(["golden", "--check", str(directory), "--backend", backend])
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2, captured
    assert err.startswith("lfkernels golden: error: ") and "\n" not in err, err
    assert "Traceback" not in captured.err + captured.out and captured.out == ""
    return err


def _drop(key):
    def edit(m):
        m["entries"] = [e for e in m["entries"] if f"{e['stage']}.{e['name']}" != key]
    return edit


@pytest.mark.parametrize("name, edit, match", [
    ("deleted", _drop("gradients.L_tau"), "entry gradients.L_tau is missing"),
    ("deleted_input", _drop("input.L0"), "entry input.L0 is missing"),
    ("empty", lambda m: m.__setitem__("entries", []), "'entries' must be a non-empty list"),
    ("no_entries", lambda m: m.pop("entries"), "no 'entries' list"),
    ("not_object", lambda m: m["entries"].__setitem__(3, "x"), r"entries\[3\]: expected an object"),
    ("no_sha", lambda m: _entry(m, "filters.P_t").pop("sha256"), "entry filters.P_t: no 'sha256'"),
    ("duplicate", lambda m: m["entries"].append(dict(m["entries"][0])), "entry input.L0 appears twice"),
    ("unknown", lambda m: m["entries"].append({**m["entries"][0], "name": "L9",
                                               "files": {"npy": "input.L9.npy", "bin": "input.L9.bin"}}),
     "entry input.L9 is not an entry"),
    ("traversal", lambda m: _entry(m, "input.H")["files"].__setitem__("bin", "../input.H.bin"),
     "entry input.H: files must be"),
    ("shape", lambda m: _entry(m, "residual.R").__setitem__("shape", [5, 5, 20, 2, 10]),
     r"entry residual.R: shape \[5, 5, 20, 2, 10\], the 5x5x20x20 scene"),
    ("shape_and_nbytes", lambda m: _entry(m, "residual.R").update(shape=[5, 5, 10, 20, 1], nbytes=40000),
     "entry residual.R: shape"),
    ("dtype", lambda m: _entry(m, "input.L0").__setitem__("dtype", "<f8"), "entry input.L0: nbytes"),
    ("dtype_and_nbytes", lambda m: _entry(m, "input.L0").update(dtype="<i4"), "entry input.L0: dtype '<i4'"),
    ("role", lambda m: _entry(m, "input.L0").__setitem__("role", "expected"), "role 'expected', expected 'input'"),
    ("scene", lambda m: m["scene"].__setitem__("shape", [5, 5, 20]), "scene.shape"),
    ("options", lambda m: m["options"].__setitem__("mask_k", 1000.0), "options.mask_k is 1000.0"),
    ("not_json_object", lambda m: m.clear(), "format None"),
])
def test_a_malformed_manifest_is_refused_on_one_line(golden, tmp_path, capsys, name, edit, match):
    bad = _edited(golden, tmp_path / name, edit)
    _refused(bad, capsys, match=match)


@pytest.mark.parametrize("key, field", [("gradients.L_tau", "rtol"), ("normal.acc", "rtol"),
                                         ("residual.R", "atol"), ("mask.mask", "atol"), ("irls.weights", "atol")])
def test_a_loosened_tolerance_is_refused(golden, tmp_path, capsys, key, field):
    bad = _edited(golden, tmp_path / "loose", lambda m: _entry(m, key)["tolerance"].__setitem__(field, 1e30))
    err = _refused(bad, capsys, match=f"the recorded tolerance of {key}")
    assert "never the manifest's" in err


def test_every_rtol_set_to_1e30_is_refused(golden, tmp_path, capsys):
    def loosen(m):
        for e in m["entries"]:
            if "rtol" in e["tolerance"]:
                e["tolerance"]["rtol"] = 1e30
    _refused(_edited(golden, tmp_path / "loose", loosen), capsys, match="recorded tolerance")


def test_a_changed_rule_is_refused(golden, tmp_path, capsys):
    bad = _edited(golden, tmp_path / "rule", lambda m: _entry(m, "solve.twist")["tolerance"].update(rule="none"))
    _refused(bad, capsys, match="recorded tolerance of solve.twist")


def test_edited_rules_or_hash_are_refused(golden, tmp_path, capsys):
    bad = _edited(golden, tmp_path / "const", lambda m: m["comparison"]["constants"].__setitem__("GRAD_RTOL", 1.0))
    _refused(bad, capsys, match="do not hash to rules_sha256")
    bad = _edited(golden, tmp_path / "text", lambda m: m["rules"].__setitem__("abs", "anything goes"))
    _refused(bad, capsys, match="do not hash to rules_sha256")
    bad = _edited(golden, tmp_path / "hash", lambda m: m.__setitem__("rules_sha256", "0" * 64))
    _refused(bad, capsys, match="do not hash to rules_sha256")
    bad = _edited(golden, tmp_path / "nohash", lambda m: m.pop("rules_sha256"))
    _refused(bad, capsys, match="no rules_sha256")

    def rehashed(m):  # other rules, consistently recorded: written by another library (or forged)
        m["comparison"]["constants"]["GRAD_RTOL"] = 1.0
        m["rules_sha256"] = _sha256_json(_rules_material(m["rules"], m["comparison"]))
    err = _refused(_edited(golden, tmp_path / "other", rehashed), capsys, match="other comparison rules")
    assert RULES_SHA256[:12] in err


def test_the_manifest_records_the_library_rules(golden):
    m = json.loads((golden / "manifest.json").read_text())
    assert m["rules_sha256"] == RULES_SHA256 == _sha256_json(_rules_material(m["rules"], m["comparison"]))
    assert set(m["comparison"]["table"]) == set(RULE_TABLE)
    assert _entry(m, "residual.R")["tolerance"]["rule"] == "abs"


def test_the_check_uses_the_library_tolerance_not_the_manifest(golden, tmp_path, monkeypatch):
    """A derived bound that differs in its last bits (another machine's summation order) is accepted, and the
    comparison still uses the library's value."""
    import lfkernels.golden as gm

    def nudge(m):
        t = _entry(m, "residual.R")["tolerance"]
        t["atol"] = float(np.nextafter(t["atol"], 1.0))
    d = _edited(golden, tmp_path / "ulp", nudge)
    used = []
    real = gm._compare

    def spy(key, tol, *a, **k):
        used.append((key, tol))
        return real(key, tol, *a, **k)

    monkeypatch.setattr(gm, "_compare", spy)
    results = check_golden(d, "numpy")
    assert all(r.status in ("pass", "n/a") for r in results)
    lib = gm._library_tolerances(["residual.R"], {k: np.load(d / f"{k}.npy") for k in
                                                  ("gradients.L_tau", "residual.R", "input.margin")})
    assert dict(used)["residual.R"] == lib["residual.R"]


def test_a_truncated_bin_is_an_integrity_failure_not_a_reshape_error(golden, tmp_path, capsys):
    bad = tmp_path / "trunc"
    shutil.copytree(golden, bad)
    f = bad / "irls.acc.bin"
    f.write_bytes(f.read_bytes()[:-8])
    results = check_golden(bad, "numpy")
    assert [(r.stage, r.name, r.status) for r in results] == [("integrity", "irls.acc", "FAIL")]
    assert "holds 216 bytes" in results[0].note
    assert cli_main(["golden", "--check", str(bad), "--backend", "numpy"]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_an_npy_of_another_shape_is_an_integrity_failure(golden, tmp_path):
    bad = tmp_path / "npy"
    shutil.copytree(golden, bad)
    np.save(bad / "rows.a.npy", np.load(bad / "rows.a.npy").T.copy().reshape(6, -1))
    results = check_golden(bad, "numpy")
    assert [(r.name, r.status) for r in results] == [("rows.a", "FAIL")]


def test_fixed_manifest_entries_are_complete(golden_fixed, tmp_path, capsys):
    for key in ("fixed_input.q0", "fixed_irls.w_q", "fixed_solve.twist", "fixed_rows.a", "fixed_normal.tiles"):
        bad = _edited(golden_fixed, tmp_path / key, _drop(key))
        _refused(bad, capsys, backend="fixed", match=f"entry {key} is missing")
    bad = _edited(golden_fixed, tmp_path / "tol",
                  lambda m: _entry(m, "fixed_solve.twist")["tolerance"].__setitem__("rtol", 1.0))
    _refused(bad, capsys, backend="fixed", match="recorded tolerance of fixed_solve.twist")
    bad = _edited(golden_fixed, tmp_path / "params", lambda m: m["fixed"]["params"].__setitem__("bogus", 3))
    _refused(bad, capsys, backend="fixed", match="do not make a fixed model")
    bad = _edited(golden_fixed, tmp_path / "nofixed", lambda m: m.pop("fixed"))
    _refused(bad, capsys, match="no 'fixed' section")
    bad = _edited(golden_fixed, tmp_path / "q0shape", lambda m: _entry(m, "fixed_input.q0").update(
        shape=[5, 5, 400, 1, 1]))
    _refused(bad, capsys, backend="fixed", match="entry fixed_input.q0")


def test_fresh_directories_still_pass(golden, golden_fixed):
    assert all(r.status != "FAIL" for r in check_golden(golden, "numpy"))
    assert all(r.status != "FAIL" for r in check_golden(golden_fixed, "fixed"))
    assert all(r.status != "FAIL" for r in check_golden(golden_fixed, "numpy"))


def test_golden_cli_argument_errors(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for argv, name in ((["--out", str(tmp_path / "file")], "--out"),
                       (["--out", str(tmp_path / "g"), "--views", "3", "3"], "--views")):
        assert cli_main(["golden", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert name in err and "\n" not in err and "Traceback" not in err
    for argv, name in ((["--out", str(tmp_path / "g"), "--seed", "-1"], "--seed"),
                       (["--out", str(tmp_path / "g"), "--size", "0", "8"], "--size")):
        with pytest.raises(SystemExit) as exc:
            cli_main(["golden", *argv])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and name in err and "\n" not in err
    assert not (tmp_path / "g").exists()  # refused before anything was written
