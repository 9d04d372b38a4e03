"""The data-set registry (lfkernels.data): the lookup rule, fetching through pooch from a local HTTP server
(these machines cannot reach the publishers' sites) with every known hash checked, and ``lfkernels data``."""

from __future__ import annotations

import functools
import hashlib
import http.server
import io
import shutil
import tarfile
import threading
import zipfile
from dataclasses import replace
from pathlib import Path

import pytest
from _util import requires_dataset

from lfkernels import data
from lfkernels.cli import main
from lfkernels.data import registry
from lfkernels.eval import DATA_ENV


@pytest.fixture
def serve():
    """``serve(folder) -> base URL`` of an HTTP server on 127.0.0.1 serving ``folder`` (stopped after the test)."""
    servers = []

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    def start(folder: Path) -> str:
        httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(folder)))
        threading.Thread(target=httpd.serve_forever, daemon=True).start()
        servers.append(httpd)
        return f"http://127.0.0.1:{httpd.server_address[1]}"

    yield start
    for httpd in servers:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty ``$LFKERNELS_DATA``: no set is present, fetched sets go there."""
    folder = tmp_path / "cache"
    folder.mkdir()
    monkeypatch.setenv(DATA_ENV, str(folder))
    return folder


@pytest.fixture
def fake_set(monkeypatch):
    """``fake_set(**fields)``: register a Dataset named ``fake`` for one test."""
    def add(**fields):
        ds = registry.Dataset(name="fake", folder="rgbd/fake", kind="rgbd", title="t", homepage="https://example.org",
                              licence="CC0", citation="", loader="none", **fields)
        monkeypatch.setitem(registry.DATASETS, "fake", ds)
        return ds
    return add


def _tgz(path: Path, members: dict) -> bytes:
    with tarfile.open(path, "w:gz") as t:
        for name, payload in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(payload)
            t.addfile(info, io.BytesIO(payload))
    return path.read_bytes()


# ------------------------------------------------------------------------------------------ the registry
def test_registry_entries_are_complete_and_honest():
    folders = [ds.folder for ds in data.DATASETS.values()]
    assert len(set(folders)) == len(folders)
    for ds in data.DATASETS.values():
        assert ds.kind in ("lightfield", "rgbd", "tof") and ds.folder.split("/")[0] in ("lf", "rgbd", "tof")
        assert ds.licence and ds.hash_source and ds.loader.startswith("lfkernels.")
        if ds.archive_hash is not None:   # a stated hash needs a URL it is the hash of, and says who stated it
            assert ds.url and ds.archive_hash.split(":")[0] in ("md5", "sha256") and "states" in ds.hash_source
        if ds.manifest:
            files = data.manifest(ds)
            assert files and all(len(h) == 64 for h in files.values())
            assert "computed" in ds.hash_source
        if ds.url is None:
            assert ds.note, f"{ds.name}: a set without a URL must say how to get it"
    for name in ("tum_fr3_walking_xyz", "tum_fr3_walking_static", "tum_fr3_walking_halfsphere", "tum_fr3_walking_rpy"):
        assert data.DATASETS[name].url.endswith(f"rgbd_dataset_freiburg3_{name[8:]}.tgz")


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown data set 'nope'.*hci_antinous"):
        data.path("nope")


def test_empty_data_folder_hides_every_set_and_names_the_fetch_command(cache):
    assert data.roots() == [cache]
    assert all(data.find(name) is None for name in data.DATASETS)
    with pytest.raises(FileNotFoundError, match=r"lfkernels data fetch tum_fr3_walking_xyz.*rgbd/tum_fr3_walking_xyz"):
        data.path("tum_fr3_walking_xyz")


@pytest.mark.parametrize("name", ["hci_antinous", "lytro_2067", "icl_livingroom1", "tum_single", "azure_kinect"])
def test_shared_sets_resolve_to_their_folders_and_match_the_manifest(name):
    folder = requires_dataset(name)
    assert folder == data.path(name) and folder.as_posix().endswith(data.DATASETS[name].folder)
    assert data.verify(folder, data.DATASETS[name]) == len(data.manifest(data.DATASETS[name]))


def test_verify_names_missing_and_changed_files(tmp_path):
    src = requires_dataset("tum_single")
    copy = tmp_path / "tum_single"
    shutil.copytree(src, copy)
    (copy / "TUM_depth.png").write_bytes(b"not the file")
    (copy / "TUM_color.png").unlink()
    with pytest.raises(ValueError, match=r"missing 1: TUM_color.png; sha256 differs for 1: TUM_depth.png"):
        data.verify(copy, data.DATASETS["tum_single"])


# ------------------------------------------------------------------------------------------ fetching
def test_fetch_from_a_mirror_of_the_shared_folder_checks_every_registered_hash(cache, serve):
    src = requires_dataset("icl_livingroom1")
    root = src.parents[1]                    # the data folder holding rgbd/icl_livingroom1
    got = data.fetch("icl_livingroom1", mirror=serve(root))
    assert got == cache / "rgbd" / "icl_livingroom1"
    for rel in data.manifest(data.DATASETS["icl_livingroom1"]):
        assert (got / rel).read_bytes() == (src / rel).read_bytes()
    assert data.path("icl_livingroom1") == got
    lines = []
    assert data.fetch("icl_livingroom1", log=lines.append) == got   # present: verified, not downloaded again
    assert "13 files match" in lines[0]


def test_fetch_from_a_mirror_refuses_a_changed_file(cache, serve, tmp_path):
    src = requires_dataset("tum_single")
    mirror = tmp_path / "mirror" / "rgbd" / "tum_single"
    shutil.copytree(src, mirror)
    (mirror / "TUM_depth.png").write_bytes((src / "TUM_depth.png").read_bytes()[:-1])
    with pytest.raises(ValueError, match="SHA256 hash of downloaded file"):
        data.fetch("tum_single", mirror=serve(tmp_path / "mirror"))


def test_fetch_archive_with_a_known_hash_unpacks_and_records_it(cache, serve, tmp_path, fake_set):
    www = tmp_path / "www"
    www.mkdir()
    blob = _tgz(www / "fake.tgz", {"top/rgb.txt": b"# rgb\n", "top/depth/1.png": b"png"})
    digest = hashlib.sha256(blob).hexdigest()
    fake_set(url=serve(www) + "/fake.tgz", archive_hash=f"sha256:{digest}", strip="top",
             hash_source="the publisher states it")
    lines = []
    got = data.fetch("fake", log=lines.append)
    assert got == cache / "rgbd" / "fake"
    assert (got / "rgb.txt").read_bytes() == b"# rgb\n" and (got / "depth" / "1.png").read_bytes() == b"png"
    assert (got / ".archive.sha256").read_text().startswith(digest)
    assert "matching the publisher's sha256" in lines[0]


def test_fetch_archive_with_a_wrong_hash_fails(cache, serve, tmp_path, fake_set):
    www = tmp_path / "www"
    www.mkdir()
    _tgz(www / "fake.tgz", {"top/a.txt": b"a"})
    fake_set(url=serve(www) + "/fake.tgz", archive_hash="sha256:" + "0" * 64, strip="top")
    with pytest.raises(ValueError, match="SHA256 hash of downloaded file"):
        data.fetch("fake")
    assert not (cache / "rgbd" / "fake").exists()


def test_fetch_archive_without_a_hash_says_so_and_records_the_sha256(cache, serve, tmp_path, fake_set):
    www = tmp_path / "www"
    www.mkdir()
    with zipfile.ZipFile(www / "fake.zip", "w") as z:
        z.writestr("a.txt", "a")
    fake_set(url=serve(www) + "/fake.zip")
    lines = []
    got = data.fetch("fake", log=lines.append)
    assert (got / "a.txt").read_text() == "a"
    assert "no published hash" in lines[0]
    assert "unverified" in (got / ".archive.sha256").read_text()
    assert hashlib.sha256((www / "fake.zip").read_bytes()).hexdigest() in (got / ".archive.sha256").read_text()


def test_fetch_archive_refuses_members_outside_the_folder(cache, serve, tmp_path, fake_set):
    www = tmp_path / "www"
    www.mkdir()
    _tgz(www / "evil.tgz", {"../evil.txt": b"x"})
    fake_set(url=serve(www) + "/evil.tgz")
    with pytest.raises(ValueError, match="outside the folder"):
        data.fetch("fake")
    assert not (cache / "evil.txt").exists() and not (cache / ".downloads" / "evil.txt").exists()


def test_fetch_without_a_public_link_verifies_a_copy_placed_by_hand(cache, tmp_path):
    with pytest.raises(FileNotFoundError, match="no public direct download.*lightfield-analysis"):
        data.fetch("hci_antinous")
    src = requires_dataset("tum_single")
    placed = cache / "lf" / "hci_antinous"
    placed.mkdir(parents=True)
    shutil.copy(src / "TUM_color.png", placed / "input_Cam000.png")   # present but not the benchmark's files
    with pytest.raises(ValueError, match="does not match its registry manifest"):
        data.fetch("hci_antinous", force=True)


def test_fetch_argument_errors(cache):
    with pytest.raises(ValueError, match="url, mirror: give one source"):
        data.fetch("tum_single", url="http://127.0.0.1:1/x.zip", mirror="http://127.0.0.1:1")
    with pytest.raises(ValueError, match="mirror: data set 'tum_fr1_xyz' has no manifest"):
        data.fetch("tum_fr1_xyz", mirror="http://127.0.0.1:1")


# ------------------------------------------------------------------------------------------ command line
def test_cli_data_list_and_path(cache, capsys):
    assert main(["data", "list", "-v"]) == 0
    out = capsys.readouterr().out
    assert "tum_fr3_walking_xyz" in out and "CC BY 4.0" in out and f"cache: {cache}" in out
    assert main(["data", "path", "tum_single"]) == 2
    assert "lfkernels data fetch tum_single" in capsys.readouterr().err


def test_cli_data_fetch_from_a_mirror(cache, serve, capsys):
    src = requires_dataset("tum_single")
    assert main(["data", "fetch", "tum_single", "--from", serve(src.parents[1])]) == 0
    out = capsys.readouterr().out
    assert "2 files" in out and out.strip().endswith(str(cache / "rgbd" / "tum_single"))
    assert main(["data", "path", "tum_single"]) == 0
    assert capsys.readouterr().out.strip() == str(cache / "rgbd" / "tum_single")


def test_fetch_with_url_checks_the_real_manifest(cache, serve, tmp_path):
    """An archive in the Open3D sample's layout (files at the top), made from the shared copy and fetched with
    ``url=``: no publisher hash applies to a copy elsewhere, but every file must match the registry's sha256."""
    src = requires_dataset("tum_single")
    www = tmp_path / "www"
    www.mkdir()
    with zipfile.ZipFile(www / "SampleTUMRGBDImage.zip", "w") as z:
        for f in ("TUM_color.png", "TUM_depth.png"):
            z.write(src / f, f)
    lines = []
    got = data.fetch("tum_single", url=serve(www) + "/SampleTUMRGBDImage.zip", log=lines.append)
    assert got == cache / "rgbd" / "tum_single" and data.path("tum_single") == got
    assert any("2 files match the registry's sha256" in ln for ln in lines)


def test_fetched_tum_sequence_is_read_by_its_loader(cache, serve, tmp_path, monkeypatch):
    """Registry -> fetch -> loader: a (tiny, synthetic) archive of the TUM layout under the official top folder."""
    import cv2
    import numpy as np

    from lfkernels.tof.io import load_tum_rgbd

    stem = "rgbd_dataset_freiburg3_walking_xyz"
    seq = tmp_path / "src" / stem
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    for k in range(3):
        cv2.imwrite(str(seq / "rgb" / f"{k}.png"), np.full((4, 5, 3), 40 * k, np.uint8))
        cv2.imwrite(str(seq / "depth" / f"{k}.png"), np.full((4, 5), 5000 + k, np.uint16))
    (seq / "rgb.txt").write_text("".join(f"{k / 30:.6f} rgb/{k}.png\n" for k in range(3)))
    (seq / "depth.txt").write_text("".join(f"{k / 30 + 0.005:.6f} depth/{k}.png\n" for k in range(3)))
    www = tmp_path / "www"
    www.mkdir()
    with tarfile.open(www / f"{stem}.tgz", "w:gz") as t:
        t.add(seq, arcname=stem)
    monkeypatch.setitem(registry.DATASETS, "tum_fr3_walking_xyz",
                        replace(data.DATASETS["tum_fr3_walking_xyz"], url=serve(www) + f"/{stem}.tgz"))
    folder = data.fetch("tum_fr3_walking_xyz")
    frames = load_tum_rgbd(folder)
    assert len(frames) == 3 and frames.frame(2)[1][0, 0] == 5002 / 5000


def test_fetch_does_not_overwrite_an_incomplete_folder_without_force(cache, serve, tmp_path, fake_set):
    www = tmp_path / "www"
    www.mkdir()
    _tgz(www / "fake.tgz", {"a.txt": b"a"})
    fake_set(url=serve(www) + "/fake.tgz")
    mine = cache / "rgbd" / "fake" / "mine.txt"
    mine.parent.mkdir(parents=True)
    mine.write_text("a user's file")
    with pytest.raises(ValueError, match="force: .* exists but does not hold all"):
        data.fetch("fake", url=serve(www) + "/fake.tgz")
    assert mine.read_text() == "a user's file"
    assert (data.fetch("fake", url=serve(www) + "/fake.tgz", force=True) / "a.txt").read_text() == "a"
