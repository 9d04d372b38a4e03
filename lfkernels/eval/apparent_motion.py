"""The paper's dB table: how much of the apparent change the camera's motion explains.

For a frame pair, with ``L_τ`` the (prefiltered) naive difference and ``R = L_τ − a·ṽ`` the plenoptic
residual after the estimated camera motion ṽ, the power over the used rays (full filter support) is

    P(x) = 10 log10( mean x² )   [dB],        ratio = P(L_τ) − P(R)   [dB]

(:func:`lfkernels.reference.residual.power_db`; higher ratio = more of the change explained by the
camera). The table is computed with plain least squares and with IRLS (Cauchy), on

* built-in scenes comparable to the paper's Jar/Pen/Toothpicks: a textured background and wall, an
  independently moving textured object, a random 6-DOF camera motion scaled to a median image motion
  of a few tenths of a pixel to 1 px (measured on the static pixels of the central view: the
  displacement of each pixel's scene point when re-projected into the second camera);
* the real light fields in ``../shared/data/lf`` as *view-shift pairs*: views ``[:, 0:8]`` vs
  ``[:, 1:9]`` are a real translation of +1 view step along s (``ṽ = (1, 0, 0, 0, 0, 0)`` with the
  baseline as unit), rows ``[0:8]`` vs ``[1:9]`` one along t (``ṽ = (0, 1, 0, 0, 0, 0)``); grey.
  For them the estimated twist is also compared with the truth.

Two facts the reader of the table needs:

* **Plain least squares minimises Σ R² over exactly the rays the power is taken over**, so its ratio
  is never below the robust one on the same rays — the all-ray ratio cannot show IRLS's benefit.
  Plain LS "explains" part of the moving object by a wrong camera motion. The table therefore also
  reports the ratio over the *static* rays only (ground-truth change mask of the built-in scenes,
  ``ratio_static``): the apparent motion of the static world that the estimate removes. There IRLS,
  which keeps the object out of the fit, wins.
* The paper's mean ratio (4.09 dB) is not the difference of its mean powers (−29.684 − (−33.439) =
  3.755 dB). With per-scene ratios ``P(L_τ) − P(R)`` in dB the two are identical (a mean of
  differences is the difference of the means), so the paper's ratio column was not computed from its
  power columns that way. Two summaries are reported: the *mean of ratios* (= difference of the mean dB
  powers) and the *ratio of means* of the linear powers,
  ``10 log10 mean_k 10^(P_k(L_τ)/10) − 10 log10 mean_k 10^(P_k(R)/10)``, which weights the scenes by
  their power.

Twist error on the view-shift pairs (issue targets): the translation in view steps, ``|q_s − 1| ≤ 0.05``
along the shift axis, ``≤ 0.03`` for the two other translation components, and the rotation as
**px-equivalent** ``f_px · |ω|`` (``|ω|`` in radians, ``f_px`` the focal length in pixels of the
intrinsics used) — to first order the image shift, in pixels at the image centre, that the estimated
rotation alone would produce — ``≤ 0.15 px``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import Report, data_dir

NAME = "apparent-motion"
TITLE = "Apparent motion: power of the naive difference L_τ and of the plenoptic residual R (dB)"

#: The paper's means over Jar, Pen and Toothpicks (dB).
PAPER = {"L_tau": -29.684, "R": -33.439, "ratio": 4.09}

#: Issue targets on the view-shift pairs (view steps; px-equivalent rotation).
TARGET_Q_SHIFT = 0.05
TARGET_Q_OTHER = 0.03
TARGET_ROT_PX = 0.15

#: Focal lengths (px) of the real light fields. HCI: 100 mm lens, 35 mm sensor, 512 px
#: (data README). The Lytro capture's is not given: the view width is used, as ``lfkernels detect``
#: does; the px-equivalent rotation is, to first order, independent of that choice (ω scales as 1/f).
HCI_FOCAL_PX = 100.0 / 35.0 * 512.0


# ------------------------------------------------------------------------------ built-in scenes
def image_motion_px(scene, intrinsics, shape, twist: np.ndarray) -> float:
    """Median image displacement (px) of the static pixels of the central view under ``twist``.

    Each pixel-centre ray of view ``[T//2, S//2]`` is traced in frame 0 to its scene point ``X₀``,
    moved into camera 1 (``X₁ = Rᵀ(X₀ − q)``, docs/design.md §2) and projected through the same view's
    centre, ``x = f·X/Z``; the median of ``|x₁ − x₀|`` over the pixels that see a static plane.
    """
    from ..geometry import pose_from_twist
    from ..synth import trace

    T, S, V, U = tuple(shape)[:4]
    rays = intrinsics.rays((T, S, V, U))
    D = intrinsics.D
    f = D / intrinsics.H[2, 2]
    c_s = float(np.broadcast_to(rays.s, (T, S, V, U))[T // 2, S // 2, 0, 0])
    c_t = float(np.broadcast_to(rays.t, (T, S, V, U))[T // 2, S // 2, 0, 0])
    u = np.broadcast_to(rays.u, (T, S, V, U))[T // 2, S // 2].ravel()
    v = np.broadcast_to(rays.v, (T, S, V, U))[T // 2, S // 2].ravel()
    o = np.stack([np.full_like(u, c_s), np.full_like(u, c_t), np.zeros_like(u)], axis=1)
    d = np.stack([u, v, np.full_like(u, D)], axis=1)
    lab, lam, _ = trace(scene, o, d, 0.0)
    moving = np.array([pl.moving for pl in scene.planes] + [True])   # index -1 (no hit) counts as not static
    static = ~moving[lab]
    X0 = o + lam[:, None] * d
    R, q = pose_from_twist(twist)
    X1 = (X0 - q) @ R                      # row-vector form of Rᵀ(X₀ − q)
    rel0, rel1 = X0 - o, X1 - o            # seen from the same view centre of each camera
    p0 = f * rel0[:, :2] / rel0[:, 2:3]
    p1 = f * rel1[:, :2] / rel1[:, 2:3]
    disp = np.linalg.norm(p1 - p0, axis=1)
    return float(np.median(disp[static]))


def _scene_cases(quick: bool) -> List[dict]:
    """The built-in moving-object pairs: seed, camera-motion size (px), object motion."""
    rng = np.random.default_rng(2015)
    n = 2 if quick else 6
    # 64×64 at least: at 48×48 the moving object covers a quarter of the image and captures even IRLS.
    shape = (9, 9, 64, 64) if quick else (9, 9, 96, 96)
    px = [0.4, 0.9] if quick else [0.3, 0.45, 0.6, 0.75, 0.9, 1.0]
    out = []
    for k in range(n):
        direction = rng.normal(size=6)
        ang = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(0.005, 0.008)     # 0.6-1 px at the object's depth (0.8 m, f = 100 px)
        # Quick mode renders without anti-aliasing (a fraction of the time); the occlusion edges get a little harsher.
        out.append({"seed": k, "shape": shape, "px": px[k], "direction": direction / np.linalg.norm(direction),
                    "supersample": 1 if quick else 2,
                    "object_velocity": (speed * np.cos(ang), speed * np.sin(ang), 0.0)})
    return out


def _make_case(spec: dict):
    """Render a moving-object pair with the camera motion scaled to ``spec['px']`` image motion."""
    from .. import synth
    from ..lightfield import Intrinsics

    # The scene's geometry depends on the seed only: take it from a tiny render.
    scene = synth.make_scene("moving-object", np.zeros(6), shape=(3, 3, 8, 8), seed=spec["seed"],
                             object_velocity=spec["object_velocity"], supersample=1).scene
    K = Intrinsics.rectified(synth.DEFAULT_BASELINE, synth.DEFAULT_FOCAL_PX, spec["shape"])
    # Image motion is nearly linear in the twist's size at these motions: rescale twice.
    tw = spec["direction"] * 1e-3
    for _ in range(2):
        tw = tw * spec["px"] / image_motion_px(scene, K, spec["shape"], tw)
    case = synth.make_scene("moving-object", tw, shape=spec["shape"], seed=spec["seed"],
                            object_velocity=spec["object_velocity"], supersample=spec["supersample"])
    return case, image_motion_px(case.scene, case.intrinsics, spec["shape"], tw)


def _powers(chg, static: Optional[np.ndarray]) -> Dict[str, float]:
    """The paper's power table of a detection, plus the ratio over the static rays when known."""
    from ..reference.residual import power_db

    row = {k: float(v) for k, v in chg.power_db.items()}
    if static is not None:
        use = np.broadcast_to(chg.use, chg.residual.shape) & static
        p = power_db(chg.L_tau, chg.residual, use)
        row.update(L_tau_static=float(p["L_tau"]), R_static=float(p["R"]), ratio_static=float(p["ratio"]))
    return row


def _pair_rows(L0, L1, K, be, static=None, refine: bool = False) -> Tuple[Dict[str, dict], Dict[str, np.ndarray],
                                                                         float]:
    """Power rows and twists of the plain and the robust estimate (and, ``refine``, the robust one with one
    re-warping pass: the view shifts are a whole view step, beyond the linear model's range)."""
    from ..pipeline import detect_change

    rows, twists = {}, {}
    t0 = time.perf_counter()
    runs = [("plain", False, 0), ("robust", True, 0)] + ([("robust+refine", True, 1)] if refine else [])
    for label, robust, passes in runs:
        chg = detect_change(L0, L1, K, backend=be, robust=robust, refine=passes)
        rows[label] = _powers(chg, static)
        twists[label] = np.asarray(chg.twist, np.float64)
    return rows, twists, time.perf_counter() - t0


# ------------------------------------------------------------------------------ real light fields
def _real_pairs(quick: bool) -> Tuple[List[dict], str]:
    """View-shift pairs of the real light fields (grey); a note when the data is absent."""
    from ..io import load_lightfield

    root = data_dir()
    if root is None:
        return [], ("Real light fields skipped: no data folder (`$LFKERNELS_DATA` when set, else `../shared/data`; "
                    "set `LFKERNELS_DATA` to a folder holding `lf/hci_antinous` and `lf/lytro_2067`).")
    sets = [("hci_antinous", HCI_FOCAL_PX)] if quick else [("hci_antinous", HCI_FOCAL_PX), ("lytro_2067", None)]
    out, notes = [], []
    for name, focal in sets:
        path = root / "lf" / name
        if not path.is_dir():
            notes.append(f"`{name}` absent, skipped.")
            continue
        L = load_lightfield(path, grayscale=True).L
        if quick:  # a central 128×128 crop: seconds, and the same geometry around the principal point
            V, U = L.shape[2:4]
            L = L[:, :, V // 2 - 64:V // 2 + 64, U // 2 - 64:U // 2 + 64]
        f = float(L.shape[3]) if focal is None else focal
        for axis in ("s", "t"):
            if axis == "s":
                L0, L1 = L[:, 0:8], L[:, 1:9]          # the camera moved +1 view step along s
                truth = np.array([1.0, 0, 0, 0, 0, 0])
            else:
                L0, L1 = L[0:8], L[1:9]                # +1 view step along t
                truth = np.array([0, 1.0, 0, 0, 0, 0])
            out.append({"name": f"{name} shift {axis}", "L0": np.ascontiguousarray(L0),
                        "L1": np.ascontiguousarray(L1), "focal": f, "truth": truth, "axis": axis,
                        "shape": L0.shape[:4], "focal_given": focal is not None})
    return out, " ".join(notes)


def twist_check(est: np.ndarray, truth: np.ndarray, focal_px: float) -> dict:
    """Errors of a view-shift estimate against the +1-view-step truth, and the issue targets met."""
    shift = int(np.argmax(np.abs(truth[:3])))
    dq = est[:3] - truth[:3]
    other = float(np.max(np.abs(np.delete(dq, shift))))
    rot_px = float(focal_px * np.linalg.norm(est[3:]))
    return {"q_shift_err": float(abs(dq[shift])), "q_other_err": other, "rot_px": rot_px,
            "ok": bool(abs(dq[shift]) <= TARGET_Q_SHIFT and other <= TARGET_Q_OTHER and rot_px <= TARGET_ROT_PX)}


def _untouched(case) -> np.ndarray:
    """(T, S, V, U) bool: the rays whose samples see no moving object in either frame, at the same index. The
    first-order residual compares ``L1`` and ``L0`` at the same index, so a ray whose ``L1`` sample sees the object
    is corrupted too (linearisation error at its edge), although the change truth (``case.change``: ``L0``'s rays
    held in the world) does not count it."""
    from ..geometry import pose_from_twist
    from ..synth import render_labels

    moving = [i for i, pl in enumerate(case.scene.planes) if pl.moving]
    shape = case.L0.shape[:4]
    lab0 = render_labels(case.scene, case.intrinsics, shape, (np.eye(3), np.zeros(3)), 0.0)
    lab1 = render_labels(case.scene, case.intrinsics, shape, pose_from_twist(case.twist), 1.0)
    return ~(np.isin(lab0, moving) | np.isin(lab1, moving))


# ------------------------------------------------------------------------------ experiment
def run(out: Path, *, quick: bool = False, backend="auto") -> Report:
    """The dB table on the built-in scenes and the real view-shift pairs; ``apparent_motion.png``."""
    from ..backends import get_backend

    out = Path(out)
    be = get_backend(backend)
    scenes = []
    for spec in _scene_cases(quick):
        case, px = _make_case(spec)
        rows, twists, secs = _pair_rows(case.L0, case.L1, case.intrinsics, be, static=_untouched(case)[..., None])
        err = {k: float(np.linalg.norm(tw - case.twist) / np.linalg.norm(case.twist)) for k, tw in twists.items()}
        scenes.append({"name": f"moving-object seed {spec['seed']}", "shape": list(case.L0.shape[:4]),
                       "camera_px": px, "rows": rows, "twist_err": err, "seconds": secs,
                       "true_twist": case.twist, "twists": twists})
    real, note = _real_pairs(quick)
    reals = []
    for pair in real:
        K = _rectified(pair["focal"], pair["shape"])
        rows, twists, secs = _pair_rows(pair["L0"], pair["L1"], K, be, refine=True)
        checks = {k: twist_check(tw, pair["truth"], pair["focal"]) for k, tw in twists.items()}
        reals.append({"name": pair["name"], "shape": list(pair["shape"]), "focal_px": pair["focal"],
                      "focal_given": pair["focal_given"], "rows": rows, "twists": twists, "truth": pair["truth"],
                      "checks": checks, "seconds": secs})
    means = {"scenes": _means(scenes), "real": _means(reals)}
    fig = out / "apparent_motion.png"
    _plot(fig, scenes, reals)
    md = _markdown(scenes, reals, means, note, quick, be.name)
    return Report(name=NAME, title=TITLE, markdown=md, figures=[fig],
                  data={"backend": be.name, "quick": quick, "paper": PAPER, "scenes": scenes, "real": reals,
                        "means": means, "note": note})


def _rectified(focal: float, shape):
    from ..lightfield import Intrinsics

    # Baseline = 1: translations come out in view steps, the unit of the truth.
    return Intrinsics.rectified(baseline=1.0, focal_px=focal, shape=shape, D=1.0)


def _db_mean(values_db) -> float:
    """``10 log10 mean_k 10^(P_k/10)``: the scene-averaged linear power, in dB."""
    return float(10.0 * np.log10(np.mean(np.power(10.0, np.asarray(values_db) / 10.0))))


def _means(items: List[dict]) -> dict:
    """Per estimator: the mean of each dB column, and the ratio of the mean linear powers.

    The mean of the per-scene ratios equals the difference of the mean dB powers identically
    (a mean of differences), so the second summary is taken in the linear domain:
    ``ratio_of_means = dBmean(P(L_τ)) − dBmean(P(R))`` with ``dBmean(P) = 10 log10 mean 10^(P/10)``.
    """
    out = {}
    if not items:
        return out
    for est in ("plain", "robust"):
        rows = [it["rows"][est] for it in items]
        m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        m["ratio_of_means"] = _db_mean([r["L_tau"] for r in rows]) - _db_mean([r["R"] for r in rows])
        if "ratio_static" in m:
            m["ratio_static_of_means"] = (_db_mean([r["L_tau_static"] for r in rows])
                                          - _db_mean([r["R_static"] for r in rows]))
        out[est] = m
    return out


def _markdown(scenes, reals, means, note, quick, backend) -> str:
    lines = [f"Backend `{backend}`{' (quick mode)' if quick else ''}. Power `P = 10 log10 mean(x²)` over the rays "
             "with full filter support; ratio = P(L_τ) − P(R). *static*: the same over the rays that see no moving "
             "object (ground truth). Plain least squares minimises Σ R² over these very rays, so its all-ray ratio "
             "is an upper bound of the robust one; its static-ray ratio shows the camera motion it got wrong.", ""]
    lines += ["| scene | camera motion [px] | L_τ [dB] | R plain | R robust | ratio plain | ratio robust "
              "| ratio static plain | ratio static robust | twist err plain | twist err robust |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in scenes:
        p, r = s["rows"]["plain"], s["rows"]["robust"]
        lines.append(f"| {s['name']} ({'×'.join(map(str, s['shape']))}) | {s['camera_px']:.2f} | {p['L_tau']:.3f} "
                     f"| {p['R']:.3f} | {r['R']:.3f} | {p['ratio']:.3f} | {r['ratio']:.3f} | {p['ratio_static']:.3f} "
                     f"| {r['ratio_static']:.3f} | {100 * s['twist_err']['plain']:.1f} % "
                     f"| {100 * s['twist_err']['robust']:.1f} % |")
    if scenes:
        p, r = means["scenes"]["plain"], means["scenes"]["robust"]
        lines.append(f"| **mean of ratios** | | {p['L_tau']:.3f} | {p['R']:.3f} | {r['R']:.3f} | **{p['ratio']:.3f}** "
                     f"| **{r['ratio']:.3f}** | **{p['ratio_static']:.3f}** | **{r['ratio_static']:.3f}** | | |")
        lines.append(f"| ratio of means | | | | | {p['ratio_of_means']:.3f} | {r['ratio_of_means']:.3f} "
                     f"| {p['ratio_static_of_means']:.3f} | {r['ratio_static_of_means']:.3f} | | |")
    lines.append(f"| paper (Jar/Pen/Toothpicks) | | {PAPER['L_tau']:.3f} | {PAPER['R']:.3f} | | "
                 f"{PAPER['ratio']:.2f} (its mean ratio; its mean powers differ by {PAPER['L_tau'] - PAPER['R']:.3f}) "
                 "| | | | | |")
    lines += ["", "*mean of ratios* = mean of the per-scene dB ratios, identical to the difference of the mean dB "
              "powers; *ratio of means* = ratio of the scene-averaged linear powers, in dB. The paper's 4.09 dB vs "
              "3.755 dB cannot both be the first, so its ratio column was not the difference of its power columns.",
              ""]
    if reals:
        lines += ["Real light fields, view-shift pairs (grey; the scene is static, so every ray is static). "
                  "Twist in view steps (baseline = 1); rotation as px-equivalent `f_px·|ω|`. Targets: "
                  f"|q_shift − 1| ≤ {TARGET_Q_SHIFT}, other q ≤ {TARGET_Q_OTHER}, rotation ≤ {TARGET_ROT_PX} px.", "",
                  "| pair | estimator | L_τ [dB] | R [dB] | ratio [dB] | q_x | q_y | q_z | f·|ω| [px] "
                  "| target met | time [s] |", "|---|---|---:|---:|---:|---:|---:|---:|---:|:---:|---:|"]
        for it in reals:
            for est in it["rows"]:
                row, tw, ck = it["rows"][est], it["twists"][est], it["checks"][est]
                lines.append(f"| {it['name']} ({'×'.join(map(str, it['shape']))}, f = {it['focal_px']:.1f} px"
                             f"{'' if it['focal_given'] else ', assumed'}) | {est} "
                             f"| {row['L_tau']:.3f} | {row['R']:.3f} "
                             f"| {row['ratio']:.3f} | {tw[0]:+.4f} | {tw[1]:+.4f} | {tw[2]:+.4f} | {ck['rot_px']:.4f} "
                             f"| {'yes' if ck['ok'] else 'no'} | {it['seconds'] / len(it['rows']):.1f} |")
        p, r = means["real"]["plain"], means["real"]["robust"]
        lines.append(f"| **mean** | plain / robust | {p['L_tau']:.3f} | {p['R']:.3f} / {r['R']:.3f} "
                     f"| {p['ratio']:.3f} / {r['ratio']:.3f} (ratio of means {p['ratio_of_means']:.3f} / "
                     f"{r['ratio_of_means']:.3f}) | | | | | | |")
        lines.append("")
    if note:
        lines += [note, ""]
    return "\n".join(lines)


def _plot(path: Path, scenes, reals) -> None:
    from .._plotting import subplots

    items = scenes + reals
    names = [it["name"].replace("moving-object ", "") for it in items]
    x = np.arange(len(items))
    fig, ax = subplots(figsize=(max(6.0, 0.9 * len(items) + 2), 4.0))
    series = [("plain", "ratio", "plain, all rays"), ("robust", "ratio", "robust, all rays"),
              ("plain", "ratio_static", "plain, static rays"), ("robust", "ratio_static", "robust, static rays")]
    w = 0.2
    for n, (est, key, label) in enumerate(series):
        # Every ray of a real view-shift pair is static: its static-ray ratio is its ratio.
        vals = [it["rows"][est].get(key, it["rows"][est]["ratio"]) for it in items]
        ax.bar(x + (n - 1.5) * w, vals, w, label=label)
    ax.axhline(PAPER["ratio"], color="k", ls="--", lw=1, label=f"paper mean {PAPER['ratio']} dB")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("ratio P(L_τ) − P(R) [dB]")
    ax.set_title("Apparent motion explained by the estimated camera motion")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
