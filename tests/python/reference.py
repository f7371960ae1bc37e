"""python-control reference for `laser analyze`.

Reads a JSON list of cases on stdin, each {"plant": {...PlantParams keys...},
"gains": {"kp","ki","kd","n"}}, and writes for each the figures python-control
0.10 gives, in the shape of `laser analyze --json` (null where python-control
finds no crossing or the loop is unstable), with `control.disk_margins` of
stable loops for skews 0, 1 and -1 on a log grid.
"""
import json
import math
import sys

import control as ct
import numpy as np


def finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def step(sys_):
    info = ct.step_info(sys_)
    return {
        "rise_time_s": finite(info["RiseTime"]),
        "settling_time_s": finite(info["SettlingTime"]),
        "overshoot_pct": finite(info["Overshoot"]),
        "peak": finite(info["Peak"]),
        "peak_time_s": finite(info["PeakTime"]),
        "steady_state": finite(info["SteadyStateValue"]),
    }


def margins(loop):
    gm, pm, wpc, wgc = ct.margin(loop)
    gm_db = 20 * math.log10(gm) if gm > 0 and math.isfinite(gm) else None
    return {
        "gain_margin_db": gm_db,
        "phase_crossover_hz": finite(wpc / (2 * math.pi)) if gm_db is not None else None,
        "phase_margin_deg": finite(pm),
        "gain_crossover_hz": finite(wgc / (2 * math.pi)),
    }


def impulse_peak(sys_):
    # The continuous-time peak: a dense grid over python-control's own window.
    t, _ = ct.impulse_response(sys_)
    t = np.linspace(0, t[-1], 400001)
    t, y = ct.impulse_response(sys_, t)
    i = int(np.argmax(np.abs(y)))
    return {"peak": float(abs(y[i])), "peak_time_s": float(t[i])}


# The grid python-control's disk margins are read on: ours are exact, so
# they agree to this grid's resolution (and are never larger).
DISK_OMEGA = np.logspace(-4, 6, 10001)


def disk(loop, skew):
    dm, dgm, dpm = ct.disk_margins(loop, DISK_OMEGA, skew=skew)
    return {"alpha": finite(dm), "gain_margin_db": finite(dgm), "phase_margin_deg": finite(dpm)}


def case(c):
    p, g = c["plant"], c["gains"]
    s = ct.tf("s")
    amp = p["amp_gain"] / (p["amp_tau_s"] * s + 1)
    motor = p["kt_nm_per_a"] / (
        (p["j_kg_m2"] * s + p["b_nm_s_per_rad"]) * (p["la_h"] * s + p["ra_ohm"])
        + p["kt_nm_per_a"] * p["kb_v_s_per_rad"]
    )
    vel = amp * motor
    plant = vel * p["gear_ratio"] / s
    kp, ki, kd, n = g["kp"], g["ki"], g["kd"], g["n"]
    gc = kp + kd * s / (s / n + 1)
    if ki != 0:
        gc = gc + ki / s
    loop = gc * plant
    cl = ct.feedback(loop, 1)
    poles = cl.poles()
    stable = bool(np.all(poles.real < 0))
    return {
        "plant": {
            "velocity_step": step(vel),
            "velocity_impulse": impulse_peak(vel),
            "open_loop_margins": margins(plant),
        },
        "closed_loop": {
            "stable": stable,
            "poles": [[float(z.real), float(z.imag)] for z in poles],
            "margins": margins(loop),
            "step": step(cl) if stable else None,
            "disk_margin": {str(k): disk(loop, k) for k in (0.0, 1.0, -1.0)} if stable else None,
        },
    }


if __name__ == "__main__":
    cases = json.load(sys.stdin)
    json.dump([case(c) for c in cases], sys.stdout)
