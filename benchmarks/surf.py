"""Speed of the native SURF against OpenCV's SIFT and ORB (and nonfree SURF if present).

Times detectAndCompute on scikit-image's motorcycle image (left view, grey)
resized to 640x480 and 1024x768, all extractors in the same run with 2
threads (cv2.setNumThreads, clutter_search.features.surf.set_num_threads),
and prints medians, minima and their ratios to ours (x / ours: below 1
means x is faster). Also prints the first call
(numba cache load) in this process and, in a fresh process with an empty
numba cache, the cold first call that includes compilation.
Goal: ours no slower than OpenCV's C++ SURF (0.38 s at 1024x768 default
parameters on this machine class); moonshot OpenCV SIFT's speed.

    .venv/bin/python benchmarks/surf.py [--repeat N] [--no-cold]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np
import skimage.data

from clutter_search.features import create_feature, opencv_has_surf
from clutter_search.features import surf as native_surf

SIZES = ((640, 480), (1024, 768))
THREADS = 2
PAUSE_S = 0.05


def motorcycle(size: tuple[int, int]) -> np.ndarray:
    """Grey uint8 motorcycle (left view) resized to size = (width, height)."""
    rgb = skimage.data.stereo_motorcycle()[0]
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA)


def time_extractors(extractors: dict, img: np.ndarray, repeat: int) -> dict[str, tuple[float, float, int]]:
    """Median and minimum wall time (s) and keypoint count per extractor.

    The extractors take turns (round robin) so that load from other users of
    the machine falls on all of them alike and the ratios stay fair; a short
    pause before each call keeps one extractor's idle threads off the next.
    """
    times: dict[str, list[float]] = {name: [] for name in extractors}
    counts: dict[str, int] = {}
    for _ in range(repeat):
        for name, extractor in extractors.items():
            # Let the previous extractor's worker threads (OpenCV's pool busy-waits a
            # little after each parallel loop) go idle first.
            time.sleep(PAUSE_S)
            t0 = time.perf_counter()
            kps, _ = extractor.detectAndCompute(img, None)
            times[name].append(time.perf_counter() - t0)
            counts[name] = len(kps)
    return {name: (statistics.median(ts), min(ts), counts[name]) for name, ts in times.items()}


def cold_first_call() -> float:
    """First detectAndCompute in a fresh process whose numba cache is empty (compile included)."""
    code = (
        "import time, numpy as np; t0 = time.perf_counter();"
        "from clutter_search.features.surf import SURF_create;"
        "img = np.random.default_rng(0).integers(0, 256, (120, 160), dtype=np.uint8);"
        "SURF_create().detectAndCompute(img, None); print(time.perf_counter() - t0)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--no-cold", action="store_true", help="skip the cold-compile subprocess")
    args = parser.parse_args()

    cv2.setNumThreads(THREADS)
    native_surf.set_num_threads(THREADS)

    extractors = {
        "surf (ours)": create_feature("surf").extractor,
        "surf h400 (ours)": create_feature("surf", hessianThreshold=400).extractor,
        "sift (opencv)": create_feature("sift").extractor,
        "orb (opencv)": create_feature("orb").extractor,
    }
    if opencv_has_surf():
        extractors["surf (opencv)"] = create_feature("surf-opencv").extractor
        extractors["surf h400 (opencv)"] = create_feature("surf-opencv", hessianThreshold=400).extractor

    small = motorcycle(SIZES[0])
    t0 = time.perf_counter()
    extractors["surf (ours)"].detectAndCompute(small, None)
    print(f"first call in this process (numba cache load or compile): {time.perf_counter() - t0:.2f} s")
    if not args.no_cold:
        print(f"first call in a fresh process with an empty numba cache (compile): {cold_first_call():.2f} s")

    print(f"threads: cv2 {cv2.getNumThreads()}, ours {native_surf.get_num_threads()}; "
          f"median and min of {args.repeat}, round robin; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for size in SIZES:
        img = motorcycle(size)
        results = time_extractors(extractors, img, args.repeat)
        ours_med, ours_min, _ = results["surf (ours)"]
        print(f"\n{size[0]}x{size[1]}")
        print(f"  {'extractor':<20}{'median s':>10}{'min s':>9}{'keypoints':>11}{'median/ours':>13}{'min/ours':>10}")
        for name, (med, low, n) in results.items():
            print(f"  {name:<20}{med:>10.4f}{low:>9.4f}{n:>11d}{med / ours_med:>13.2f}{low / ours_min:>10.2f}")


if __name__ == "__main__":
    main()
