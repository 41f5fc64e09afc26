#!/usr/bin/env python3
"""OpenCV's usual triangle pipeline beside uvs's vision, on the same frames.

Usage:
    uvs frames CONFIG --out DIR --trials N
    python peers/opencv_triangles.py DIR [--uvs PATH] [--config CONFIG] [--repeats R]

For every image listed in DIR/frames.json (written by `uvs frames`) this
runs the pipeline a user would otherwise write with OpenCV: a global Otsu
threshold, external contours, `approxPolyDP` to 3-vertex polygons, the
triangle with one vertex below its centroid as the hand (apex down) and the
one with one vertex above as the target (apex up), the apex vertex as the
tip; and the same with `cornerSubPix` refining each tip. It runs
`uvs vision DIR` (uvs's own extractor, each image searched whole) in the
same run, and prints both tip errors against the truth and the time ratio.
Times are of the extraction alone (images are decoded before), one thread
each, the fastest of R runs per image.

OpenCV puts pixel (i, j)'s centre at (i, j); uvs and frames.json at
(i + 0.5, j + 0.5): OpenCV's points are shifted by half a pixel before
they are compared.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

import cv2
import numpy as np


def triangles(gray):
    """The 3-vertex polygons of the Otsu foreground's outer contours."""
    _, mask = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        area = cv2.contourArea(c)
        if area < 30:
            continue
        poly = cv2.approxPolyDP(c, 0.04 * cv2.arcLength(c, True), True)
        if len(poly) == 3 and cv2.isContourConvex(poly):
            out.append((area, poly.reshape(3, 2).astype(np.float64)))
    return out


def tips(gray, refine):
    """(hand tip, target tip), each (x, y) in OpenCV's convention, or None."""
    hand = target = None
    for area, p in sorted(triangles(gray), key=lambda t: -t[0]):
        cy = p[:, 1].mean()
        below = [v for v in p if v[1] > cy]
        above = [v for v in p if v[1] < cy]
        if len(below) == 1 and hand is None:
            hand = below[0]
        elif len(above) == 1 and target is None:
            target = above[0]
    found = [hand, target]
    if refine:
        pts = [t for t in found if t is not None]
        if pts:
            corners = np.array(pts, dtype=np.float32).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
            cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
            it = iter(corners.reshape(-1, 2).astype(np.float64))
            found = [next(it) if t is not None else None for t in found]
    return found


def error(found, truth):
    if found is None or truth is None:
        return None
    return math.hypot(found[0] + 0.5 - truth[0], found[1] + 0.5 - truth[1])


def score(images, refine, repeats):
    errors, times, both = [], [], 0
    for gray, truth in images:
        best = math.inf
        for _ in range(repeats):
            start = time.perf_counter()
            found = tips(gray, refine)
            best = min(best, time.perf_counter() - start)
        times.append(best * 1e3)
        e = [error(f, t) for f, t in zip(found, truth)]
        both += all(f is not None for f in found)
        errors += [x for x in e if x is not None]
    rms = math.sqrt(sum(x * x for x in errors) / max(1, len(errors)))
    return {
        "both_found": both,
        "tip_rms_px": rms,
        "tip_max_px": max(errors, default=float("nan")),
        "median_time_ms": float(np.median(times)),
        "mean_time_ms": float(np.mean(times)),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", help="a folder written by `uvs frames`")
    ap.add_argument("--uvs", default="uvs", help="the uvs binary (default: uvs on PATH)")
    ap.add_argument("--config", help="the config whose vision table uvs uses")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per image")
    args = ap.parse_args()
    cv2.setNumThreads(1)

    with open(os.path.join(args.dir, "frames.json")) as f:
        records = json.load(f)
    images = []
    for r in records:
        for name, side in zip(r["images"], ("left", "right")):
            gray = cv2.imread(os.path.join(args.dir, name), cv2.IMREAD_GRAYSCALE)
            if gray is None:
                sys.exit(f"cannot read {name} in {args.dir}")
            images.append((gray, (r[side]["hand"], r[side]["target"])))

    cmd = [args.uvs, "vision", args.dir, "--repeats", str(args.repeats)]
    if args.config:
        cmd += ["--config", args.config]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(args.dir, "uvs-vision.json")) as f:
        uvs = json.load(f)["summary"]

    rows = [
        ("uvs", uvs),
        ("opencv", score(images, False, args.repeats)),
        ("opencv+cornerSubPix", score(images, True, args.repeats)),
    ]
    n = len(images)
    print(f"{n} images from {args.dir}, one thread each, fastest of {args.repeats} runs")
    print(f"{'pipeline':<22}{'both found':>12}{'tip RMS px':>12}{'max px':>9}{'median ms':>11}{'mean ms':>9}")
    for name, s in rows:
        print(
            f"{name:<22}{100 * s['both_found'] / n:>11.2f}%{s['tip_rms_px']:>12.3f}"
            f"{s['tip_max_px']:>9.2f}{s['median_time_ms']:>11.3f}{s['mean_time_ms']:>9.3f}"
        )
    for name, s in rows[1:]:
        print(
            f"uvs / {name}: time {uvs['mean_time_ms'] / s['mean_time_ms']:.2f} (mean), "
            f"tip RMS {uvs['tip_rms_px'] / s['tip_rms_px']:.3f}"
        )


if __name__ == "__main__":
    main()
