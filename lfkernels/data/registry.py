"""The registry of public data sets: where each one comes from, its licence, and what its files hash to.

Every entry says how its hashes were obtained (``hash_source``): nothing here is a hash that was not computed
from a real file or copied from the publisher's own code. Two kinds of hash:

* ``manifest``: the sha256 of every file of the set as laid out in the data folder, a ``sha256sum`` listing in
  ``manifests/NAME.sha256`` (package data). Computed on 2026-12-19 from the copies in ``../shared/data``, which
  its README says came from the sources named here. That those bytes equal the official archive's files could
  not be checked (the archives cannot be downloaded from here); if they do not, ``fetch`` of the archive
  stops with a manifest mismatch naming the files.
* ``archive_hash``: the hash of the official archive in pooch's ``"ALG:HEX"`` form, when its publisher states
  one (Open3D's data classes state an MD5 for each of their zips), else None: these machines cannot reach
  the sites, so no archive was downloaded and none was hashed here. A set with neither is fetched unverified
  and its archive's sha256 is recorded beside it (:mod:`.fetch`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

__all__ = ["Dataset", "DATASETS", "TUM_SEQUENCES", "dataset"]

#: Where a hash listed in a manifest came from (the same text for every shared set).
_FROM_SHARED = ("sha256 of each file computed on 2026-12-19 from the copy in ../shared/data (not checked against "
                "the official download, which cannot be reached from the development machines)")


@dataclass(frozen=True)
class Dataset:
    """One public data set.

    Attributes
    ----------
    name : str
        The registry key (``lfkernels data fetch NAME``).
    folder : str
        Where the set lives inside a data folder (``lf/...``, ``rgbd/...``, ``tof/...``), the layout of
        ``../shared/data``; the same relative path in the cache.
    kind : str
        ``"lightfield"``, ``"rgbd"`` or ``"tof"``.
    title, homepage, licence, citation : str
        What it is, its official page, its licence and whom to cite.
    loader : str
        The function that reads the folder.
    url : str or None
        The official download (an archive, or a single file); None where there is no direct public link
        (a form, a page to pick scenes from): the files are then placed in the cache by hand and
        ``fetch`` verifies them.
    archive_hash : str or None
        ``"md5:HEX"`` / ``"sha256:HEX"`` of ``url`` as its publisher states it, or None when unknown.
    strip : str
        The top folder inside the archive whose contents are the set ("" when the archive has none).
    manifest : bool
        Whether ``manifests/NAME.sha256`` lists the sha256 of every file (see the module docstring).
    hash_source : str
        How the hashes above were obtained, or why there are none.
    note : str
        Anything a user must know (what the local copy holds, what the archive adds).
    """

    name: str
    folder: str
    kind: str
    title: str
    homepage: str
    licence: str
    citation: str
    loader: str
    url: Optional[str] = None
    archive_hash: Optional[str] = None
    strip: str = ""
    manifest: bool = False
    hash_source: str = "none: the archive could not be downloaded from here and its publisher states no hash"
    note: str = ""


_OPEN3D = "https://github.com/isl-org/open3d_downloads/releases/download/"
_HCI = "https://lightfield-analysis.uni-konstanz.de/"
_TUM = "https://cvg.cit.tum.de/data/datasets/rgbd-dataset"
_ICL = "https://www.doc.ic.ac.uk/~ahanda/VaFRIC/iclnuim.html"

_TUM_LICENCE = "CC BY 4.0"
_TUM_CITE = ("Sturm, Engelhard, Endres, Burgard, Cremers: "
             "A Benchmark for the Evaluation of RGB-D SLAM Systems, IROS 2012")
_ICL_CITE = ("Handa, Whelan, McDonald, Davison: "
             "A Benchmark for RGB-D Visual Odometry, 3D Reconstruction and SLAM, ICRA 2014")

#: TUM RGB-D sequences: name -> (freiburg number, sequence name). The fr3 walking_* ones are the dynamic scenes
#: (two people walking through the view): the ones a robust estimator must survive.
TUM_SEQUENCES: Dict[str, Tuple[int, str]] = {
    "tum_fr1_xyz": (1, "xyz"),
    "tum_fr1_desk": (1, "desk"),
    "tum_fr1_room": (1, "room"),
    "tum_fr2_xyz": (2, "xyz"),
    "tum_fr3_long_office_household": (3, "long_office_household"),
    "tum_fr3_sitting_static": (3, "sitting_static"),
    "tum_fr3_sitting_xyz": (3, "sitting_xyz"),
    "tum_fr3_walking_static": (3, "walking_static"),
    "tum_fr3_walking_xyz": (3, "walking_xyz"),
    "tum_fr3_walking_halfsphere": (3, "walking_halfsphere"),
    "tum_fr3_walking_rpy": (3, "walking_rpy"),
}


def _tum(name: str, fr: int, seq: str) -> Dataset:
    stem = f"rgbd_dataset_freiburg{fr}_{seq}"
    return Dataset(
        name=name, folder=f"rgbd/{name}", kind="rgbd",
        title=f"TUM RGB-D freiburg{fr}/{seq} (Kinect, 30 Hz, motion-capture ground truth)",
        homepage=_TUM, licence=_TUM_LICENCE, citation=_TUM_CITE, loader="lfkernels.tof.io.load_tum_rgbd",
        url=f"https://cvg.cit.tum.de/rgbd/dataset/freiburg{fr}/{stem}.tgz", strip=stem,
        note="rgb/, depth/ (uint16, 5000 per metre), rgb.txt, depth.txt, groundtruth.txt (TUM trajectory format); "
             "URL after the benchmark's download page (not reachable from the development machines)")


def _icl(k: int) -> Dataset:
    return Dataset(
        name=f"icl_living_room_kt{k}", folder=f"rgbd/icl_living_room_kt{k}", kind="rgbd",
        title=f"ICL-NUIM living room, trajectory kt{k}, TUM-compatible PNGs (synthetic, with noise)",
        homepage=_ICL, licence="CC BY 3.0", citation=_ICL_CITE, loader="lfkernels.tof.io.load_icl_nuim",
        url=f"http://www.doc.ic.ac.uk/~ahanda/living_room_traj{k}_frei_png.tar.gz",
        note=f"rgb/, depth/ (5000 per metre), associations.txt; the ground truth livingRoom{k}.gt.freiburg is a "
             "separate download on the homepage: place it in the folder")


_SETS = [
    Dataset(
        name="hci_antinous", folder="lf/hci_antinous", kind="lightfield",
        title="HCI 4D Light Field Benchmark, scene 'antinous' (rendered, 9x9 views of 512x512 RGB, disparity)",
        homepage=_HCI, licence="CC BY-NC-SA 4.0",
        citation="Honauer, Johannsen, Kondermann, Goldluecke: A Dataset and Evaluation Methodology for Depth "
                 "Estimation on 4D Light Fields, ACCV 2016",
        loader="lfkernels.io.load_lightfield", manifest=True, hash_source=_FROM_SHARED,
        note="no direct public link: the benchmark hands out its download after a request form on the homepage; "
             "unpack the scene into the cache folder and run fetch, which then verifies every file"),
    Dataset(
        name="lytro_2067", folder="lf/lytro_2067", kind="lightfield",
        title="A real Lytro capture decoded to 9x9 sub-aperture views of 383x552 RGB (2067_RR_CC.png)",
        homepage="", licence="unknown (../shared/data/README.md names none)",
        citation="", loader="lfkernels.io.load_lightfield", manifest=True, hash_source=_FROM_SHARED,
        note="the shared copy's origin is not recorded: no official URL is known, so fetch can only verify a "
             "copy placed in the cache"),
    Dataset(
        name="stanford_lytro", folder="lf/stanford_lytro", kind="lightfield",
        title="Stanford Lytro Light Field Archive (Lytro Illum captures as ESLF PNGs, 14x14 lenslets)",
        homepage="http://lightfields.stanford.edu/LF2016.html", licence="per collection (see the archive's page)",
        citation="Raj, Lowney, Shah, Wetzstein: Stanford Lytro Light Field Archive",
        loader="lfkernels.io.read_eslf",
        note="pick scenes on the page and save their *_eslf.png files into the cache folder; no hash is known"),
    Dataset(
        name="icl_livingroom1", folder="rgbd/icl_livingroom1", kind="rgbd",
        title="5 frames of ICL-NUIM living room 1 with noise (Redwood / Open3D sample), trajectory.log ground truth",
        homepage=_ICL, licence="CC BY 3.0", citation=_ICL_CITE, loader="lfkernels.tof.io.load_rgbd_folder",
        url=_OPEN3D + "20220301-data/SampleRedwoodRGBDImages.zip", archive_hash="md5:43971c5f690c9cfc52dda8c96a0140ee",
        manifest=True,
        hash_source=_FROM_SHARED + "; the archive's MD5 is the one Open3D's SampleRedwoodRGBDImages class states",
        note="the archive also holds camera_primesense.json and example_tsdf_pcd.ply, which the shared copy omits"),
    Dataset(
        name="tum_single", folder="rgbd/tum_single", kind="rgbd",
        title="One real Kinect frame of TUM RGB-D (TUM_color.png, TUM_depth.png, 5000 per metre; Open3D sample)",
        homepage=_TUM, licence=_TUM_LICENCE, citation=_TUM_CITE, loader="lfkernels.tof.io.read_depth",
        url=_OPEN3D + "20220201-data/SampleTUMRGBDImage.zip", archive_hash="md5:91758d42b142dbad7b0d90e857ad47a8",
        manifest=True, hash_source=_FROM_SHARED + "; the archive's MD5 is the one Open3D's SampleTUMRGBDImage "
                                                  "class states"),
    Dataset(
        name="azure_kinect", folder="tof/azure_kinect", kind="tof",
        title="One real Azure Kinect ToF capture, NFOV unbinned 640x576 (capture0.npz: depth_mm, ir)",
        homepage="https://github.com/etiennedub/pyk4a", licence="MIT (pyk4a test assets)", citation="",
        loader="lfkernels.tof.io.load_azure_kinect_npz", manifest=True, hash_source=_FROM_SHARED,
        note="an .npz made from pyk4a's test assets: there is no official download of this file"),
    *(_tum(name, fr, seq) for name, (fr, seq) in TUM_SEQUENCES.items()),
    *(_icl(k) for k in range(4)),
]

#: Name -> :class:`Dataset`, in the order ``lfkernels data list`` prints them.
DATASETS: Dict[str, Dataset] = {d.name: d for d in _SETS}


def dataset(name: str) -> Dataset:
    """The registry entry ``name``; a ValueError lists the known names."""
    if name not in DATASETS:
        raise ValueError(f"name: unknown data set {name!r}; known: {', '.join(DATASETS)}")
    return DATASETS[name]
