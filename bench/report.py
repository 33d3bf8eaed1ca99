#!/usr/bin/env python3
"""Turns the CSV files of iamri_bench_harness into docs/results.md and the plots in docs/img/.

Every number written comes from the CSV files of one harness run; nothing is typed in by hand.
Counts are pooled over the frames of a set before precision, recall and F are formed
(micro-averages), so that frames with many features weigh more than frames with few.

  python3 bench/report.py --results build/bench-results --datasets .cache/datasets --docs docs
"""

import argparse
import csv
import datetime
import json
import math
import os
import platform
import re
import subprocess
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

EXTRACTORS = ["ORB", "MA", "Y-ORB", "S-ORB", "IAMRI"]
BASELINES = EXTRACTORS[:-1]
ESTIMATORS = ["improved-RANSAC", "RANSAC-2000", "MAGSAC"]
GENERATED = ["light", "scale", "blur"]
# The envelope sets of issue 8 (bench/synthetic.h), in table order; what each varies is read
# from its truth.csv (describe_envelope).
ENVELOPE = ["env_near", "env_far", "env_tilt", "env_blur", "env_light", "env_multi", "env_mixed",
            "env_none", "env_fisheye", "env_occluded", "env_edge", "env_steep", "env_plain"]
# The real views of issue 34 (the last four above): what their frames' degradation lists.
REAL_VIEW_SHARES = [(re.compile(r"(\d+) % of the face hidden"), "hidden"),
                    (re.compile(r"(\d+) % of the face in view"), "in view")]
# Envelope columns: harness configuration -> heading.
ENVELOPE_CONFIGS = [
    ("default", "IAMRI **default** (`IdentifierOptions{}`)"),
    ("paper", "IAMRI **paper** preset"),
    ("no-second-look", "IAMRI default **without the second look**"),
    ("index", "IAMRI default through the template index (as the server)"),
    ("crowd", "IAMRI default through the index beside the **crowd** (templates of other modules)"),
    ("sift", "SIFT + MAGSAC (anchor)"),
    ("orb", "ORB + RANSAC (anchor)"),
]
ABLATION_VARIANTS = [("off", "enhancement off"), ("paper", "paper's enhancement"),
                     ("ours", "ours (default)")]
TARGET_ENVELOPE_PCT = 90.0
# What each Oxford sequence varies (the benchmark's README).
OXFORD_CONDITION = {
    "leuven": "light",
    "bikes": "blur",
    "trees": "blur",
    "boat": "scale",
    "bark": "scale",
    "graf": "viewpoint",
    "wall": "viewpoint",
    "ubc": "JPEG",
}
# The paper's guidance bound on the centre error (§3.2), px, and the issue's targets.
GUIDANCE_BOUND_PX = 5.0
TARGET_UNIFORMITY_GAIN_PCT = 11.6
TARGET_TIME_RATIO = 1.0
# Registering templates one after another (issue 36 row 7): from the first count at which the
# index votes (min_templates 32), the index work per registration stays within this factor.
TARGET_REGISTRATION_FROM = 32
TARGET_REGISTRATION_GROWTH = 2.0
TARGET_MATCHING_F_GAIN_PCT = 13.7
TARGET_CENTER_ERROR_PX = 2.5
TARGET_LIGHT_SUCCESS_PCT = 90.0
# Issue 12: median pose error on every envelope row where the module is found.
TARGET_POSE_ROTATION_DEG = 1.0
TARGET_POSE_TRANSLATION_PCT = 1.0
# Issue 34: through the fisheye, modules posed within 2° and 2 % of the distance.
POSE_BOUND_DEG = 2.0
POSE_BOUND_PCT = 2.0
TARGET_FISHEYE_POSED_PCT = 90.0
# Issue 34: the Oxford affine benchmark located within 5 px by the full Identifier (of 40
# pairs), the steepest graf pairs among them; the frame's cost (BM_IamriIdentify's CPU ratio to
# cv::ORB) at most this factor above the ratio measured when the issue was filed.
TARGET_OXFORD_LOCATED = 37
OXFORD_REQUIRED = [("graf", "img5.png"), ("graf", "img6.png")]
TARGET_IDENTIFY_RATIO_GROWTH = 1.15
IDENTIFY_RATIO_AT_ISSUE34 = 2.66
# Issue 35: module poses and guidance.
TARGET_MODULE_POSED_SHARE = 0.95
TARGET_MODULE_ROTATION_DEG = 1.0
TARGET_MODULE_TRANSLATION_PCT = 1.0
TARGET_MODULE_TWO_FACE_ROTATION_DEG = 0.15
TARGET_MODULE_AMBIGUOUS_SHARE = 0.05
TARGET_GUIDANCE_ANGLE_DEG = 0.3
TARGET_GUIDANCE_DISTANCE_PCT = 0.5
MODULE_RANGE_MM = (700.0, 3400.0)
MODULE_FAR_PX = 120.0
MODULE_SETTLE_FRAMES = 10
PLOT_DPI = 72
# Inlier matches drawn per frame in the identification plot (the rest are subsampled away).
MAX_DRAWN_MATCHES = 60
COLORS = {"ORB": "#9e9e9e", "MA": "#64b5f6", "Y-ORB": "#81c784", "S-ORB": "#ffb74d",
          "IAMRI": "#e53935", "IAMRI Identifier": "#8e24aa"}


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_optional(path):
    return read(path) if os.path.exists(path) else []


def num(value):
    return float(value) if value not in ("", "nan") else math.nan


def fmt(value, digits=2):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def pct(value):
    return "–" if value is None or math.isnan(value) else f"{value:+.1f} %"


def ratio(a, b):
    return a / b if b else 0.0


def harmonic(a, b):
    return 2 * a * b / (a + b) if a + b > 0 else 0.0


def group_of(dataset):
    """light / scale / blur / box, or 'oxford' for any Oxford sequence."""
    return "oxford" if dataset.startswith("oxford-") else dataset


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def machine():
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = [folder for folder in ("core", "bench") if subprocess.run(
            ["git", "status", "--porcelain", "--", folder], capture_output=True, text=True,
            check=True).stdout.strip()]
        if dirty:
            commit += " with uncommitted changes in " + " and ".join(f"{d}/" for d in dirty)
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "uname": " ".join(platform.uname()),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit,
    }


class Report:
    def __init__(self, results, datasets, docs):
        self.results = results
        self.datasets = datasets
        self.docs = docs
        self.img = os.path.join(docs, "img")
        os.makedirs(self.img, exist_ok=True)
        self.uniformity = read(os.path.join(results, "uniformity.csv"))
        self.detection = read(os.path.join(results, "detection.csv"))
        self.matching = read(os.path.join(results, "matching.csv"))
        self.localization = read(os.path.join(results, "localization.csv"))
        self.timing = read(os.path.join(results, "timing.csv"))
        self.keypoints = read(os.path.join(results, "keypoints.csv"))
        self.meta = {r["key"]: r["value"] for r in read(os.path.join(results, "meta.csv"))}
        self.envelope = read_optional(os.path.join(results, "envelope.csv"))
        self.ablation = read_optional(os.path.join(results, "ablation.csv"))
        self.pose = read_optional(os.path.join(results, "pose.csv"))
        present = {group_of(r["dataset"]) for r in self.localization}
        self.groups = [g for g in GENERATED + ["oxford", "box"] if g in present]
        self.oxford_sequences = sorted({r["dataset"][len("oxford-"):] for r in self.localization
                                        if r["dataset"].startswith("oxford-")})
        self.targets = []

    # ------------------------------------------------------------------ aggregation helpers

    def detection_pooled(self, match, reference):
        counts = defaultdict(lambda: [0, 0, 0, 0])
        for r in self.detection:
            if match(r["dataset"]) and r["reference"] == reference:
                c = counts[r["extractor"]]
                for i, key in enumerate(("tp", "fp", "fn", "tn")):
                    c[i] += int(r[key])
        out = {}
        for e, (tp, fp, fn, tn) in counts.items():
            p = ratio(tp, tp + fp)
            rc = ratio(tp, tp + fn)
            out[e] = {"precision": p, "recall": rc, "accuracy": ratio(tp + tn, tp + fp + fn + tn),
                      "f1": harmonic(p, rc)}
        return out

    def matching_pooled(self, match, estimator):
        counts = defaultdict(lambda: [0, 0, 0, 0, 0])
        for r in self.matching:
            if match(r["dataset"]) and r["estimator"] == estimator:
                c = counts[r["extractor"]]
                c[0] += int(r["correct_kept"])
                c[1] += int(r["kept"])
                c[2] += int(r["correct_putative"])
                c[3] += int(r["putative"])
                c[4] += 1
        out = {}
        for e, (ck, kept, cp, putative, pairs) in counts.items():
            p = ratio(ck, kept)
            rc = ratio(ck, cp)
            out[e] = {"precision": p, "recall": rc, "f": harmonic(p, rc), "putative": putative,
                      "pairs": pairs}
        return out

    def localization_stats(self, match, extractor, estimator):
        positives = [r for r in self.localization
                     if match(r["dataset"]) and r["extractor"] == extractor
                     and r["estimator"] == estimator and r["has_template"] == "1"]
        negatives = [r for r in self.localization
                     if match(r["dataset"]) and r["extractor"] == extractor
                     and r["estimator"] == estimator and r["has_template"] == "0"]
        errors = [num(r["center_px"]) for r in positives if r["found"] == "1"]
        corners = [num(r["mean_corner_px"]) for r in positives if r["found"] == "1"]
        n = len(positives)
        return {
            "positives": n,
            "found": len(errors),
            "success_pct": 100.0 * sum(1 for e in errors if e <= GUIDANCE_BOUND_PX) / n if n else
            math.nan,
            "median": float(np.median(errors)) if errors else math.nan,
            "max_found": max(errors) if errors else math.nan,
            "max_located": max([e for e in errors if e <= GUIDANCE_BOUND_PX], default=math.nan),
            "corner": float(np.median(corners)) if corners else math.nan,
            "negatives": len(negatives),
            "false": sum(1 for r in negatives if r["found"] == "1"),
        }

    def match_group(self, group):
        return lambda d: group_of(d) == group

    # ------------------------------------------------------------------ sections

    def section_table2(self):
        rows = [r for r in self.uniformity if r["dataset"] == "light" and r["table"] == "1"]
        images = sorted({r["image"] for r in rows})
        by = {(r["image"], r["extractor"]): r for r in rows}
        out = ["## Uniformity and time (the paper's Table 2)\n",
               "1000 features per image; u = 101·log10(V) of eq. (13) (smaller is more uniform); "
               "time = pyramid + keypoints + shared rBRIEF descriptors, CPU time of the single "
               "thread (steadier than wall-clock time on this shared machine), the median of the "
               "harness's repeated runs, ms. Images: the first generated Light "
               "frames, 848 × 800. Absolute u values are not comparable with the paper's (see "
               "bench/README.md, Caveats); compare the gains.\n"]
        body = []
        sums = defaultdict(list)
        for image in images:
            cells = [image]
            for key in ("u", "cpu_ms"):
                for e in EXTRACTORS:
                    v = num(by[(image, e)][key]) if (image, e) in by else math.nan
                    sums[(key, e)].append(v)
                    cells.append(fmt(v))
            body.append(cells)
        average = ["**Average**"] + [fmt(float(np.mean(sums[(k, e)]))) for k in ("u", "cpu_ms")
                                     for e in EXTRACTORS]
        body.append(average)
        header = ["Image"] + [f"u {e}" for e in EXTRACTORS] + [f"t/ms {e}" for e in EXTRACTORS]
        out.append(table(header, body))
        # Averages over every image of every set.
        out.append("\nAverages over all images (u, 4 × 4 grid coefficient of variation, "
                   "keypoints, CPU time in ms):\n")
        body = []
        for group in self.groups:
            sel = [r for r in self.uniformity if group_of(r["dataset"]) == group]
            cells = [group, str(len({(r["dataset"], r["image"]) for r in sel}))]
            for key in ("u", "grid_cv", "keypoints", "cpu_ms"):
                for e in EXTRACTORS:
                    values = [num(r[key]) for r in sel if r["extractor"] == e]
                    cells.append(fmt(float(np.mean(values)) if values else math.nan,
                                     0 if key == "keypoints" else (3 if key == "grid_cv" else 1)))
            body.append(cells)
        header = (["Set", "images"] + [f"u {e}" for e in EXTRACTORS] +
                  [f"CV {e}" for e in EXTRACTORS] + [f"n {e}" for e in EXTRACTORS] +
                  [f"t/ms {e}" for e in EXTRACTORS])
        out.append(table(header, body))
        # IAMRI's gain in u over each baseline, Table 2 images and all images.
        all_u = {e: float(np.mean([num(r["u"]) for r in self.uniformity if r["extractor"] == e]))
                 for e in EXTRACTORS}
        t2_u = {e: float(np.mean(sums[("u", e)])) for e in EXTRACTORS}
        gains = []
        for e in BASELINES:
            gains.append([e, pct(100 * (t2_u[e] - t2_u["IAMRI"]) / t2_u[e]),
                          pct(100 * (all_u[e] - all_u["IAMRI"]) / all_u[e])])
        out.append("\nIAMRI's uniformity gain, (u_baseline − u_IAMRI) / u_baseline (positive: "
                   "IAMRI more uniform):\n")
        out.append(table(["Baseline", "Table 2 images", "all images"], gains))
        worst = min((t2_u[e] - t2_u["IAMRI"]) / t2_u[e] for e in BASELINES) * 100
        worst_all = min((all_u[e] - all_u["IAMRI"]) / all_u[e] for e in BASELINES) * 100
        self.targets.append([
            "Uniformity: IAMRI better than every baseline by ≥ 11.6 % on average",
            f"{worst:+.1f} % (Table 2 images), {worst_all:+.1f} % (all images) against the "
            "closest baseline",
            "yes" if worst >= TARGET_UNIFORMITY_GAIN_PCT else "no"])
        return "\n".join(out)

    def detection_rows(self):
        """(label, group, reference) of the detection tables, in order."""
        rows = []
        for group in self.groups:
            if group in GENERATED:
                rows.append((f"{group}: undegraded → frame", group, "clean"))
        for group in self.groups:
            if group in GENERATED or group == "box":
                rows.append((f"{group}: template → frame", group, "template"))
            elif group == "oxford":
                rows.append(("oxford: img1 → imgK", group, "img1"))
        return rows

    def section_detection(self):
        out = ["## Feature detection (eqs. 14–17)\n",
               "Image A's keypoints mapped by the true homography into image B: a TP when a B "
               "keypoint lies within 3 px (one-to-one pairing), an FP otherwise; an unpaired B "
               "keypoint inside the image of A is an FN; TN counts 6 × 6 px sites of the overlap "
               "holding no keypoint of either image (bench/metrics.h; the paper's text swaps FN "
               "and TN). Pairs: *undegraded → frame* — the same generated frame before and after "
               "its photometric degradation (identity H: pure repeatability under light, blur, "
               "noise, JPEG); *template → frame* — the template image into the frame (both "
               "extracted with 1000 features, so the frame, where the template covers a part, "
               "has fewer keypoints on it than the template: precision is low for every "
               "extractor by construction, and lower the more an extractor spreads its features "
               "over the background); *img1 → imgK* — Oxford. Counts pooled "
               "per row.\n"]
        rows = self.detection_rows()
        for metric, title in (("precision", "Precision"), ("recall", "Recall"),
                              ("accuracy", "Accuracy"), ("f1", "F1-score")):
            body = []
            for label, group, reference in rows:
                d = self.detection_pooled(self.match_group(group), reference)
                body.append([label] + [fmt(d.get(e, {}).get(metric, math.nan), 3)
                                       for e in EXTRACTORS])
            out.append(f"**{title}**\n")
            out.append(table(["Pair"] + EXTRACTORS, body))
        return "\n".join(out)

    def section_matching(self):
        out = ["## Matching (eqs. 18–20)\n",
               "Template → frame Hamming matches with the §2.3 acceptance rule (core "
               "MatchDescriptors), one candidate per template feature; a kept match is correct "
               "when its reprojection error under the true H is < 3 px; R = correct kept / "
               "correct putative. Same descriptors, matching and estimator for every extractor "
               "(IAMRI's improved RANSAC). Cells: P / R / F.\n"]
        body = []
        for group in self.groups:
            m = self.matching_pooled(self.match_group(group), "improved-RANSAC")
            body.append([group] + [
                f"{fmt(m[e]['precision'], 3)} / {fmt(m[e]['recall'], 3)} / "
                f"**{fmt(m[e]['f'], 3)}**" if e in m else "–" for e in EXTRACTORS])
        out.append(table(["Set"] + EXTRACTORS, body))
        gains = []
        for group in self.groups:
            m = self.matching_pooled(self.match_group(group), "improved-RANSAC")
            best = max(BASELINES, key=lambda e: m[e]["f"])
            gain = 100 * (m["IAMRI"]["f"] - m[best]["f"]) / m[best]["f"] if m[best]["f"] else math.nan
            gains.append([group, best, fmt(m[best]["f"], 3), fmt(m["IAMRI"]["f"], 3), pct(gain)])
            if group == "light":
                self.targets.append([
                    "Matching F: IAMRI ≥ 13.7 % above the best baseline on Light",
                    f"{pct(gain)} (IAMRI {fmt(m['IAMRI']['f'], 3)} vs {best} "
                    f"{fmt(m[best]['f'], 3)})",
                    "yes" if gain >= TARGET_MATCHING_F_GAIN_PCT else "no"])
        out.append("\nIAMRI's F against the best baseline:\n")
        out.append(table(["Set", "best baseline", "its F", "IAMRI F", "gain"], gains))

        out.append("\n### Matching-stage baseline: the estimators on the same matches\n")
        out.append("IAMRI's improved RANSAC (≤ 10 iterations after direction and spatial "
                   "filtering) against cv::findHomography with RANSAC (2000 iterations) and "
                   "USAC_MAGSAC, on the identical putative matches; all use a 3 px threshold and "
                   "the same acceptance checks (≥ 10 inliers, plausible outline). Cells: P / R / "
                   "F; time is the median per frame, ms.\n")
        times = defaultdict(list)
        for r in self.matching:
            times[(r["extractor"], r["estimator"])].append(num(r["estimator_ms"]))
        for features in ("IAMRI", "ORB"):
            body = []
            for group in self.groups:
                cells = [group]
                for est in ESTIMATORS:
                    m = self.matching_pooled(self.match_group(group), est).get(features)
                    cells.append(f"{fmt(m['precision'], 3)} / {fmt(m['recall'], 3)} / "
                                 f"**{fmt(m['f'], 3)}**" if m else "–")
                body.append(cells)
            body.append(["median time / ms"] + [fmt(float(np.median(times[(features, est)])), 3)
                                                for est in ESTIMATORS])
            out.append(f"\n**{features} features**\n")
            out.append(table(["Set"] + ESTIMATORS, body))
        return "\n".join(out)

    def section_localization(self):
        out = ["## Localization (eqs. 11–12)\n",
               "Centre error: distance between the centroids of the true and the found outline "
               "of the template in the frame, px. Extractor columns use the shared pipeline "
               "(improved RANSAC); **IAMRI Identifier** is the full core Identifier "
               "(PrepareTemplate + Identify, default options). Located = centre error ≤ 5 px "
               "(the paper's guidance bound), as a share of the frames showing the template. "
               "False detections: detections on the frames without the template.\n"]
        methods = [(e, "improved-RANSAC", e) for e in EXTRACTORS] + [
            ("IAMRI", "Identifier", "IAMRI Identifier")]
        stats = {(g, label): self.localization_stats(self.match_group(g), e, est)
                 for g in self.groups for e, est, label in methods}
        for key, title, digits in (("found", "Found (any model) / frames with the template", None),
                                   ("success_pct", "Located within 5 px, % of frames with the "
                                                   "template", 1),
                                   ("median", "Median centre error where found, px", 2),
                                   ("max_located", "Largest centre error among the located "
                                                   "frames (≤ 5 px), px", 2),
                                   ("max_found", "Largest centre error where found, px", 1),
                                   ("corner", "Median mean-corner error where found, px", 2),
                                   ("false", "False detections / frames without the template",
                                    None)):
            body = []
            for g in self.groups:
                cells = [g]
                for _, _, label in methods:
                    s = stats[(g, label)]
                    if key == "found":
                        cells.append(f"{s['found']}/{s['positives']}")
                    elif key == "false":
                        cells.append(f"{s['false']}/{s['negatives']}" if s["negatives"] else "–")
                    else:
                        cells.append(fmt(s[key], digits))
                body.append(cells)
            out.append(f"**{title}**\n")
            out.append(table(["Set"] + [label for _, _, label in methods], body))
        # Targets on the generated sets, for the full Identifier.
        worst = [stats[(g, "IAMRI Identifier")]["max_found"] for g in GENERATED
                 if (g, "IAMRI Identifier") in stats]
        worst_str = ", ".join(f"{g} {fmt(stats[(g, 'IAMRI Identifier')]['max_found'], 1)}"
                              for g in GENERATED if (g, "IAMRI Identifier") in stats)
        ok = all(not math.isnan(w) and w <= TARGET_CENTER_ERROR_PX for w in worst)
        complete = len(worst) == len(GENERATED)
        self.targets.append(["Centre error ≤ 2.5 px on Light, Scale and Blur wherever found "
                             "(IAMRI Identifier)", f"largest where found: {worst_str} px",
                             ("yes" if ok else "no") if complete else "not all sets run"])
        if ("light", "IAMRI Identifier") in stats:
            s = stats[("light", "IAMRI Identifier")]
            self.targets.append(["Located within 5 px on ≥ 90 % of the Light frames (IAMRI "
                                 "Identifier)", f"{fmt(s['success_pct'], 1)} %",
                                 "yes" if s["success_pct"] >= TARGET_LIGHT_SUCCESS_PCT else "no"])
        return "\n".join(out)

    def section_timing(self):
        out = ["## Time per frame and per stage\n",
               "Generated 848 × 800 frames, single thread (cv::setNumThreads(1)); per-frame "
               "medians over all generated frames, ms. cv::ORB detectAndCompute: 1000 features, "
               "8 levels, 1.2, Harris score. Identify includes the frame extraction. CPU time is "
               "that of the single thread; wall-clock time also counts waits for a busy core. "
               "The harness keeps freed heap as the server does (KeepFreedMemory, core/heap.h), "
               "so that a frame's buffers are not faulted in afresh each time.\n"]
        frames = [r for r in self.timing if r["dataset"] in GENERATED]
        by_method = defaultdict(list)
        for r in frames:
            by_method[r["method"]].append(r)
        body = []
        wall = {}
        cpu = {}
        ref = "cv::ORB detectAndCompute"
        for method in (ref, "IAMRI Extract", "IAMRI Identify"):
            rows = by_method.get(method, [])
            wall[method] = float(np.median([num(r["total_ms"]) for r in rows])) if rows else math.nan
            cpu[method] = float(np.median([num(r["cpu_ms"]) for r in rows])) if rows else math.nan
            body.append([method, len(rows), fmt(wall[method]), fmt(wall[method] / wall[ref]),
                         fmt(cpu[method]), fmt(cpu[method] / cpu[ref])])
        out.append(table(["Method", "frames", "wall ms", "× cv::ORB", "CPU ms", "× cv::ORB"], body))
        ratio_cpu = cpu["IAMRI Extract"] / cpu[ref]
        self.targets.append(["Extraction time: IAMRI ≤ 1.0 × cv::ORB (1000 features, 848 × 800, "
                             "one thread, same run)",
                             f"{ratio_cpu:.2f} × in CPU time, "
                             f"{wall['IAMRI Extract'] / wall[ref]:.2f} × wall-clock (harness, "
                             "medians over the generated frames)",
                             "yes" if ratio_cpu <= TARGET_TIME_RATIO else "no"])
        stages = ("pyramid_ms", "fast_ms", "quadtree_ms", "enhancement_ms", "descriptor_ms",
                  "matching_ms", "ransac_ms", "refinement_ms", "second_look_ms", "total_ms")
        body = []
        for method in ("IAMRI Extract", "IAMRI Identify"):
            rows = by_method.get(method, [])
            body.append([method] + [fmt(float(np.median([num(r[s]) for r in rows])), 2)
                                    for s in stages])
        out.append("\nIAMRI stage times (medians of the core's StageTimings), ms:\n")
        out.append(table(["Method"] + [s[:-3] for s in stages], body))
        body = []
        for e in EXTRACTORS:
            rows = [r for r in self.uniformity if r["dataset"] in GENERATED and r["extractor"] == e]
            body.append([e] + [fmt(float(np.median([num(r[k]) for r in rows])), 2)
                               for k in ("pyramid_ms", "detect_ms", "descriptor_ms", "total_ms", "cpu_ms")])
        out.append("\nShared-pipeline extraction per extractor (medians over the generated "
                   "frames; stages wall-clock), ms:\n")
        out.append(table(["Extractor", "pyramid", "keypoints", "descriptors", "total",
                          "total CPU"], body))
        return "\n".join(out)

    def section_oxford(self):
        if not self.oxford_sequences:
            return ("## Oxford affine benchmark, per sequence\n\nNot run: the folder was absent "
                    "(download the benchmark from the Oxford VGG site and set "
                    "IAMRI_OXFORD_DIR).\n")
        out = ["## Oxford affine benchmark, per sequence\n",
               "img1 against img2..img6 of each sequence (u over img1..img6). Located: centre "
               "error of img1's outline ≤ 5 px, % of the 5 pairs.\n"]
        metrics = (
            ("Uniformity u (mean over the 6 images)", lambda d, e: float(np.mean(
                [num(r["u"]) for r in self.uniformity if r["dataset"] == d and r["extractor"] == e]
            )), 1),
            ("Detection F1 (img1 → imgK)", lambda d, e: self.detection_pooled(
                lambda x: x == d, "img1").get(e, {}).get("f1", math.nan), 3),
            ("Matching F (improved RANSAC)", lambda d, e: self.matching_pooled(
                lambda x: x == d, "improved-RANSAC").get(e, {}).get("f", math.nan), 3),
            ("Located within 5 px, %", lambda d, e: self.localization_stats(
                lambda x: x == d, e, "improved-RANSAC")["success_pct"], 0),
        )
        for title, value, digits in metrics:
            body = []
            for seq in self.oxford_sequences:
                d = f"oxford-{seq}"
                cells = [f"{seq} ({OXFORD_CONDITION.get(seq, '?')})"]
                cells += [fmt(value(d, e), digits) for e in EXTRACTORS]
                if title.startswith("Located"):
                    cells.append(fmt(self.localization_stats(lambda x: x == d, "IAMRI",
                                                             "Identifier")["success_pct"], 0))
                body.append(cells)
            header = ["Sequence"] + EXTRACTORS
            if title.startswith("Located"):
                header.append("IAMRI Identifier")
            out.append(f"**{title}**\n")
            out.append(table(header, body))
        self.oxford_target()
        return "\n".join(out)

    def oxford_target(self):
        rows = {(r["dataset"][len("oxford-"):], r["image"]): r for r in self.localization
                if r["dataset"].startswith("oxford-") and r["extractor"] == "IAMRI"
                and r["estimator"] == "Identifier" and r["has_template"] == "1"}

        def located(r):
            return r["found"] == "1" and num(r["center_px"]) <= GUIDANCE_BOUND_PX

        count = sum(1 for r in rows.values() if located(r))
        missed = [f"{seq} {image[:-len('.png')]}" for (seq, image), r in sorted(rows.items())
                  if not located(r)]
        required = all(k in rows and located(rows[k]) for k in OXFORD_REQUIRED)
        self.targets.append([
            f"Oxford affine: ≥ {TARGET_OXFORD_LOCATED}/40 located within 5 px, graf 5 and 6 "
            "included (IAMRI Identifier)",
            f"{count}/{len(rows)}" + (f"; not located: {', '.join(missed)}" if missed else ""),
            "yes" if count >= TARGET_OXFORD_LOCATED and required else "no"])

    def section_envelope(self):
        rows = {(r["set"], r["config"]): r for r in self.envelope}
        cases = [(name, self.describe_envelope(name)) for name in ENVELOPE
                 if any(k[0] == name for k in rows)]
        if not cases:
            return "## Envelope (issue 8)\n\nNot run (no env_* set in this harness run).\n"
        configs = [(c, label) for c, label in ENVELOPE_CONFIGS if any(k[1] == c for k in rows)]
        paper = self.meta.get("paper_preset", "?")
        out = ["## Envelope (issue 8)\n",
               "Generated frames of what a robot's camera sees (bench/synthetic.h: a pinhole "
               "camera, f = 620 px, 848 × 800, looking at 425 × 270 mm modules at known 3D poses; "
               "faces box / starry_night / imageTextN / pic1; templates 200–1500 px wide). Each "
               "frame is identified against every template of its set at once, up to 4 "
               "instances per template. Per cell: true modules found within 5 px of their true "
               "centre / all, median centre error of those found, false detections (farther than "
               "5 px from every module of their template), duplicates (a further detection of a "
               "module already found), median identify time per frame (single thread, "
               "templates prepared beforehand). The **default** column is `IdentifierOptions{}`; "
               f"the **paper** column is the paper preset ({paper}); the column **without the "
               "second look** is the defaults with `second_look.enabled = false` "
               "(core/second_look.h), what that look adds. The **crowd** column "
               "identifies through the template index, which holds "
               f"{self.meta.get('crowd_templates', '?')} templates of other modules beside the "
               "set's own (bench/synthetic.h CrowdTemplates: crops of opencv-doc photographs "
               "no frame shows), as a server knowing many module types; a detection of one of "
               "them is false. The anchors run in the same "
               f"run: {self.meta.get('anchor_settings', '?')}; instances are found one after "
               "another, each dropping its inliers and the matches inside its outline "
               "(bench/pipeline.h).\n"]
        body = []
        for name, what in cases:
            cells = [f"**{name}**", what]
            for c, _ in configs:
                r = rows.get((name, c))
                cells.append(self.envelope_cell(r) if r else "–")
            body.append(cells)
        out.append(table(["Case", "What varies"] + [label for _, label in configs], body))
        self.envelope_targets(rows, [n for n, _ in cases])
        return "\n".join(out)

    def describe_envelope(self, name):
        """What the set's truth.csv says it holds: module widths, tilt, blur, light, counts."""
        path = os.path.join(self.datasets, name, "truth.csv")
        if not os.path.exists(path):
            return "?"
        truth = read(path)
        frames = defaultdict(list)
        for r in truth:
            frames[r["frame"]].append(r)
        modules = [r for r in truth if r["has_template"] == "1"]
        parts = [f"{len(frames)} frames"]
        if not modules:
            parts.append("no module")
        else:
            def span(key, digits=0):
                values = [num(r[key]) for r in modules]
                return f"{min(values):.{digits}f}–{max(values):.{digits}f}"

            tilts = [max(abs(num(r["tilt_x_deg"])), abs(num(r["tilt_y_deg"]))) for r in modules]
            tilt = (f"tilt {min(tilts):.0f}–{max(tilts):.0f}°" if min(tilts) >= 45
                    else f"tilt ≤ {max(tilts):.0f}°")
            parts.append(f"{span('module_width_px')} px wide, {tilt}")
            if name == "env_plain":
                parts.append("low-texture plates (rim, four bolts, a logo, a label)")
            for pattern, label in REAL_VIEW_SHARES:
                shares = [int(m.group(1)) for r in modules for m in [pattern.search(r["degradation"])]
                          if m]
                if shares:
                    parts.append(f"{min(shares)}–{max(shares)} % of the face {label}")
            if not math.isnan(num(modules[0].get("fisheye_k1", "nan"))):
                off_axis = max(math.degrees(math.atan2(math.hypot(num(r["tx_mm"]), num(r["ty_mm"])),
                                                       num(r["tz_mm"]))) for r in modules)
                parts.append(f"through the T265's fisheye, centre ≤ {off_axis:.0f}° off axis")
            per_frame = [len([r for r in rs if r["has_template"] == "1"]) for rs in frames.values()]
            kinds = max(len({r["template"] for r in rs}) for rs in frames.values())
            if max(per_frame) > 1:
                parts.append(f"{min(per_frame)}–{max(per_frame)} modules per frame of {kinds} "
                             f"template{'s' if kinds > 1 else ''}")
        rows = [rs[0] for rs in frames.values()]
        sigma = max(num(r["gaussian_sigma_px"]) for r in rows)
        motion = max(num(r["motion_px"]) for r in rows)
        if sigma > 0 or motion > 0:
            parts.append(f"Gaussian σ ≤ {sigma:.1f} px or motion ≤ {motion:.0f} px")
        noise = [num(r["noise_sigma"]) for r in rows]
        jpeg = [int(r["jpeg_quality"]) for r in rows]
        parts.append(f"noise σ {min(noise):.1f}–{max(noise):.1f}, JPEG q {min(jpeg)}–{max(jpeg)}")
        strength = [num(r["light_strength"]) for r in rows]
        if max(strength) > 0:
            gamma = [num(r["gamma"]) for r in rows]
            parts.append(f"light strength {min(strength):.2f}–{max(strength):.2f}, gamma "
                         f"{min(gamma):.2f}–{max(gamma):.2f}")
        return "; ".join(parts)

    @staticmethod
    def envelope_cell(r):
        n, total = int(r["found"]), int(r["instances"])
        ms = f"{fmt(num(r['median_ms']), 0)} ms"
        if total == 0:
            return f"{r['false']} false · {r['duplicates']} dup · {ms}"
        share = 100.0 * n / total
        return (f"{n}/{total} ({share:.0f} %) · {fmt(num(r['median_center_px']))} px · "
                f"{r['false']} false · {r['duplicates']} dup · {ms}")

    def envelope_targets(self, rows, cases):
        def share(name, config):
            r = rows.get((name, config))
            return 100.0 * int(r["found"]) / int(r["instances"]) if r and int(
                r["instances"]) else math.nan

        positive = [n for n in cases if n != "env_none" and (n, "default") in rows]
        if positive:
            worst = min(positive, key=lambda n: share(n, "default"))
            self.targets.append([
                "Envelope: every row ≥ 90 % of the instances within 5 px (IAMRI default)",
                f"lowest: {worst} {share(worst, 'default'):.0f} %",
                "yes" if share(worst, "default") >= TARGET_ENVELOPE_PCT else "no"])
            below = [n for n in positive if (n, "sift") in rows and
                     share(n, "default") < share(n, "sift")]
            self.targets.append([
                "Envelope: no row below SIFT + MAGSAC (IAMRI default)",
                "below on " + ", ".join(below) if below else "none below",
                "no" if below else "yes"])
        if ("env_none", "default") in rows:
            false = int(rows[("env_none", "default")]["false"])
            self.targets.append(["0 false detections on frames without the module (IAMRI "
                                 "default, env_none)", str(false), "yes" if false == 0 else "no"])
        dups = sum(int(rows[(n, "default")]["duplicates"]) for n in cases if (n, "default") in rows)
        if positive:
            self.targets.append(["0 duplicates (IAMRI default, all envelope sets)", str(dups),
                                 "yes" if dups == 0 else "no"])

    def section_ablation(self):
        if not self.ablation:
            return "## Illumination ablation (issue 8)\n\nNot run.\n"
        by = {(r["variant"], r["strength_lo"], r["strength_hi"]): r for r in self.ablation}
        bins = sorted({(r["strength_lo"], r["strength_hi"]) for r in self.ablation},
                      key=lambda b: num(b[0]))
        out = ["## Illumination ablation (issue 8)\n",
               "env_light, binned by the light field's strength s (darkest light 1 − s, "
               "spotlight peak 1 + s of the unlit level, then a global gamma 0.7–1.5). Three "
               "variants of the default options: the §2.2 enhancement switched off in frame and "
               "template extraction (`enhancement.enabled = false`); the paper preset's "
               "`EnhancementOptions` in both; the defaults as they are. Cells as in the envelope "
               "table: found within 5 px / modules, median centre error, median ms per frame.\n"]
        body = []
        for lo, hi in bins:
            cells = [f"{num(lo):.2f}–{num(hi):.2f}"]
            for v, _ in ABLATION_VARIANTS:
                r = by.get((v, lo, hi))
                if not r:
                    cells.append("–")
                    continue
                n, total = int(r["found"]), int(r["instances"])
                cells.append(f"{n}/{total} ({100.0 * n / total:.0f} %) · "
                             f"{fmt(num(r['median_center_px']))} px · "
                             f"{fmt(num(r['median_ms']), 0)} ms" if total else "–")
            body.append(cells)
        out.append(table(["Light strength"] + [label for _, label in ABLATION_VARIANTS], body))
        return "\n".join(out)

    def section_pose(self):
        if not self.pose:
            return "## Pose (issue 12)\n\nNot run (no `pose` configuration in this harness run).\n"
        order = {name: i for i, name in enumerate(ENVELOPE)}
        rows = sorted(self.pose, key=lambda r: order.get(r["set"], len(order)))
        out = ["## Pose (issue 12)\n",
               "The envelope sets again, with the default options given the sets' camera (fx = fy "
               "= 620 px, principal point at the frame centre, no distortion) and the module's "
               "face (425 × 270 mm), so that every detection carries a pose (core/pose.h: both "
               "IPPE solutions on the inliers and the outline, refined by Levenberg-Marquardt). "
               "Scored against the true pose of truth.csv for every module found within 5 px: "
               "rotation error (the angle of R_est^T R_true) and translation error (|t_est − "
               "t_true| in % of the true distance), median and largest. The ceiling is "
               "`cv::solvePnP` with SOLVEPNP_IPPE on the module's four true corners (the truth "
               "homography's, without noise). **env_fisheye** is seen through the T265's "
               "equidistant fisheye (fx 284.9, fy 286.1, cx 425.2, cy 398.2, k1..k4 −0.00659, "
               "0.04348, −0.04098, 0.00768; 848 × 800), rendered per pixel through the lens, the "
               "module's centre 0–55° off the axis; IAMRI is given that camera (core/lens.h: "
               "keypoints undistorted, fit, verification and pose in the rectified image). "
               f"\"Within {POSE_BOUND_DEG:.0f}° and {POSE_BOUND_PCT:.0f} %\" counts the modules "
               "(of all in the set) whose pose is that close to the truth.\n"]
        body = []

        def within(r):
            return f"{r['within_bound']}/{r['instances']}" if r.get("within_bound") else "–"

        for r in rows:
            body.append([f"**{r['set']}**", f"{r['found']}/{r['instances']}",
                         within(r),
                         f"{r['with_pose']} ({r['ambiguous']} ambiguous)",
                         f"{fmt(num(r['median_rotation_deg']))}° / "
                         f"{fmt(num(r['max_rotation_deg']))}°",
                         f"{fmt(num(r['median_translation_pct']))} % / "
                         f"{fmt(num(r['max_translation_pct']))} %",
                         f"{num(r['ceiling_median_rotation_deg']):.1e}° / "
                         f"{num(r['ceiling_median_translation_pct']):.1e} %"])
        out.append(table(["Case", "Found within 5 px",
                          f"Within {POSE_BOUND_DEG:.0f}° and {POSE_BOUND_PCT:.0f} %",
                          "With a pose", "Rotation median / max",
                          "Translation median / max", "Ceiling (IPPE, true corners) medians"],
                         body))
        for r in rows:
            if not r.get("sift_found"):
                continue
            n = int(r["instances"])
            pct = {k: 100.0 * int(r[k]) / n if n else math.nan
                   for k in ("within_bound", "sift_within", "orb_within")}
            out.append(f"\n**{r['set']}** against the anchors in the same run, each given the "
                       "lens (their ratio-test matches undistorted with `cv::fisheye` before "
                       "their fit; pose by `cv::solvePnP` IPPE on their inliers), posed within "
                       f"{POSE_BOUND_DEG:.0f}° and {POSE_BOUND_PCT:.0f} %:\n")
            out.append(table(["", "IAMRI default", "SIFT + MAGSAC", "ORB + RANSAC"], [
                ["found within 5 px", f"{r['found']}/{n}", f"{r['sift_found']}/{n}",
                 f"{r['orb_found']}/{n}"],
                [f"posed within {POSE_BOUND_DEG:.0f}° and {POSE_BOUND_PCT:.0f} %",
                 f"{r['within_bound']}/{n} ({pct['within_bound']:.0f} %)",
                 f"{r['sift_within']}/{n} ({pct['sift_within']:.0f} %)",
                 f"{r['orb_within']}/{n} ({pct['orb_within']:.0f} %)"]]))
            self.targets.append([
                f"Fisheye: ≥ {TARGET_FISHEYE_POSED_PCT:.0f} % of {r['set']}'s modules posed "
                f"within {POSE_BOUND_DEG:.0f}° and {POSE_BOUND_PCT:.0f} % (IAMRI default)",
                f"{pct['within_bound']:.0f} %",
                "yes" if pct["within_bound"] >= TARGET_FISHEYE_POSED_PCT else "no"])
            self.targets.append([
                f"Fisheye: {r['set']} posed not below SIFT + MAGSAC",
                f"{r['within_bound']} vs {r['sift_within']}",
                "yes" if int(r["within_bound"]) >= int(r["sift_within"]) else "no"])
        # Issue 12's targets hold for the pinhole rows; the fisheye row has issue 34's above.
        posed = [r for r in rows if int(r["with_pose"]) > 0 and not r.get("sift_found")]
        if posed:
            worst_r = max(posed, key=lambda r: num(r["median_rotation_deg"]))
            worst_t = max(posed, key=lambda r: num(r["median_translation_pct"]))
            self.targets.append([
                "Pose: median rotation error ≤ 1° on every envelope row (IAMRI default)",
                f"largest: {worst_r['set']} {fmt(num(worst_r['median_rotation_deg']))}°",
                "yes" if num(worst_r["median_rotation_deg"]) <= TARGET_POSE_ROTATION_DEG
                else "no"])
            self.targets.append([
                "Pose: median translation error ≤ 1 % of the distance on every envelope row",
                f"largest: {worst_t['set']} {fmt(num(worst_t['median_translation_pct']))} %",
                "yes" if num(worst_t["median_translation_pct"]) <= TARGET_POSE_TRANSLATION_PCT
                else "no"])
        return "\n".join(out)

    def section_modules(self):
        rows = read_optional(os.path.join(self.results, "modules_frames.csv"))
        stream = read_optional(os.path.join(self.results, "modules_stream.csv"))
        if not rows:
            return "## Modules as bodies (issue 35)\n\nNot run (bench/iamri_bench_modules).\n"

        def median(values):
            values = sorted(v for v in values if not math.isnan(v))
            if not values:
                return math.nan
            mid = len(values) // 2
            return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])

        def within(r, rot, tr):
            return num(r[rot]) <= TARGET_MODULE_ROTATION_DEG and \
                num(r[tr]) <= TARGET_MODULE_TRANSLATION_PCT

        def row(label, sel):
            posed = [r for r in sel if r["found"] == "1"]
            good = sum(within(r, "rotation_deg", "translation_pct") for r in posed)
            base = [r for r in sel if r["baseline_found"] == "1"]
            base_good = sum(within(r, "baseline_rotation_deg", "baseline_translation_pct")
                            for r in base)
            amb = sum(r["ambiguous"] == "1" for r in posed)
            faces = sum(int(r["faces_used"]) for r in posed)
            return [f"**{label}**", str(len(sel)), str(len(posed)),
                    f"{good} ({fmt(100 * ratio(good, len(sel)), 0)} %)",
                    f"{fmt(median([num(r['rotation_deg']) for r in posed]), 3)}° / "
                    f"{fmt(max([num(r['rotation_deg']) for r in posed], default=math.nan), 1)}°",
                    f"{fmt(median([num(r['translation_pct']) for r in posed]), 3)} %",
                    f"{amb} ({fmt(100 * ratio(amb, len(posed)), 0)} %)",
                    fmt(ratio(faces, len(posed)), 2),
                    f"{base_good} ({fmt(100 * ratio(base_good, len(sel)), 0)} %), "
                    f"{fmt(median([num(r['baseline_rotation_deg']) for r in base]), 3)}°"]

        one = [r for r in rows if r["faces_in_view"] == "1"]
        two = [r for r in rows if int(r["faces_in_view"]) >= 2]
        far = [r for r in rows if num(r["largest_face_px"]) <= MODULE_FAR_PX]
        body = [row("One face in view", one), row("Two faces in view", two),
                row(f"Far (≤ {MODULE_FAR_PX:.0f} px)", far), row("All views", rows)]
        out = ["## Modules as bodies (issue 35, bench/iamri_bench_modules)\n",
               f"A generated box module (bench/module_scene.h: 425 × 270 × 180 mm, 5 faces "
               f"textured with opencv-doc photographs, rendered far to near so that faces hide "
               f"one another as a solid box's do) seen from {len(rows)} viewpoints all around it "
               f"(in turn: straight at one face ±20°, at a vertical edge ±12°, at a side and the "
               f"top 35–50° up), 0.5–3.4 m away, through the envelope camera (848 × 800, f = 620 "
               f"px) mounted on an observer (100 mm forward, 300 mm up, 10° down), with a slight "
               f"blur and noise. A face is in view when it faces the camera within 75°; far rows "
               f"are those whose largest face in view is at most {MODULE_FAR_PX:.0f} px wide. "
               f"Each frame is identified with the module (IdentifyOptions::modules, camera and "
               f"mount): the module pose is fitted to every face seen (core/module_pose.h, with "
               f"the module look for undetected faces). Scored against the true module pose: "
               f"rotation error (angle of R_est^T R_true), translation error (% of the true "
               f"distance). Posed within: 1° and 1 %, of all the row's frames. The last column "
               f"is a user scripting the single-face command line: the face with most inliers, "
               f"its own pose carried through its placement.\n",
               table(["Row", "Frames", "Posed", "Within 1° and 1 %", "Rotation median / max",
                      "Translation median", "Ambiguous", "Faces per pose",
                      "Face by face: within, median"], body)]
        ranged = [r for r in rows if MODULE_RANGE_MM[0] <= num(r["distance_mm"])
                  <= MODULE_RANGE_MM[1]]
        ranged_good = sum(r["found"] == "1" and within(r, "rotation_deg", "translation_pct")
                          for r in ranged)
        multi = [r for r in rows if r["found"] == "1" and int(r["faces_used"]) >= 2]
        multi_rot = median([num(r["rotation_deg"]) for r in multi])
        guided = [r for r in rows if r["guidance_distance_pct"] != ""]
        g = {k: median([num(r[k]) for r in guided]) for k in
             ("guidance_distance_pct", "guidance_bearing_deg", "guidance_elevation_deg",
              "guidance_yaw_deg")}
        out.append(table(["Guidance (posed frames)", "Distance", "Bearing", "Elevation", "Yaw"],
                         [[f"median error over {len(guided)} frames",
                           f"{fmt(g['guidance_distance_pct'], 3)} %",
                           f"{fmt(g['guidance_bearing_deg'], 3)}°",
                           f"{fmt(g['guidance_elevation_deg'], 3)}°",
                           f"{fmt(g['guidance_yaw_deg'], 3)}°"]]))
        self.targets.append([
            "Modules: ≥ 95 % of frames at 0.7–3.4 m posed within 1° and 1 % of the distance",
            f"{ranged_good} of {len(ranged)} ({fmt(100 * ratio(ranged_good, len(ranged)), 0)} %)",
            "yes" if ratio(ranged_good, len(ranged)) >= TARGET_MODULE_POSED_SHARE else "no"])
        self.targets.append([
            "Modules: median rotation error ≤ 0.15° where two or more faces are seen",
            f"{fmt(multi_rot, 3)}° ({len(multi)} frames)",
            "yes" if multi_rot <= TARGET_MODULE_TWO_FACE_ROTATION_DEG else "no"])
        self.targets.append([
            "Guidance: bearing and elevation within 0.3°, distance within 0.5 % (median)",
            f"bearing {fmt(g['guidance_bearing_deg'], 3)}°, elevation "
            f"{fmt(g['guidance_elevation_deg'], 3)}°, distance "
            f"{fmt(g['guidance_distance_pct'], 3)} %",
            "yes" if max(g["guidance_bearing_deg"], g["guidance_elevation_deg"])
            <= TARGET_GUIDANCE_ANGLE_DEG and g["guidance_distance_pct"]
            <= TARGET_GUIDANCE_DISTANCE_PCT else "no"])
        if stream:
            after = [r for r in stream if int(r["frame"]) >= MODULE_SETTLE_FRAMES]
            posed = [r for r in after if r["found"] == "1"]
            amb = sum(r["ambiguous"] == "1" for r in posed)
            single = sum(r["single_ambiguous"] == "1" for r in posed)
            wrong = sum(num(r["rotation_deg"]) > TARGET_MODULE_ROTATION_DEG for r in posed)
            widths = [num(r["largest_face_px"]) for r in stream]
            out.append(
                f"Stream: {len(stream)} frames (30 fps) through core/tracker.h of the far module "
                f"(its side {fmt(min(widths), 0)}–{fmt(max(widths), 0)} px wide) while the "
                f"observer circles it, one face in view. After frame {MODULE_SETTLE_FRAMES}:\n")
            out.append(table(["Stream", "Frames posed", "Ambiguous (history)",
                              "Ambiguous (each frame alone, where found)", "Rotation median",
                              "Rotation error > 1°"],
                             [[f"frames {MODULE_SETTLE_FRAMES}–{len(stream) - 1}",
                               f"{len(posed)} of {len(after)}",
                               f"{amb} ({fmt(100 * ratio(amb, len(posed)), 1)} %)",
                               f"{single}",
                               f"{fmt(median([num(r['rotation_deg']) for r in posed]), 2)}°",
                               f"{wrong} ({fmt(100 * ratio(wrong, len(posed)), 0)} %)"]]))
            self.targets.append([
                "Modules: ambiguous share ≤ 5 % after frame 10 of a far module's stream",
                f"{fmt(100 * ratio(amb, len(posed)), 1)} % ({wrong} of {len(posed)} posed frames "
                f"off by more than 1°)",
                "yes" if ratio(amb, len(posed)) <= TARGET_MODULE_AMBIGUOUS_SHARE else "no"])
        return "\n".join(out)

    def section_templates(self):
        rows = read_optional(os.path.join(self.results, "templates.csv"))
        if not rows:
            return "## Many templates\n\nNot run (bench/iamri_bench_templates).\n"
        base = num(rows[0]["median_cpu_ms"])
        body = [[r["templates"], fmt(num(r["median_cpu_ms"]), 1),
                 fmt(num(r["median_cpu_ms"]) / base), fmt(num(r["identified_templates"])),
                 fmt(num(r["detections"])), fmt(num(r["rss_mb"]), 1),
                 fmt(num(r["template_kb"]), 0), fmt(num(r["index_kb"]), 0),
                 r["same_as_one_at_a_time"] or "not checked"] for r in rows]
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(8, 3.2))
        counts = [num(r["templates"]) for r in rows]
        ax[0].plot(counts, [num(r["median_cpu_ms"]) for r in rows], "o-")
        ax[0].set_xscale("log")
        ax[0].set_xlabel("registered templates")
        ax[0].set_ylabel("CPU ms per identify")
        ax[1].plot(counts, [num(r["rss_mb"]) for r in rows], "o-")
        ax[1].set_xscale("log")
        ax[1].set_xlabel("registered templates")
        ax[1].set_ylabel("resident MB (growth)")
        fig.tight_layout()
        fig.savefig(os.path.join(self.img, "templates.png"), dpi=PLOT_DPI)
        plt.close(fig)
        return ("## Many templates (bench/iamri_bench_templates)\n\n"
                "`Identifier::Identify` through the template index (core/template_index.h) over "
                "1 / 10 / 100 / 1000 distinct generated textures, frames holding one or two of "
                "them; median CPU ms of one thread, templates identified one by one (the index's "
                "candidates), resident memory growth of the process, bytes per template "
                "(features and kept pyramid levels; index tables and descriptor copy), and "
                "frames where the detections equal those of one template at a time.\n\n" +
                table(["templates", "CPU ms", "× 1 template", "identified", "detections",
                       "RSS MB", "template kB", "index kB", "same detections"], body) +
                self.templates_stages(rows) + self.templates_registration() +
                "\n\n![templates.png](img/templates.png)\n")

    def templates_registration(self):
        """The index work of registering the templates one after another (registration.csv)."""
        rows = read_optional(os.path.join(self.results, "registration.csv"))
        if not rows:
            return ""
        body = [[r["templates"], fmt(num(r["grown_ms"]), 1), fmt(num(r["rebuilt_ms"]), 0),
                 fmt(num(r["rebuilt_ms"]) / max(num(r["grown_ms"]), 1e-3), 1),
                 fmt(num(r["grown_ms"]) / num(r["templates"]), 3)] for r in rows]
        voting = [r for r in rows if num(r["templates"]) >= TARGET_REGISTRATION_FROM]
        if voting:
            first, last = voting[0], voting[-1]
            per = [num(r["grown_ms"]) / num(r["templates"]) for r in (first, last)]
            self.targets.append([
                f"Templates: registering {last['templates']} one after another costs O(N) index "
                f"work (per template ≤ {fmt(TARGET_REGISTRATION_GROWTH, 0)} × the per-template "
                f"work at {first['templates']})",
                f"{fmt(per[1], 3)} ms vs {fmt(per[0], 3)} ms per template; "
                f"{fmt(num(last['grown_ms']), 0)} ms in all, rebuilt each time "
                f"{fmt(num(last['rebuilt_ms']) / 1000, 0)} s",
                "yes" if per[1] <= TARGET_REGISTRATION_GROWTH * per[0] else "no"])
        return ("\n\nRegistering the templates one after another, as the server's registry "
                "does: the index work in all, CPU ms of one thread, the index grown by "
                "`TemplateIndex::With` (the new template's features appended to the shared "
                "tables, which are built again only when the appended features outnumber the "
                "built ones) against built again over every template held at each registration "
                "(the registry before; timed every 10th registration and counted for the 10).\n\n" +
                table(["templates", "grown ms", "rebuilt ms", "rebuilt / grown",
                       "grown ms per template"], body))

    @staticmethod
    def templates_stages(rows):
        """Where a frame's time goes per template count (the stage columns of templates.csv)."""
        stages = ["extraction_ms", "matching_ms", "ransac_ms", "refinement_ms", "second_look_ms"]
        if not all(stage in rows[0] for stage in stages):
            return ""
        body = [[r["templates"]] + [fmt(num(r[stage]), 1) for stage in stages] for r in rows]
        return ("\n\nWhere the time goes: wall ms per frame, mean over the frames, of the frame "
                "extraction, the matching (the index's search and vote included), the first "
                "look's robust fit, its confirmation (photometric refinement) and the second look "
                "(core/second_look.h: regions looked at again).\n\n" +
                table(["templates", "extraction", "matching", "RANSAC", "refinement",
                       "second look"], body))

    def section_tracking(self):
        rows = read_optional(os.path.join(self.results, "tracking.csv"))
        if not rows:
            return "## Tracking in streams\n\nNot run (bench/iamri_bench_tracking).\n"
        body = []
        for r in rows:
            tracked, detected = num(r["tracked_cpu_ms"]), num(r["detected_cpu_ms"])
            reacquire = int(r["reacquire_frames"])
            body.append([r["mode"], f"{r['visible']}", f"{fmt(num(r['within_5px_pct']), 1)} %",
                         fmt(num(r["median_error_px"])), fmt(num(r["p95_error_px"])),
                         r["frames_lost"],
                         ("never" if reacquire < 0 else str(reacquire)) +
                         (" (same id)" if r["same_id_after_occlusion"] == "1" else ""),
                         r["id_changes"], r["false_detections"],
                         f"{r['tracked_frames']} / {r['detected_frames']}",
                         fmt(tracked, 1), fmt(detected, 1),
                         fmt(tracked / detected) if detected == detected and detected > 0 and
                         tracked == tracked else "–"])
        return ("## Tracking in streams (bench/iamri_bench_tracking)\n\n"
                "`Tracker` (core/tracker.h) over a generated 180-frame 30 fps sequence with truth "
                "per frame: module A approaches from 1800 to 800 mm while it moves, turns (roll "
                "10 -> 100°) and tilts (±20°, ±15°); module B enters at frame 50 and leaves by "
                "frame 150; an object hides the whole of A in frames 110-117; the light's gain "
                "and gradient change every frame. Module-frames: frames where a module is wholly "
                "in view and not hidden; lost: no detection of it within half its diameter; "
                "re-acquired: frames after A is visible again until it is found; CPU ms: median "
                "per frame of one thread, tracked frames (every track followed) and detected "
                "frames (the whole frame identified) of the same run. With tracking, a module that enters is found at the next full frame (every 15 frames by default), so its first frames in view count as lost. In the deferred row (TrackerOptions::defer_full_frames) the frames come at 30 frames/s of wall time and a second thread identifies the whole frames meanwhile: every frame is answered by its tracks alone (all count as tracked), the detected frames and their CPU ms are the second thread's, and a module is reported a whole identification's time after its frame was due. Targets: ≥ 97 % within "
                "5 px, re-acquisition ≤ 3 frames, tracked frame ≤ 1/3 of a detected one.\n\n" +
                table(["mode", "module-frames", "within 5 px", "median px", "p95 px", "lost",
                       "re-acquired after", "id changes", "false", "tracked / detected frames",
                       "tracked CPU ms", "detected CPU ms", "tracked / detected"], body))

    def section_stream_load(self):
        rows = []
        for name in ("deferred", "inline", "deferred_jpg", "deferred_aligned", "untracked_one",
                     "untracked_one_unsplit"):
            path = os.path.join(self.results, f"stream_load_{name}.json")
            if os.path.exists(path):
                with open(path) as f:
                    rows.append(json.load(f))
        if not rows:
            return "## Streams under load\n\nNot run (bench/stream_load.sh).\n"
        tracking = read_optional(os.path.join(self.results, "tracking.csv"))
        per_frame = (fmt(int(tracking[0]["visible"]) / int(tracking[0]["frames"]))
                     if tracking else "–")
        body = []
        for r in rows:
            lat = r["latency_ms"]
            identified = r["identified"]
            full_frames = r["full_frames"]
            if full_frames == "untracked":
                full_frames = ("every frame, no tracking" if r.get("split_frames", True)
                               else "every frame, no tracking, frames not split")
            body.append([full_frames, r.get("frame_format", "png").upper(),
                         "same instants" if r.get("aligned") else "spread",
                         f"{r['clients']} x {fmt(r['fps_per_client'], 0)}",
                         fmt(r["achieved_fps"], 1), fmt(lat["p50"], 1), fmt(lat["p90"], 1),
                         fmt(lat["p99"], 1), f"{identified} / {r['skipped']}",
                         f"{r['whole_frames']} / {r['followed_frames']}",
                         fmt(r["detections"] / identified if identified else 0.0),
                         fmt(r["server_cpu_s"] / r["duration_s"], 2)])
        return ("## Streams under load (bench/stream_load.sh)\n\n"
                "`iamri load --clients 4 --fps 30` through a real iamri-server (2 workers) on "
                "loopback, over the tracking sequence above (its PNG frames, and their JPEG copies "
                "of quality 95 as a camera would send them; its two templates "
                f"registered with their size), {fmt(rows[0]['duration_s'], 0)} s per row; the "
                "client runs on the same 2 cores. The streams send their frames spread over "
                "each period (stream i at i/4 of it, as independent cameras do), or all at the "
                "same instants (`--aligned`, the worst burst). Deferred (load's default): every frame is "
                "answered by its tracks and the whole frames are identified by the server's "
                "background threads at the lowest priority; inline: in their frame's answer. "
                "Latency from send to answer; skipped: stale frames the server answered as "
                "skipped; whole / followed: answers that identified the frame whole or followed "
                "tracks only; detections per answered frame (the sequence has " + per_frame +
                " modules wholly in view per frame); server CPU in cores. The background threads "
                "run at SCHED_IDLE, below the workers even when the whole server is niced. "
                "The server runs with its defaults: each worker faults in 24 MiB of its heap "
                "when it starts (`--warm-heap-bytes`), so that the first frames of the streams "
                "do not pay a page fault per 4 KiB page (15 µs each on this VM). "
                "Target: >= 108 frames/s at p99 < 50 ms. The last two rows are one stream "
                "(`--clients 1 --no-tracking`) whose every frame is identified whole, one frame at a "
                "time (a stream's frames are answered in order): issue 9's one-stream target is >= 30 frames/s at p99 < 50 ms. "
                "By default the server splits a frame over the idle worker (`--split-frames`: its "
                "pyramid levels, its descriptors beside its fine features, its two templates and "
                "their second-look regions run as tasks on both workers); the last row is the same stream with "
                "`--nosplit-frames`, one worker per frame."
                "\n\n" +
                table(["full frames", "frames", "streams send", "clients x fps", "frames/s", "p50 ms", "p90 ms", "p99 ms",
                       "answered / skipped", "whole / followed", "detections per frame",
                       "server cores"], body))

    def section_server_load(self):
        path = os.path.join(self.results, "server_load.md")
        if not os.path.exists(path):
            return "## Service throughput\n\nNot run (bench/iamri-server-loadbench was not built).\n"
        with open(path) as f:
            measured = f.read().strip()
        return ("## Service throughput (bench/iamri-server-loadbench)\n\n"
                "`Identify` through a real iamri-server on loopback against the in-process "
                "Identifier on the same frames, in the same run; the goal is gRPC throughput "
                ">= 90 % of in-process at the same worker count (one client keeps only one of "
                "the workers busy).\n\n" + measured + "\n")

    def section_microbench(self):
        path = os.path.join(self.results, "microbench.json")
        if not os.path.exists(path):
            return "## Google Benchmark\n\nNot run (bench/iamri_microbench was not built).\n"
        import json

        with open(path) as f:
            runs = json.load(f)["benchmarks"]
        # Medians of the repetitions when bench/run_all asked for them, else the single runs.
        medians = [b for b in runs if b.get("aggregate_name") == "median"]
        chosen = medians or [b for b in runs if b.get("run_type") == "iteration"]
        scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}
        real = {b["run_name"]: b["real_time"] * scale[b["time_unit"]] for b in chosen}
        cpu = {b["run_name"]: b["cpu_time"] * scale[b["time_unit"]] for b in chosen}
        repetitions = max((int(b.get("repetitions", 1)) for b in chosen), default=1)
        ref = "BM_CvOrbDetectAndCompute"
        body = [[f"`{name}`", fmt(real[name], 3), fmt(real[name] / real[ref], 2) if ref in real
                 else "–", fmt(cpu[name], 3), fmt(cpu[name] / cpu[ref], 2) if ref in cpu else "–"]
                for name in real]
        out = ["## Google Benchmark (bench/iamri_microbench)\n",
               "One generated 848 × 800 Light frame (frame 0), single thread, real time per "
               f"iteration, ms, the median of {repetitions} repetitions; the ratio columns divide "
               "by `BM_CvOrbDetectAndCompute` of the same run. Real (wall-clock) time includes "
               "waiting for a core on a shared machine; CPU time of the single thread does not, "
               "and is the steadier measure of the work done. Stages: pyramid; adaptive FAST and quadtree on level 0; one enhanced node; "
               "all-level keypoints (FAST + quadtree + enhancement + orientation); descriptors; "
               "matching against the template; the three estimators on the same matches. "
               "`BM_ExtractIamri` is FeatureExtractor::Extract with ExtractorOptions{} (1000 "
               "features, as cv::ORB(1000)), `BM_ExtractIamri/identify-frame` the same with the "
               "frame extraction Identify uses (IdentifierOptions::frame: 2000 features and 1000 "
               "fine ones), `BM_ExtractWith/*` the shared pipeline per extractor, "
               "`BM_IamriIdentify` the whole identification (defaults), "
               "`BM_IamriIdentify/no-second-look` the same without the second look "
               "(core/second_look.h), `BM_IamriIdentify/paper` with the paper preset "
               "(1000 features, no second look, no photometric refinement, one instance) and "
               "`BM_IamriIdentify/no-template-views` the defaults without the template views "
               "(core/template_views.h; a frame showing the template frontally does not consult "
               "them). `BM_PrepareTemplate` is the registration of the frame's template "
               "(Identifier::PrepareTemplate: its extraction, pyramid and template views), "
               "`BM_PrepareTemplate/no-template-views` the same without its views.\n",
               table(["Benchmark", "real ms", "× cv::ORB", "CPU ms", "× cv::ORB"], body)]
        if ref in cpu and "BM_ExtractIamri" in cpu:
            ratio_cpu = cpu["BM_ExtractIamri"] / cpu[ref]
            self.targets.append(["Extraction time, Google Benchmark (same frame, same run, CPU "
                                 "time)", f"{ratio_cpu:.2f} × cv::ORB ({fmt(cpu['BM_ExtractIamri'])} "
                                 f"vs {fmt(cpu[ref])} ms; real time "
                                 f"{real['BM_ExtractIamri'] / real[ref]:.2f} ×)",
                                 "yes" if ratio_cpu <= TARGET_TIME_RATIO else "no"])
        if ref in cpu and "BM_IamriIdentify" in cpu:
            ratio_identify = cpu["BM_IamriIdentify"] / cpu[ref]
            self.targets.append(["Identify time, one template, Google Benchmark (same frame, same "
                                 "run, CPU time)", f"{ratio_identify:.2f} × cv::ORB "
                                 f"({fmt(cpu['BM_IamriIdentify'])} vs {fmt(cpu[ref])} ms)",
                                 "yes" if ratio_identify <= TARGET_TIME_RATIO else "no"])
            out.append(self.ratio_history(cpu["BM_ExtractIamri"] / cpu[ref], ratio_identify))
            bound = TARGET_IDENTIFY_RATIO_GROWTH * IDENTIFY_RATIO_AT_ISSUE34
            self.targets.append([f"Identify time, one template: ≤ {TARGET_IDENTIFY_RATIO_GROWTH} × "
                                 f"the ratio when issue 34 was filed ({IDENTIFY_RATIO_AT_ISSUE34}"
                                 f" × cv::ORB), i.e. ≤ {bound:.2f} ×",
                                 f"{ratio_identify:.2f} ×",
                                 "yes" if ratio_identify <= bound else "no"])
        prepare = [name for name in ("BM_PrepareTemplate", "BM_PrepareTemplate/no-template-views")
                   if name in cpu]
        if prepare:
            self.targets.append(["Registration time per template reported (Google Benchmark, "
                                 "CPU time; may grow)",
                                 "; ".join(f"`{name}` {fmt(cpu[name])} ms" for name in prepare),
                                 "yes"])
        paper = "BM_IamriIdentify/paper"
        if ref in cpu and paper in cpu:
            ratio_paper = cpu[paper] / cpu[ref]
            self.targets.append(["Identify time, one template, paper preset, Google Benchmark "
                                 "(same frame, same run, CPU time)", f"{ratio_paper:.2f} × "
                                 f"cv::ORB ({fmt(cpu[paper])} vs {fmt(cpu[ref])} ms)",
                                 "yes" if ratio_paper <= TARGET_TIME_RATIO else "no"])
        return "\n".join(out)

    # Stages of the per-stage profile: (label, function name prefix in callgrind_annotate).
    PROFILE_STAGES = [
        ("Identify, whole (one template)", "iamri::Identifier::Identify("),
        ("— frame and region extraction (FeatureExtractor::Extract)",
         "iamri::FeatureExtractor::Extract("),
        ("—— adaptive FAST (eq. 3 threshold, segment test, NMS, Harris)",
         "iamri::DetectAdaptiveFast("),
        ("—— descriptors (rBRIEF, cv::ORB::compute per level)", "iamri::ComputeDescriptors("),
        ("—— pyramid", "iamri::BuildPyramid("),
        ("—— quadtree", "iamri::DistributeQuadtree("),
        ("—— enhancement (§2.2)", "iamri::EnhanceNode("),
        ("— matching (all MatchDescriptors calls)", "iamri::MatchDescriptors("),
        ("— robust homography (all EstimateHomography calls)", "iamri::EstimateHomography("),
        ("— photometric refinement (ECC)", "iamri::RefineHomography("),
        ("— second look, whole (its extraction, matching, estimation, ECC)",
         "iamri::Identifier::SecondLook("),
        ("—— second look's region extraction", "iamri::ExtractRegion("),
    ]

    def callgrind_totals(self, name):
        """Inclusive instruction counts by function from callgrind_annotate's text, or None."""
        path = os.path.join(self.results, f"callgrind.{name}.txt")
        if not os.path.exists(path):
            return None
        counts = {}
        line_format = re.compile(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(?:\?\?\?:)?(.*)$")
        with open(path) as f:
            for line in f:
                m = line_format.match(line)
                if m:
                    counts.setdefault(m.group(2).strip(), int(m.group(1).replace(",", "")))
        return counts

    def section_profile(self):
        identify = self.callgrind_totals("BM_IamriIdentify")
        orb = self.callgrind_totals("BM_CvOrbDetectAndCompute")
        if not identify or not orb:
            return "## Per-stage profile\n\nNot run (valgrind or the Google Benchmark missing).\n"

        def find(counts, prefix):
            return max((v for k, v in counts.items() if k.startswith(prefix)), default=0)

        orb_total = find(orb, "iamri::bench::(anonymous namespace)::BM_CvOrbDetectAndCompute")
        whole = find(identify, "iamri::Identifier::Identify(")
        rows = [[label, fmt(find(identify, prefix) / 1e6, 1),
                 f"{100.0 * find(identify, prefix) / whole:.1f} %" if whole else "–",
                 fmt(find(identify, prefix) / orb_total, 2) if orb_total else "–"]
                for label, prefix in self.PROFILE_STAGES]
        rows.append(["`cv::ORB(1000)::detectAndCompute`, whole", fmt(orb_total / 1e6, 1), "–",
                     "1.00"])
        return ("## Per-stage profile (valgrind --tool=callgrind)\n\n"
                "Instruction counts (Ir, millions, inclusive) of one call of `BM_IamriIdentify` "
                "(the Google Benchmark frame, one template) and of `BM_CvOrbDetectAndCompute`, "
                "collected only inside each benchmark body by bench/run_all. Unlike times they "
                "repeat exactly on a shared machine; they understate the gain of vector code "
                "(one instruction, many pixels) and miss what a branch mispredicted costs. "
                "Valgrind runs no AVX-512, so where a kernel is chosen at run time (matching's "
                "distances, FAST's segment test and local maxima) these counts are of the AVX2 or "
                "scalar one, "
                "not of the AVX-512 one the times above come from on this machine. Lines "
                "starting with a dash are parts of the "
                "line above them; the extraction line counts the frame's and the second look's "
                "regions.\n\n" +
                table(["Stage", "Ir (M)", "Share of Identify", "× ORB's Ir"], rows) + "\n")

    def ratio_history(self, extract_ratio, identify_ratio):
        """Adds this run to docs/ratio_history.csv (one row per measured commit) and plots it."""
        path = os.path.join(self.docs, "ratio_history.csv")
        fields = ["measured_at", "date", "measure", "extract_ratio", "identify_ratio"]
        rows = []
        if os.path.exists(path):
            with open(path) as f:
                rows = list(csv.DictReader(f))
        commit = machine()["commit"]
        rows = [r for r in rows if r["measured_at"] != commit]
        rows.append({"measured_at": commit, "date": datetime.date.today().isoformat(),
                     "measure": "cpu", "extract_ratio": f"{extract_ratio:.2f}",
                     "identify_ratio": f"{identify_ratio:.2f}"})
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
        fig, ax = plt.subplots(figsize=(8, 3.6))
        x = range(len(rows))
        ax.plot(x, [float(r["extract_ratio"]) for r in rows], "o-", label="FeatureExtractor::Extract")
        ax.plot(x, [float(r["identify_ratio"]) for r in rows], "s-", label="Identifier::Identify")
        ax.axhline(1.0, color="gray", linestyle="--", linewidth=1, label="cv::ORB(1000)")
        ax.set_xticks(list(x))
        ax.set_xticklabels([r["measured_at"][:7] for r in rows], rotation=45, fontsize=7)
        ax.set_ylabel("× cv::ORB detectAndCompute")
        ax.set_title("Per-frame cost against cv::ORB, same run (history)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        image = os.path.join(self.docs, "img", "ratio_history.png")
        fig.savefig(image, dpi=PLOT_DPI)
        plt.close(fig)
        listed = [[r["measured_at"][:7], r["date"], r["measure"], r["extract_ratio"],
                   r["identify_ratio"]] for r in rows]
        return ("\n### Ratio history\n\nEvery run of bench/run_all adds its ratios to "
                "docs/ratio_history.csv (the earlier rows come from the results.md of each "
                "earlier run; the first two were wall-clock ratios, the later ones CPU-time "
                "ratios).\n\n![ratio_history.png](img/ratio_history.png)\n\n" +
                table(["Measured at", "Date", "Time", "Extract × ORB", "Identify × ORB"], listed))

    # ------------------------------------------------------------------ plots

    def plot_features(self):
        rows = sorted({r["image"] for r in self.keypoints if r["dataset"] == "light"})
        if not rows:
            return None
        fig, axes = plt.subplots(len(rows), len(EXTRACTORS),
                                 figsize=(3.2 * len(EXTRACTORS), 3.0 * len(rows)), squeeze=False)
        points = defaultdict(lambda: ([], []))
        for r in self.keypoints:
            xs, ys = points[(r["image"], r["extractor"])]
            xs.append(float(r["x"]))
            ys.append(float(r["y"]))
        for i, image in enumerate(rows):
            frame = plt.imread(os.path.join(self.datasets, "light", image))
            for j, e in enumerate(EXTRACTORS):
                ax = axes[i][j]
                ax.imshow(frame, cmap="gray", vmin=0, vmax=1)
                xs, ys = points[(image, e)]
                ax.scatter(xs, ys, s=2, c="#00e676", linewidths=0)
                ax.set_xticks([])
                ax.set_yticks([])
                if i == 0:
                    ax.set_title(e)
                if j == 0:
                    ax.set_ylabel(image)
        fig.suptitle("Features extracted (1000 per frame), generated Light frames")
        fig.tight_layout()
        path = os.path.join(self.img, "features_light.png")
        fig.savefig(path, dpi=PLOT_DPI)
        plt.close(fig)
        return path

    def plot_identification(self):
        path_csv = os.path.join(self.results, "identification.csv")
        if not os.path.exists(path_csv):
            return None
        rows = [r for r in read(path_csv) if r["dataset"] == "light"]
        images = sorted({r["image"] for r in rows})
        if not images:
            return None
        fig, axes = plt.subplots(1, len(images), figsize=(5.2 * len(images), 3.6), squeeze=False)
        for ax, image in zip(axes[0], images):
            sel = [r for r in rows if r["image"] == image]
            name = sel[0]["template"].split(".", 1)[1]
            tmpl = plt.imread(os.path.join(self.datasets, "light", "templates", name + ".png"))
            frame = plt.imread(os.path.join(self.datasets, "light", image))
            # Template on the left, frame on the right, tops aligned.
            height = max(tmpl.shape[0], frame.shape[0])
            canvas = np.ones((height, tmpl.shape[1] + frame.shape[1]))
            canvas[:tmpl.shape[0], :tmpl.shape[1]] = tmpl
            canvas[:frame.shape[0], tmpl.shape[1]:] = frame
            shift = tmpl.shape[1]
            ax.imshow(canvas, cmap="gray", vmin=0, vmax=1)
            inliers = [r for r in sel if r["kind"] == "inlier"]
            step = max(1, len(inliers) // MAX_DRAWN_MATCHES)
            for r in inliers[::step]:
                ax.plot([float(r["x0"]), float(r["x1"]) + shift], [float(r["y0"]), float(r["y1"])],
                        color="#00e676", linewidth=0.5)
            for kind, color, style in (("true", "#2196f3", "-"), ("found", "#e53935", "--")):
                for r in sel:
                    if r["kind"] == kind:
                        ax.plot([float(r["x0"]) + shift, float(r["x1"]) + shift],
                                [float(r["y0"]), float(r["y1"])], color=color, linestyle=style,
                                linewidth=1.2)
            ax.set_title(f"{image}: {len(inliers)} inliers", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.suptitle("IAMRI Identifier on Light frames (Fig. 11): inlier matches (green, "
                     "subsampled), true outline (blue), found outline (red, dashed)", fontsize=9)
        fig.tight_layout()
        path = os.path.join(self.img, "identification_light.png")
        fig.savefig(path, dpi=PLOT_DPI)
        plt.close(fig)
        return path

    def bars(self, name, title, groups, series, values, ylabel):
        fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(groups), 3.4))
        width = 0.8 / len(series)
        x = np.arange(len(groups))
        for k, s in enumerate(series):
            ax.bar(x + (k - (len(series) - 1) / 2) * width, [values(g, s) for g in groups], width,
                   label=s, color=COLORS.get(s))
        ax.set_xticks(x)
        ax.set_xticklabels(groups)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        path = os.path.join(self.img, name)
        fig.savefig(path, dpi=PLOT_DPI)
        plt.close(fig)
        return path

    def plots(self):
        paths = [self.plot_features(), self.plot_identification()]
        light = self.detection_pooled(self.match_group("light"), "clean")
        paths.append(self.bars("detection_light.png",
                               "Detection on Light, undegraded → frame (Fig. 9)",
                               ["precision", "recall", "accuracy"], EXTRACTORS,
                               lambda g, s: light.get(s, {}).get(g, 0.0), "score"))
        rows = [(g, r) for _, g, r in self.detection_rows() if r != "template"]
        det = {g: self.detection_pooled(self.match_group(g), r) for g, r in rows}
        paths.append(self.bars("detection_f1.png", "Detection F1-score per set (Fig. 10)",
                               [g for g, _ in rows], EXTRACTORS,
                               lambda g, s: det[g].get(s, {}).get("f1", 0.0), "F1"))
        mat = {g: self.matching_pooled(self.match_group(g), "improved-RANSAC") for g in self.groups}
        paths.append(self.bars("matching_f.png", "Matching F per set (Fig. 12a)", self.groups,
                               EXTRACTORS, lambda g, s: mat[g].get(s, {}).get("f", 0.0), "F"))
        methods = EXTRACTORS + ["IAMRI Identifier"]

        def median_error(g, label):
            e, est = ("IAMRI", "Identifier") if label == "IAMRI Identifier" else (label,
                                                                               "improved-RANSAC")
            v = self.localization_stats(self.match_group(g), e, est)["median"]
            return 0.0 if math.isnan(v) else v

        paths.append(self.bars("center_error.png", "Median centre error where found (Fig. 12b)",
                               self.groups, methods, median_error, "px"))

        def success(g, label):
            e, est = ("IAMRI", "Identifier") if label == "IAMRI Identifier" else (label,
                                                                               "improved-RANSAC")
            v = self.localization_stats(self.match_group(g), e, est)["success_pct"]
            return 0.0 if math.isnan(v) else v

        paths.append(self.bars("located.png", "Frames located within 5 px", self.groups, methods,
                               success, "%"))
        return [p for p in paths if p]

    # ------------------------------------------------------------------ document

    def write(self):
        info = machine()
        images = self.plots()
        sections = [self.section_table2(), self.section_detection(), self.section_matching(),
                    self.section_localization(), self.section_envelope(),
                    self.section_ablation(), self.section_pose(), self.section_oxford(), self.section_timing(),
                    self.section_microbench(), self.section_profile(),
                    self.section_server_load(), self.section_templates(),
                    self.section_tracking(),
                    self.section_stream_load(), self.section_modules()]
        oxford = self.meta.get("oxford", "not run")
        head = [
            "# Benchmark results\n",
            "Generated by `bench/run_all`; do not edit by hand. Every number below comes from "
            "one run of `iamri_bench_harness` on the machine stated here.\n",
            table(["", ""], [["Date", info["date"]], ["Machine", f"`{info['uname']}`"],
                             ["CPU", f"{info['cpu']} ({info['cores']} logical cores, shared)"],
                             ["OpenCV", self.meta.get("opencv", "?")],
                             ["Threads", self.meta.get("threads", "?")],
                             ["Commit", info["commit"]],
                             ["Oxford affine benchmark", oxford]]),
            "\nSets: **light**, **scale**, **blur** — generated (bench/synthetic.h; 848 × 800, "
            "templates box / graf1 / butterfly on opencv-doc backgrounds, frames without the "
            "template for false detections); **oxford** — the Oxford affine benchmark, img1 "
            "against img2..img6 of every sequence (" +
            ", ".join(f"{s}: {OXFORD_CONDITION.get(s, '?')}" for s in self.oxford_sequences) +
            "); **box** — box.png in box_in_scene.png, scored against a SIFT reference "
            "homography (no ground truth exists); **env_\\*** — the envelope sets of issue 8 "
            "(see the Envelope section). Baselines MA, Y-ORB and S-ORB are "
            "reconstructions (bench/README.md).\n",
        ]
        targets = ["## Where we stand against the issue's targets\n",
                   table(["Target", "Measured", "Met"], self.targets)]
        figures = ["## Figures\n"] + [f"![{os.path.basename(p)}](img/{os.path.basename(p)})\n"
                                      for p in images]
        text = "\n".join(head + targets + sections + figures)
        with open(os.path.join(self.docs, "results.md"), "w") as f:
            f.write(text)
        print(f"report: {os.path.join(self.docs, 'results.md')} and {len(images)} plots")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="build/bench-results")
    parser.add_argument("--datasets", default=".cache/datasets")
    parser.add_argument("--docs", default="docs")
    args = parser.parse_args()
    Report(args.results, args.datasets, args.docs).write()


if __name__ == "__main__":
    main()
