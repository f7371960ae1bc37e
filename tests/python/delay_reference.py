"""python-control reference for the stability of the paper's loop with a delay.

Reads a JSON list of cases on stdin, each {"plant": {...PlantParams keys...},
"gains": {"kp","ki","kd","n"}, "delay_s": T}, and writes for each the number
of closed-loop poles in the right half-plane of `L(s) pade(T)` with unity
feedback, for two Pade orders (they should agree; where they do not, the
case is too close to a stability switch, or needs a higher order), and the
phase crossings of that loop (frequency in Hz, gain margin in dB) that
python-control's `stability_margins(returnall=True)` finds.

    .venv/bin/python tests/python/delay_reference.py < cases.json
"""
import json
import math
import sys

import control as ct
import numpy as np


def loop(p, g):
    s = ct.tf("s")
    amp = p["amp_gain"] / (p["amp_tau_s"] * s + 1)
    motor = p["kt_nm_per_a"] / (
        (p["j_kg_m2"] * s + p["b_nm_s_per_rad"]) * (p["la_h"] * s + p["ra_ohm"])
        + p["kt_nm_per_a"] * p["kb_v_s_per_rad"]
    )
    plant = amp * motor * p["gear_ratio"] / s
    kp, ki, kd, n = g["kp"], g["ki"], g["kd"], g["n"]
    gc = kp + kd * s / (s / n + 1)
    if ki != 0:
        gc = gc + ki / s
    return gc * plant


def unstable_poles(l, delay_s, order):
    if delay_s == 0:
        d = l
    else:
        num, den = ct.pade(delay_s, order)
        d = l * ct.tf(num, den)
    cl = ct.feedback(d, 1)
    return int(np.sum(cl.poles().real > 0))


def case(c):
    l = loop(c["plant"], c["gains"])
    t = c["delay_s"]
    wc = ct.stability_margins(l, returnall=True)[3]
    wc_max = float(np.max(wc)) if len(wc) else 1.0
    # Order: the delay's phase at the fastest gain crossover, with room.
    n1 = int(min(30, max(8, math.ceil(2 * wc_max * t) + 6)))
    n2 = min(34, n1 + 4)
    out = {"unstable_poles_pade": [unstable_poles(l, t, n1), unstable_poles(l, t, n2)],
           "orders": [n1, n2]}
    if t > 0:
        num, den = ct.pade(t, n2)
        try:
            gm, pm, sm, wpc, wgc, wms = ct.stability_margins(
                l * ct.tf(num, den), returnall=True)
            out["gain"] = [{"hz": float(w) / (2 * math.pi), "db": 20 * math.log10(float(g))}
                           for g, w in sorted(zip(gm, wpc), key=lambda x: x[1]) if g > 0]
        except np.linalg.LinAlgError:
            # The polynomial test of a high-order Pade loop overflows.
            out["gain"] = None
    return out


def main():
    cases = json.load(sys.stdin)
    json.dump([case(c) for c in cases], sys.stdout)


if __name__ == "__main__":
    main()
