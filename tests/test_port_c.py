"""The C reference of the fixed datapath (``kernels/c/``) against ``golden --fixed`` folders, bit for bit.

Three scenes, sizes and width sets (the golden command's default scene and widths; 3 colours at
12-bit input with narrower rows and coefficients; a small one at 8-bit input with 6-bit taps). Each
folder is written once; the C reference is built with ``cc -std=c99 -O2 -Wall -Wextra -Werror`` by
``lfkernels golden --port-check`` and must match every stage. The compile-and-run tests skip with a
reason when there is no C compiler; the sanitizer run skips where the compiler cannot link ASan/UBSan.
"""

import ctypes
import hashlib
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from lfkernels.fixed import DEFAULTS
from lfkernels.fixed.backend import FixedBackend
from lfkernels.fixed.gradients import quantise_input
from lfkernels.fixed.qformat import rshift_int
from lfkernels.golden import GoldenError, main, write_golden
from lfkernels.golden._port import CFLAGS, c_dir, find_compiler, header_text, index_text, port_check

CC = find_compiler()
requires_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or clang; or $CC) on this machine")

#: (scene, (T, S, V, U), channels, seed, fixed SPEC); the first is what `golden --out DIR --fixed` writes
CASES = {
    "golden-default": ("moving-object", (9, 9, 32, 32), 1, 0, ""),
    "plane-rgb-12bit": ("plane", (5, 9, 20, 28), 3, 1, "12,40,row_bits=16,coef_bits=12"),
    "two-planes-8bit": ("two-planes", (5, 5, 16, 16), 1, 2, "8,32,tap_bits=6,grad_frac=2,weight_bits=12"),
}


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    out = {}
    for name, (scene, shape, channels, seed, spec) in CASES.items():
        d = tmp_path_factory.mktemp(name)
        out[name] = (d, write_golden(d, scene=scene, shape=shape, channels=channels, seed=seed, fixed=spec))
    return out


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    """One build folder per configuration, shared by the tests (port_check reuses an identical build)."""
    root = tmp_path_factory.mktemp("builds")
    return lambda name: root / name


def _fixed_keys(manifest):
    return [f"{e['stage']}.{e['name']}" for e in manifest["entries"] if e.get("model") == "fixed"]


def test_checked_in_header_is_the_generated_one():
    assert (c_dir() / "lfk_params.h").read_text() == header_text(DEFAULTS)
    text = header_text({**DEFAULTS, "input_bits": 12, "tap_bits": 8})
    assert "#define LFK_INPUT_BITS 12" in text and "#define LFK_TAPS_P_T {8, 64, 112, 64, 8}" in text


def test_header_refuses_bad_maxima():
    with pytest.raises(ValueError, match="maxima"):
        header_text(DEFAULTS, maxima={"LFK_MAX_FIELD": 0})
    with pytest.raises(ValueError, match="maxima"):
        header_text(DEFAULTS, maxima={"LFK_MAX_NOPE": 4})


def test_index_lists_every_fixed_entry_with_its_formats(folders):
    d, manifest = folders["two-planes-8bit"]
    text = index_text(d, manifest)
    listed = re.findall(r"^entry (\S+) ", text, flags=re.M)
    assert set(_fixed_keys(manifest)) | {"input.L0", "input.L1"} == set(listed)
    assert "param input_bits 8" in text and "param tap_bits 6" in text
    assert re.search(r"^fmt fixed_normal\.acc 28 ", text, flags=re.M)
    assert len(re.findall(r"^slabfmt fixed_gradients\.L_", text, flags=re.M)) == 5


@requires_cc
@pytest.mark.parametrize("case", list(CASES))
def test_c_reference_matches_every_stage(folders, builds, case):
    d, manifest = folders[case]
    res = port_check(d, builds(case), quiet=True)
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert "DIFF" not in out and out.rstrip().endswith("PASS: 0 entries differ")
    ok = set(re.findall(r"^(\S+)\s+\d+ (?:words|float64)\s+ok", out, flags=re.M))
    # every stored fixed entry (integer words and the host's floats) was compared, except the
    # configuration inputs: the geometry words the host quantises (their bounds are checked)
    missing = set(_fixed_keys(manifest)) - ok
    assert missing == {"fixed_geometry.chain", "fixed_geometry.rays", "fixed_irls.w_q", "fixed_irls.w_exp"}, missing
    assert re.search(r"fixed_solve\.twist .*ok \(rel_norm", out)


def _flip(directory, key, index, by=1):
    """Add ``by`` to word ``index`` of ``key`` (its .bin, .npy and sha256 updated: a consistent but wrong folder)."""
    manifest = json.loads((directory / "manifest.json").read_text())
    e = next(e for e in manifest["entries"] if f"{e['stage']}.{e['name']}" == key)
    f = directory / e["files"]["bin"]
    a = np.frombuffer(f.read_bytes(), dtype=np.dtype(e["dtype"])).copy()
    a[index] += by
    f.write_bytes(a.tobytes())
    np.save(directory / e["files"]["npy"], a.reshape(e["shape"]))
    e["sha256"] = hashlib.sha256(a.tobytes()).hexdigest()
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")


@requires_cc
def test_a_wrong_word_is_reported_at_its_index(folders, builds, tmp_path):
    src, _ = folders["two-planes-8bit"]
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    _flip(bad, "fixed_rows.a", 37)
    res = port_check(bad, builds("two-planes-8bit"), quiet=True)
    assert res.returncode == 1, res.stdout + res.stderr
    assert re.search(r"^fixed_rows\.a .*DIFF at index 37 ", res.stdout, flags=re.M), res.stdout
    # the sums run from the stored rows: the wrong word shows there too, the gradients stay clean
    assert re.search(r"^fixed_normal\.acc .*DIFF", res.stdout, flags=re.M)
    assert not re.search(r"^fixed_gradients\.\S+ .*DIFF", res.stdout, flags=re.M)
    assert res.stdout.rstrip().endswith("entries differ") and "FAIL" in res.stdout


@requires_cc
def test_a_stored_input_outside_its_format_is_refused(folders, builds, tmp_path):
    src, manifest = folders["plane-rgb-12bit"]   # codes stored as uint16: room for 2^B
    bad = tmp_path / "wide"
    shutil.copytree(src, bad)
    top = 2 ** manifest["fixed"]["params"]["input_bits"] - 1
    q0 = np.load(bad / "fixed_input.q0.npy").reshape(-1)
    _flip(bad, "fixed_input.q0", 5, top + 1 - int(q0[5]))   # the code 2^B: one past the ADC's range
    res = port_check(bad, builds("plane-rgb-12bit"), quiet=True)
    assert res.returncode == 2
    assert re.search(r"^fixed_input\.q0 .*DIFF at index 5 ", res.stdout, flags=re.M)
    assert f"fixed_input.q0[5] = {top + 1} lies outside its format [0, {top}]" in res.stderr


def test_an_altered_file_is_refused_before_building(folders, tmp_path):
    src, _ = folders["two-planes-8bit"]
    bad = tmp_path / "altered"
    shutil.copytree(src, bad)
    f = bad / "fixed_rows.b.bin"
    raw = bytearray(f.read_bytes())
    raw[0] ^= 1
    f.write_bytes(bytes(raw))
    with pytest.raises(GoldenError, match="altered or are missing"):
        port_check(bad, tmp_path / "build", quiet=True)


@requires_cc
def test_a_scene_over_the_static_maxima_is_refused_by_name(folders, tmp_path):
    d, _ = folders["two-planes-8bit"]
    res = port_check(d, tmp_path / "build", quiet=True, maxima={"LFK_MAX_FIELD": 1000})
    assert res.returncode == 2
    assert "LFK_MAX_FIELD" in res.stderr and "6400" in res.stderr


@pytest.mark.slow
@requires_cc
def test_sanitizers_find_nothing(folders, tmp_path):
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    if subprocess.run([CC, *flags, str(probe), "-o", str(tmp_path / "probe")], capture_output=True).returncode != 0:
        pytest.skip(f"{CC} cannot build with {' '.join(flags)}")
    d, _ = folders["plane-rgb-12bit"]
    res = port_check(d, tmp_path / "build", extra_flags=flags, quiet=True)
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    assert "runtime error" not in res.stderr and "AddressSanitizer" not in res.stderr


@requires_cc
def test_cli_port_check(folders, capsys, tmp_path):
    d, _ = folders["two-planes-8bit"]
    assert main(["--port-check", str(d)]) == 0
    assert capsys.readouterr().out.rstrip().endswith("PASS: 0 entries differ")
    assert main(["--port-check", str(tmp_path)]) == 2
    assert "no manifest.json" in capsys.readouterr().err


def _readme_row(text, kernel):
    row = next(ln for ln in text.splitlines() if ln.startswith(f"| `{kernel}` |"))
    return [c.strip() for c in row.strip("|").split("|")]


@requires_cc
def test_cost_figures_match_the_kernel_table(folders, builds):
    d, _ = folders["golden-default"]
    out = port_check(d, builds("golden-default"), quiet=True).stdout
    cost = [ln for ln in out.splitlines() if ln.startswith(("cost per", "bits per"))]
    assert len(cost) == 3, out
    readme = (c_dir().parent / "README.md").read_text()
    for ln in cost:   # the note quotes the driver's lines for this scene
        assert f"    {ln}\n" in readme, ln
    macs = int(re.search(r"passes (\d+) MAC, (\d+) rshift", cost[0]).group(1))
    # kernel table columns: kernel, formula, mul, add, loads, stores, bytes
    assert _readme_row(readme, "grad_lines")[2].startswith(f"{macs} FMA")
    m = re.search(r"accumulators (\d+) mul, (\d+) add, (\d+) rshift \(weighted \+(\d+) mul", cost[1])
    acc, weighted = int(m.group(1)), int(m.group(4))
    assert acc == 28 and weighted == 7
    assert f"+ {acc + weighted} f64" in _readme_row(readme, "normal_partials")[2]
    assert re.search(r"line buffers \(one line, 15-bit words\) t 9, s 9, v 32, u 32 words", cost[0])


@pytest.fixture(scope="module")
def clib(tmp_path_factory):
    """The datapath and host functions of kernels/c as a shared library (the defaults' header)."""
    if CC is None:
        pytest.skip("no C compiler (cc, gcc or clang; or $CC) on this machine")
    d = tmp_path_factory.mktemp("clib")
    for name in ("lfk_fixed.c", "lfk_host.c", "lfk_fixed.h"):
        shutil.copyfile(c_dir() / name, d / name)
    (d / "lfk_params.h").write_text(header_text(DEFAULTS))
    so = d / "liblfk.so"
    subprocess.run([CC, *CFLAGS, "-shared", "-fPIC", str(d / "lfk_fixed.c"), str(d / "lfk_host.c"), "-o", str(so),
                    "-lm"], check=True, capture_output=True)
    lib = ctypes.CDLL(str(so))
    lib.lfk_rshift.restype = ctypes.c_int64
    lib.lfk_rshift.argtypes = [ctypes.c_int64, ctypes.c_int]
    lib.lfk_quantise_weights.restype = ctypes.c_int
    lib.lfk_quantise.restype = ctypes.c_int64
    lib.lfk_quantise.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_double, ctypes.c_void_p]
    return lib


def test_rshift_is_the_models(clib):
    top = (1 << 62) - 1
    xs = [0, 1, -1, 2, -2, 3, -3, 5, -5, 7, -7, 1023, -1024, 12345678901, -98765432109, top, -top, top - 1]
    for x in xs:
        for k in range(0, 66):
            assert clib.lfk_rshift(x, k) == rshift_int(x, k), (x, k)
    for x in (0, 1, -1, 1000, -12345):   # k < 0: exact left shifts
        for k in range(-8, 0):
            assert clib.lfk_rshift(x, k) == rshift_int(x, k)


def test_weight_quantisation_is_the_models(clib):
    rng = np.random.default_rng(4)
    be = FixedBackend()
    for w in (rng.uniform(0, 1, 500), rng.uniform(0, 5.3, 500), np.r_[rng.uniform(0, 1, 99), 1.0],
              np.r_[rng.uniform(0, 1, 99), 2.0], np.zeros(10), np.array([0.5, 0.25 + 2 ** -40, 1e-300])):
        w = np.ascontiguousarray(w, dtype=np.float64)
        out = np.zeros(w.size, np.uint32)
        e = clib.lfk_quantise_weights(w.ctypes.data_as(ctypes.c_void_p), ctypes.c_int64(w.size),
                                      out.ctypes.data_as(ctypes.c_void_p))
        w_q, e_ref = be._weights(w)
        assert e == e_ref and np.array_equal(out.astype(np.int64), w_q)
    bad = np.array([0.5, -0.1])
    assert clib.lfk_quantise_weights(bad.ctypes.data_as(ctypes.c_void_p), ctypes.c_int64(2),
                                     np.zeros(2, np.uint32).ctypes.data_as(ctypes.c_void_p)) == -1


def test_input_quantisation_is_the_models(clib):
    rng = np.random.default_rng(5)
    lo, hi = 0.1, 0.9
    top = 2 ** DEFAULTS["input_bits"] - 1
    lsb = (hi - lo) / top
    # random samples and the half-LSB decision points (rounded to float32: what the port's buffers hold)
    x = np.r_[rng.uniform(lo, hi, 4000), lo + (np.arange(top) + 0.5) * lsb, [lo, hi]].astype(np.float32)
    x = x[(x >= lo) & (x <= hi)]
    q = np.zeros(x.size, np.int32)
    bad = clib.lfk_quantise(x.ctypes.data, x.size, lo, hi, q.ctypes.data)
    assert bad == 0 and np.array_equal(q, quantise_input(x, lo, hi, DEFAULTS["input_bits"]))
    y = np.array([lo - lsb, 0.5, np.nan], np.float32)
    assert clib.lfk_quantise(y.ctypes.data, 3, lo, hi, np.zeros(3, np.int32).ctypes.data) == 2
