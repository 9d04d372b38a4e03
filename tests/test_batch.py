"""``lfkernels batch`` (lfkernels/batch/): the outputs against direct calls of the estimators, chunking, resuming,
retries and failures, and a 2-worker LocalCluster with a worker killed mid-run (bit for bit against one process)."""

import os
import signal

import cv2
import numpy as np
import pytest

from lfkernels import estimate_motion, synth
from lfkernels.batch import BatchOptions, compose_poses, find_sequences, run_batch
from lfkernels.batch.outputs import TMP_MARK
from lfkernels.cli import main
from lfkernels.geometry import so3_exp
from lfkernels.io.video import write_lightfield_video
from lfkernels.tof import io as tof_io
from lfkernels.tof import synth as tof_synth
from lfkernels.tof.camera import intrinsics_matrix
from lfkernels.tof.trajectory import track

SHAPE = (7, 7, 32, 32)
#: The synthetic RGB-D sequence: image size and pinhole (fx = fy, centred principal point).
RGBD_SHAPE, RGBD_F = (48, 64), 60.0
RGBD_K = (RGBD_F, RGBD_F, (RGBD_SHAPE[1] - 1) / 2, (RGBD_SHAPE[0] - 1) / 2)
OPTIONS = BatchOptions(backend="numpy", chunk=2, K=RGBD_K)
NAMES = ["lf_a", "lf_b", "lf_c", "rgbd_a"]
#: The world frame of the RGB-D ground truth: the trajectory starts at its first pose, not at the identity.
RGBD_WORLD = np.array([[0.0, -1.0, 0.0, 1.5], [1.0, 0.0, 0.0, -0.5], [0.0, 0.0, 1.0, 2.0], [0.0, 0.0, 0.0, 1.0]])


def _write_rgbd(folder, n):
    """An ICL-style folder (color/, depth/ in millimetres) of a camera sliding along x and turning about y."""
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    K = intrinsics_matrix(*RGBD_K)
    scene = tof_synth.room_scene(np.random.default_rng(3), RGBD_F)
    truth = []
    for k in range(n):
        R, q = so3_exp([0.0, 0.004 * k, 0.0]), np.array([0.01 * k, 0.0, 0.0])
        I, Z, _ = tof_synth.render_rgbd(scene, K, RGBD_SHAPE, (R, q))
        cv2.imwrite(str(folder / "color" / f"{k:05d}.png"), np.round(255 * I).astype(np.uint8))
        cv2.imwrite(str(folder / "depth" / f"{k:05d}.png"), np.round(1000 * np.nan_to_num(Z)).astype(np.uint16))
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = R, q
        truth.append(RGBD_WORLD @ P)
    tof_io.write_trajectory_log(folder / "trajectory.log", truth)   # ground truth in another world frame


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch_in")
    case = synth.render_sequence("two-planes", 6, shape=SHAPE, supersample=1)
    f = case.frames
    write_lightfield_video(root / "lf_a", f, intrinsics=case.intrinsics, timestamps=0.04 * np.arange(6) + 10.0)
    write_lightfield_video(root / "lf_b", f[::-1], intrinsics=case.intrinsics)
    # no intrinsics.txt (the rectified default), and a blank frame: pairs 1 -> 2 and 2 -> 3 are refused
    write_lightfield_video(root / "lf_c", [f[0], f[1], np.zeros_like(f[2]), f[3]])
    _write_rgbd(root / "rgbd_a", 4)
    return root


@pytest.fixture(scope="module")
def reference(inputs, tmp_path_factory):
    """The in-process run of every input: the single-process result the others must equal."""
    out = tmp_path_factory.mktemp("batch_ref")
    report = run_batch(find_sequences([inputs]), out, OPTIONS)
    assert report.finished == NAMES and not report.failed and report.pairs_computed == 5 + 5 + 3 + 3
    return out


def _load(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def assert_same_outputs(a, b, names):
    for n in names:
        pa, pb = _load(a / n / "pairs.npz"), _load(b / n / "pairs.npz")
        assert pa.keys() == pb.keys()
        for k in pa:
            same = np.array_equal(pa[k], pb[k], equal_nan=pa[k].dtype.kind == "f")
            assert same, f"{n}: pairs.npz[{k!r}] differs"
        assert (a / n / "trajectory.txt").read_bytes() == (b / n / "trajectory.txt").read_bytes()


def _temporaries(root):
    return [p for p in root.rglob("*") if TMP_MARK in p.name]


def test_lightfield_pairs_equal_direct_calls(inputs, reference):
    seqs = {s.name: s for s in find_sequences([inputs])}
    assert [seqs[n].kind for n in NAMES] == ["lightfield"] * 3 + ["rgbd"]
    case_frames = [np.load(inputs / "lf_a" / f"frame_{k:04d}.npy") for k in range(6)]
    p = _load(reference / "lf_a" / "pairs.npz")
    H = find_sequences([inputs / "lf_a"])[0]
    from lfkernels.io.video import open_lightfield_video

    intr = open_lightfield_video(H.path).intrinsics
    for k in range(5):
        est = estimate_motion(case_frames[k], case_frames[k + 1], intr, backend="numpy", robust=True)
        assert np.array_equal(p["twist"][k], est.twist) and p["ok"][k] == est.ok
    assert p["ok"].all() and p["mask"].shape == (5, 32, 32) and np.isfinite(p["power_db"]).all()
    assert list(p["quality_names"]) == ["explained", "misfit", "misfit_ratio"]
    assert np.array_equal(p["poses"], compose_poses(p["twist"], p["ok"], np.eye(4)))
    ts, poses = tof_io.read_tum_trajectory(reference / "lf_a" / "trajectory.txt")
    assert np.allclose(ts, 0.04 * np.arange(6) + 10.0, atol=1e-9)
    assert all(np.allclose(P, Q, atol=1e-8) for P, Q in zip(poses, p["poses"]))


def test_refused_pairs_are_flagged_and_contribute_the_identity(reference):
    p = _load(reference / "lf_c" / "pairs.npz")
    assert p["ok"].tolist() == [True, False, False]
    assert all(p["reason"][1:]) and not p["reason"][0]
    assert np.isnan(p["twist"][1:]).all() and np.isnan(p["power_db"][1:]).all() and not p["mask"][1:].any()
    assert np.array_equal(p["poses"][1], p["poses"][2]) and np.array_equal(p["poses"][2], p["poses"][3])
    assert len(tof_io.read_tum_trajectory(reference / "lf_c" / "trajectory.txt")[1]) == 4   # one pose per frame


def test_rgbd_poses_equal_track(inputs, reference):
    seq = tof_io.load_rgbd_folder(inputs / "rgbd_a", K=intrinsics_matrix(*RGBD_K))
    run = track(seq, init=None, backend="numpy", robust=True)
    p = _load(reference / "rgbd_a" / "pairs.npz")
    assert p["ok"].tolist() == [s.ok for s in run.steps] and p["ok"].all()
    assert np.array_equal(p["poses"], np.array(run.poses)) and np.array_equal(p["poses"][0], RGBD_WORLD)
    assert p["mask"].shape == (3,) + RGBD_SHAPE and list(p["timestamps"]) == [0.0, 1.0, 2.0, 3.0]


def test_chunk_size_does_not_change_the_outputs(inputs, reference, tmp_path):
    run_batch(find_sequences([inputs / "lf_b"]), tmp_path, BatchOptions(backend="numpy", chunk=3, K=RGBD_K))
    assert_same_outputs(reference, tmp_path, ["lf_b"])
    assert not (tmp_path / "lf_b" / "chunks").exists()


def test_interrupted_run_resumes(inputs, reference, tmp_path):
    seqs = find_sequences([inputs / "lf_a"])

    def stop_after_first(spec, start, stop):
        raise KeyboardInterrupt     # the client dies after its first chunk is written

    with pytest.raises(KeyboardInterrupt):
        run_batch(seqs, tmp_path, OPTIONS, on_chunk=stop_after_first)
    assert [p.name for p in (tmp_path / "lf_a" / "chunks").iterdir()] == ["pairs_000000-000002.npz"]
    assert not (tmp_path / "lf_a" / "trajectory.txt").exists()
    stale = tmp_path / "lf_a" / f".pairs.npz{TMP_MARK}123-deadbeef"
    stale.write_bytes(b"half written")
    report = run_batch(seqs, tmp_path, OPTIONS)
    assert report.finished == ["lf_a"] and report.pairs_computed == 3 and not stale.exists()
    assert_same_outputs(reference, tmp_path, ["lf_a"])
    again = run_batch(seqs, tmp_path, OPTIONS)
    assert again.skipped == ["lf_a"] and again.pairs_computed == 0
    with pytest.raises(ValueError, match="--out: .* holds results of other options"):
        run_batch(seqs, tmp_path, BatchOptions(backend="numpy", robust=False))


def test_failed_task_is_retried_then_reported(inputs, reference, tmp_path, monkeypatch):
    import lfkernels.batch.run as batch_run

    calls = []
    real = batch_run.run_chunk

    def flaky(spec, start, stop, options):
        calls.append((spec.name, start))
        if calls.count((spec.name, start)) == 1 or spec.name == "lf_b":
            raise RuntimeError(f"flaky {spec.name} {start}")
        return real(spec, start, stop, options)

    monkeypatch.setattr(batch_run, "run_chunk", flaky)
    report = run_batch(find_sequences([inputs / "lf_a", inputs / "lf_b"]), tmp_path, BatchOptions(
        backend="numpy", chunk=2, retries=1, K=RGBD_K))
    assert report.finished == ["lf_a"] and list(report.failed) == ["lf_b"]
    assert report.failed["lf_b"] == "pairs 0-1: RuntimeError: flaky lf_b 0"
    assert calls.count(("lf_b", 0)) == 2 and ("lf_b", 2) not in calls      # one retry; the sequence stops there
    assert_same_outputs(reference, tmp_path, ["lf_a"])
    assert not (tmp_path / "lf_b" / "trajectory.txt").exists()


def test_find_sequences_errors(inputs, tmp_path):
    with pytest.raises(FileNotFoundError, match="SEQUENCE: not a folder"):
        find_sequences([tmp_path / "absent"])
    with pytest.raises(ValueError, match="neither a sequence"):
        find_sequences([tmp_path])
    with pytest.raises(ValueError, match="two sequences are named 'lf_a'"):
        find_sequences([inputs / "lf_a", inputs / "lf_a"])
    with pytest.raises(ValueError, match="chunk: expected"):
        BatchOptions(chunk=0)


def _flaky_lf_b(spec, start, stop, options):
    """A task as the workers run it, whose first try fails for the sequence lf_b (a marker file beside it
    remembers the try): the scheduler's retry must then compute it."""
    from lfkernels.batch.pairs import run_chunk

    if spec.name == "lf_b":
        marker = spec.path.parent / f".flaky-{spec.name}-{start}"
        if not marker.exists():
            marker.touch()
            raise RuntimeError(f"first try of lf_b {start} fails")
    return run_chunk(spec, start, stop, options)


@pytest.mark.slow
def test_local_cluster_with_a_killed_worker_equals_one_process(inputs, reference, tmp_path, monkeypatch):
    pytest.importorskip("distributed", reason="the batch extra (dask[distributed]) is not installed")
    import cloudpickle

    import lfkernels.batch.run as batch_run
    from lfkernels.batch import local_cluster

    src = tmp_path / "in"
    bad = src / "lf_bad"
    write_lightfield_video(bad, [np.load(inputs / "lf_a" / "frame_0000.npy")] * 3)
    (bad / "frame_0002.npy").write_bytes(b"not an array")       # every try of its second chunk fails
    flaky = src / "lf_b"                                          # its tasks fail once, then succeed
    write_lightfield_video(flaky, [np.load(p) for p in sorted((inputs / "lf_b").glob("frame_*.npy"))])
    (flaky / "intrinsics.txt").write_bytes((inputs / "lf_b" / "intrinsics.txt").read_bytes())
    cloudpickle.register_pickle_by_value(__import__(__name__))
    monkeypatch.setattr(batch_run, "run_chunk", _flaky_lf_b)
    out = tmp_path / "out"
    cluster, client = local_cluster(2)
    killed = []

    def kill_a_busy_worker(spec, start, stop):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        opts = BatchOptions(backend="numpy", chunk=1, K=RGBD_K, retries=1)
        seqs = find_sequences([inputs / "lf_a", inputs / "lf_c", inputs / "rgbd_a", src])
        report = run_batch(seqs, out, opts, client=client, on_chunk=kill_a_busy_worker)
        monkeypatch.undo()
        # an existing cluster, through the command line
        assert main(["batch", str(inputs / "lf_b"), "--out", str(tmp_path / "cli"), "--scheduler",
                     cluster.scheduler_address, "--backend", "numpy", "--intrinsics", ",".join(map(str, RGBD_K)),
                     "--quiet"]) == 0
    finally:
        client.close()
        cluster.close()
        cloudpickle.unregister_pickle_by_value(__import__(__name__))
    assert killed, "no worker was busy when the first chunk came in"
    assert sorted(report.finished) == NAMES and list(report.failed) == ["lf_bad"]
    assert "pairs 1-1" in report.failed["lf_bad"] and "frame_0002.npy" in report.failed["lf_bad"]
    assert sorted(p.name for p in src.glob(".flaky-*")) == [f".flaky-lf_b-{k}" for k in range(5)]   # retried
    assert_same_outputs(reference, out, NAMES)
    assert_same_outputs(reference, tmp_path / "cli", ["lf_b"])
    assert not _temporaries(out)


def test_cli_in_process(inputs, reference, tmp_path, capsys):
    K = ",".join(map(str, RGBD_K))
    args = ["batch", str(inputs / "lf_a"), "--out", str(tmp_path), "--workers", "0", "--backend", "numpy",
            "--chunk", "2", "--intrinsics", K, "--quiet"]
    assert main(args) == 0
    assert "lf_a" in capsys.readouterr().out
    assert_same_outputs(reference, tmp_path, ["lf_a"])
    assert main(args) == 0 and "skipped (finished before)" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers: give either --workers"),
    (["--backend", "nonsense"], "--backend: unknown backend 'nonsense'"),
    (["--intrinsics", "1,2,3"], "--intrinsics"),
])
def test_cli_usage_errors(inputs, tmp_path, capsys, extra, message):
    assert main(["batch", str(inputs / "lf_a"), "--out", str(tmp_path / "o"), "--quiet", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lfkernels batch: error: ") and message in err
    assert not (tmp_path / "o").exists()      # checked before any work


def test_cli_missing_sequence(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "absent"), "--out", str(tmp_path / "o")]) == 2
    assert "lfkernels batch: error: SEQUENCE: not a folder" in capsys.readouterr().err


def test_cli_without_the_batch_extra_names_the_install(inputs, tmp_path, capsys, monkeypatch):
    """A plain ``pip install .`` has no dask: a cluster run is a usage error naming the extra (before any work),
    and ``--workers 0`` is offered."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    assert main(["batch", str(inputs / "lf_a"), "--out", str(tmp_path / "o"), "--workers", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert 'pip install "lfkernels[batch]"' in err and "--workers 0" in err
    assert not (tmp_path / "o").exists()
