"""Opens a page in headless Chromium and says what the browser saw.

    browser_check.py PAGE.html SHOT.png [--width W] [--height H]

Prints one JSON object: `console` (the page's console messages, errors
included), `requests` (every URL the page asked for besides itself:
Chromium's own background traffic, which has no page origin, is left
out), `inked` (the share of the screenshot's pixels that are not white)
and `exit` (Chromium's exit status). Exits 2 when there is no Chromium.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import cv2
import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("page")
    ap.add_argument("shot")
    ap.add_argument("--width", type=int, default=1200)
    ap.add_argument("--height", type=int, default=2400)
    a = ap.parse_args()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("no chromium on PATH (tests/setup.sh installs Debian's `chromium`)")
        return 2
    page = os.path.abspath(a.page)
    url = "file://" + page
    with tempfile.TemporaryDirectory() as tmp:
        netlog = os.path.join(tmp, "net.json")
        run = subprocess.run(
            [
                browser,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--no-first-run",
                f"--user-data-dir={tmp}/profile",
                "--enable-logging=stderr",
                "--v=0",
                f"--log-net-log={netlog}",
                f"--window-size={a.width},{a.height}",
                f"--screenshot={os.path.abspath(a.shot)}",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=180,
        )
        console = [
            line.split("CONSOLE", 1)[1]
            for line in run.stderr.splitlines()
            if ":CONSOLE" in line
        ]
        requests = set()
        try:
            with open(netlog) as f:
                events = json.load(f).get("events", [])
        except (OSError, ValueError):
            events = []
        for e in events:
            p = e.get("params", {})
            # The page's own requests carry its (opaque, file) origin;
            # the browser's background ones "not an origin".
            if "url" in p and p.get("initiator", "not an origin") != "not an origin":
                if p["url"] != url:
                    requests.add(p["url"])
    img = cv2.imread(a.shot)
    inked = 0.0
    if img is not None:
        inked = float(np.mean(np.any(img < 245, axis=2)))
    print(
        json.dumps(
            {
                "console": console,
                "requests": sorted(requests),
                "inked": inked,
                "exit": run.returncode,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
