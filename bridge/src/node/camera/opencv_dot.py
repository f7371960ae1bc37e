"""The laser dot by OpenCV's threshold and moments, the anchor for
`laser camera`'s blob analysis: per frame of a folder (PNG or JPEG, name
order), the red chroma (red over the larger of green and blue) thresholded
at 30 DN, the largest connected component dilated by 3 px to take
in the white core, and the centroid of the red channel's excess over its
median in a ring around the component, within it (cv2.moments). Prints one JSON line a frame
({"frame", "found", "x_img", "y_img"}) and then the time per frame:
{"decode_detect_ms", "detect_ms"}, each the median of ROUNDS passes over
the folder (1 by default). `laser bench --only camera` runs it beside its
own pipeline on the same frames.

Usage: opencv_dot.py DIR [ROUNDS]
"""

import json
import os
import sys
import time

import cv2
import numpy as np

# The red chroma a dot's ring has and a screen, a wall or JPEG's ringing
# does not, DN.
THRESHOLD = 30


def detect(img):
    b, g, r = cv2.split(img)
    chroma = cv2.subtract(r, cv2.max(g, b))
    _, mask = cv2.threshold(chroma, THRESHOLD, 255, cv2.THRESH_BINARY)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    blob = (labels == largest).astype(np.uint8)
    blob = cv2.dilate(blob, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
    # The background: the red channel's median in a ring around it.
    ring = cv2.dilate(blob, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15))) - blob
    background = float(np.median(r[ring > 0])) if ring.any() else 0.0
    excess = np.clip(r.astype(np.float32) - background, 0, None)
    m = cv2.moments(excess * blob)
    if m["m00"] <= 0:
        return None
    return m["m10"] / m["m00"], m["m01"] / m["m00"]


def main():
    folder = sys.argv[1]
    names = sorted(
        f for f in os.listdir(folder) if f.lower().endswith((".png", ".jpg", ".jpeg"))
    )
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    blobs = [np.fromfile(os.path.join(folder, f), dtype=np.uint8) for f in names]
    both, alone = [], []
    for _ in range(max(rounds, 1)):
        t0 = time.perf_counter()
        images = [cv2.imdecode(b, cv2.IMREAD_COLOR) for b in blobs]
        found = [detect(img) for img in images]
        both.append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        for img in images:
            detect(img)
        alone.append(time.perf_counter() - t1)
    both = sorted(both)[len(both) // 2]
    alone = sorted(alone)[len(alone) // 2]
    for i, dot in enumerate(found):
        line = {"frame": i, "found": dot is not None}
        if dot is not None:
            line["x_img"], line["y_img"] = dot
        print(json.dumps(line))
    print(
        json.dumps(
            {
                "decode_detect_ms": 1e3 * both / len(images),
                "detect_ms": 1e3 * alone / len(images),
            }
        )
    )


if __name__ == "__main__":
    main()
