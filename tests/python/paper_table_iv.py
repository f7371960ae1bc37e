"""Why `laser analyze` differs from the paper's Tables II-IV (docs/paper.md).

Standalone: needs python-control 0.10 and SciPy (both in the test venv),

    .venv/bin/python tests/python/paper_table_iv.py

and prints every figure docs/paper.md quotes. The model is the paper's
eq. (64) with Table I's values, built as `laser analyze` and
tests/python/reference.py build it; margins are `control.margin`'s (the
smallest margin, as MATLAB's `margin`), step figures `control.step_info`'s.
"""
import math

import control as ct
import numpy as np
from scipy.optimize import brentq

s = ct.tf("s")
TABLE_I = dict(A0=3.1, tau_a=0.05, Ra=1.3, La=1.4e-3, J=1.1e-5,
               kb=0.0678, kt=0.0678, b=0.0016, kg=90.0)
TUNED = (0.0375, 0.139, 0.0016, 343.64)   # "Simulation" column
HARDWARE = (0.033, 0.0495, 7.59e-4, 1.0)  # "Experiment" column
HZ = 1 / (2 * math.pi)


def plant(**change):
    """(v_c -> omega, v_c -> theta) from Table I, with `change` applied.

    tau_m and tau_e, if given, build eq. (53) from Table I's printed time
    constants instead of Ra, La, J, kt, kb.
    """
    p = dict(TABLE_I, **{k: v for k, v in change.items() if k in TABLE_I})
    amp = p["A0"] / (p["tau_a"] * s + 1)
    if "tau_m" in change:
        motor = (1 / p["kb"]) / (change["tau_m"] * (s + p["b"] / p["J"])
                                 * (change["tau_e"] * s + 1) + 1)
    else:
        motor = p["kt"] / ((p["J"] * s + p["b"]) * (p["La"] * s + p["Ra"])
                           + p["kt"] * p["kb"])
    vel = amp * motor
    return vel, vel * p["kg"] / s


def pidf(kp, ki, kd, n):
    return kp + ki / s + kd * s / (s / n + 1)


def margins(sys_):
    """(GM dB, phase crossover Hz, PM deg, gain crossover Hz), as `margin`."""
    gm, pm, wpc, wgc = ct.margin(sys_)
    return 20 * math.log10(gm), wpc * HZ, pm, wgc * HZ


def all_margins(sys_):
    """Every crossing, as MATLAB's `allmargin` lists them."""
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(sys_, returnall=True)
    return ([(20 * math.log10(g), w * HZ) for g, w in zip(gm, wpc)],
            [(p, w * HZ) for p, w in zip(pm, wgc)])


def margins_with_delay(loop, delay_s):
    """Smallest margins of loop(s) e^{-s T}, from its frequency response."""
    w = np.logspace(-1, 4.5, 20001)
    resp = np.asarray(loop(1j * w)) * np.exp(-1j * w * delay_s)

    def h(x):
        return complex(loop(1j * x)) * np.exp(-1j * x * delay_s)

    gms, pms = [], []
    for k in np.where(np.diff(np.sign(resp.imag)))[0]:
        x = brentq(lambda v: h(v).imag, w[k], w[k + 1])
        if h(x).real < 0:  # a phase crossing
            gms.append((-20 * math.log10(abs(h(x))), x * HZ))
    for k in np.where(np.diff(np.sign(np.abs(resp) - 1)))[0]:
        x = brentq(lambda v: abs(h(v)) - 1, w[k], w[k + 1])
        pms.append(((math.degrees(np.angle(h(x))) % 360) - 180, x * HZ))
    return min(gms, key=lambda g: abs(g[0])), min(pms, key=lambda p: abs(p[0]))


def step(closed):
    i = ct.step_info(closed)
    return i["RiseTime"], i["SettlingTime"], i["Overshoot"], i["Peak"]


def fmt_m(m):
    return (f"GM {m[0]:7.3f} dB at {m[1]:6.2f} Hz   "
            f"PM {m[2]:8.3f} deg at {m[3]:6.2f} Hz")


def fmt_s(st):
    return (f"rise {st[0]:.5f} s  settling {st[1]:.4f} s  "
            f"overshoot {st[2]:.3f} %  peak {st[3]:.4f}")


def main():
    vel, P = plant()
    print("== Table II, the open-loop plant (Table I values)")
    si = ct.step_info(vel)
    print(f"v_c -> omega step: rise {si['RiseTime']:.4f} s, settling "
          f"{si['SettlingTime']:.4f} s, overshoot {si['Overshoot']:.1f} %, "
          f"peak {si['Peak']:.2f}, DC gain {ct.dcgain(vel):.3f} rad/s"
          "   (paper: 0.11, 0.198, 0, 31.65)")
    t = np.linspace(0, 0.03, 30001)
    _, y = ct.impulse_response(vel, t)
    k = int(np.argmax(y))
    print(f"v_c -> omega impulse: peak {y[k]:.1f} rad/s at {t[k]:.5f} s"
          "   (paper: 585 at 0.0067)")
    print(f"Gc = 1: {fmt_m(margins(P))}"
          "   (paper: -16.9 at 14.7, -28.7 at 37.1)")

    print("\n== Tables III-IV as printed vs the open loop L = Gc P")
    paper = {TUNED: "GM 11.8, PM 120 at 15 Hz; rise 0.0119, settling 0.2, "
                    "overshoot 8.47, peak 1.08",
             HARDWARE: "GM 9.33, PM 17 at 9.55 Hz; rise 0.027, settling 0.54, "
                       "overshoot 62, peak 1.62"}
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        L = pidf(*g) * P
        print(f"{name:8s} L: {fmt_m(margins(L))}")
        print(f"{name:8s} T: {fmt_s(step(ct.feedback(L, 1)))}")
        print(f"{'':8s} paper: {paper[g]}")

    print("\n== H1: PM printed as 180 - PM (the phase of L at its crossover)")
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        L = pidf(*g) * P
        _, _, pm, fc = margins(L)
        ph = math.degrees(np.angle(complex(L(2j * math.pi * fc))))
        print(f"{name:8s} phase of L at {fc:.2f} Hz = {ph:.2f} deg, "
              f"180 - PM = {180 - pm:.2f}   (paper: {120 if g == TUNED else 17})")

    print("\n== H2: allmargin: every crossing of L")
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        gms, pms = all_margins(pidf(*g) * P)
        print(f"{name:8s} phase crossings (dB, Hz): "
              + ", ".join(f"({a:.2f}, {b:.2f})" for a, b in gms)
              + "; gain crossings (deg, Hz): "
              + ", ".join(f"({a:.2f}, {b:.2f})" for a, b in pms))

    print("\n== H3: GM read off |L| at another frequency")
    f = np.logspace(-1, 4, 200001)
    for name, g, gm in (("tuned", TUNED, 11.8), ("hardware", HARDWARE, 9.33)):
        L = pidf(*g) * P
        h = L(2j * math.pi * f)
        db = 20 * np.log10(np.abs(h))
        k = np.where(np.diff(np.sign(db + gm)))[0]
        print(f"{name:8s} |L| = -{gm} dB at {', '.join(f'{x:.2f}' for x in f[k])} Hz, "
              f"phase there {', '.join(f'{math.degrees(np.angle(x)):.1f}' for x in h[k])} deg")

    print("\n== H4: margins of another loop: a delay, the camera, the sensor gain")
    Lt = pidf(*TUNED) * P
    Lh = pidf(*HARDWARE) * P
    gm_t = lambda T: margins_with_delay(Lt, T)[0][0] - 11.8
    T1 = brentq(gm_t, 0.0, 0.005)
    (g1, f1), (p1, c1) = margins_with_delay(Lt, T1)
    print(f"tuned, delay {T1 * 1e3:.3f} ms (GM -> 11.8): GM {g1:.2f} dB at {f1:.2f} Hz, "
          f"PM {p1:.2f} deg at {c1:.2f} Hz")
    T2 = brentq(lambda T: margins_with_delay(Lh, T)[0][0] - 9.33, 0.0, 0.005)
    (g2, f2), (p2, c2) = margins_with_delay(Lh, T2)
    print(f"hardware, delay {T2 * 1e3:.3f} ms (GM -> 9.33): GM {g2:.2f} dB at {f2:.2f} Hz, "
          f"PM {p2:.2f} deg at {c2:.2f} Hz")
    (g3, f3), (p3, c3) = margins_with_delay(Lt, 1 / 30)
    print(f"tuned, one 30 fps camera frame (33.3 ms): GM {g3:.2f} dB, PM {p3:.2f} deg "
          "(unstable)")
    print(f"tuned, sensor gain d = 3.6 m in the loop: {fmt_m(margins(3.6 * Lt))}")
    k = 10 ** ((margins(Lt)[0] - 11.8) / 20)
    print(f"tuned, loop gain x{k:.3f} (GM -> 11.8): {fmt_m(margins(k * Lt))}")

    print("\n== H5: margins of the closed loop T = feedback(L, 1), i.e. margin(T)")
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        T = ct.feedback(pidf(*g) * P, 1)
        gms, pms = all_margins(T)
        print(f"{name:8s} T: {fmt_m(margins(T))}   "
              f"({len(gms)} phase, {len(pms)} gain crossing(s) besides DC)")
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        L = pidf(*g) * P
        ff = np.array([0.1])
        print(f"{name:8s} at 0.1 Hz: |L| {20 * np.log10(abs(L(2j * math.pi * ff)[0])):.1f} dB, "
              f"phase L {math.degrees(np.angle(L(2j * math.pi * ff)[0])):.1f} deg; "
              f"|T| peak {20 * np.log10(np.abs(ct.feedback(L, 1)(2j * math.pi * f)).max()):.2f} dB, "
              f"phase T at 0.1 Hz {math.degrees(np.angle(ct.feedback(L, 1)(2j * math.pi * ff)[0])):.1f} deg")
    print(f"plant    at 0.1 Hz: |P| {20 * np.log10(abs(P(0.2j * math.pi))):.1f} dB, "
          f"phase {math.degrees(np.angle(P(0.2j * math.pi))):.1f} deg")

    print("\n== H6: plant variants")
    for label, change in (("eq. (53) with tau_m 3.1 ms, tau_e 1.1 ms",
                           dict(tau_m=3.1e-3, tau_e=1.1e-3)),
                          ("b = 0 (eq. 38, no damping)", dict(b=0.0))):
        v, Pv = plant(**change)
        print(f"{label}: DC {ct.dcgain(v):.2f} rad/s; Gc = 1 {fmt_m(margins(Pv))}")
        for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
            print(f"    {name:8s} L: {fmt_m(margins(pidf(*g) * Pv))}")
    b_fit = brentq(lambda b: ct.dcgain(plant(b=b)[0]) - 31.65, 1e-3, 2e-3)
    v, Pb = plant(b=b_fit)
    t = np.linspace(0, 0.03, 30001)
    _, y = ct.impulse_response(v, t)
    k = int(np.argmax(y))
    si = ct.step_info(v)
    print(f"b = {b_fit:.6f} (DC gain 31.65 rad/s, Table II's peak): "
          f"rise {si['RiseTime']:.4f} s, settling {si['SettlingTime']:.4f} s, "
          f"impulse {y[k]:.1f} rad/s at {t[k]:.4f} s")
    print(f"    Gc = 1   : {fmt_m(margins(Pb))}")
    for name, g in (("tuned", TUNED), ("hardware", HARDWARE)):
        L = pidf(*g) * Pb
        T = ct.feedback(L, 1)
        print(f"    {name:8s} L: {fmt_m(margins(L))}")
        print(f"    {name:8s} margin(T): {fmt_m(margins(T))}")
        print(f"    {name:8s} T: {fmt_s(step(T))}")

    print("\n== H7: rounding of the printed gains (tuned set)")
    for kd in (0.00155, 0.0016, 0.00165):
        g = (TUNED[0], TUNED[1], kd, TUNED[3])
        T = ct.feedback(pidf(*g) * P, 1)
        print(f"Kd {kd:.5f}: margin(T) {fmt_m(margins(T))}; {fmt_s(step(T))}")
    spread = []
    for kp in (0.03745, 0.03755):
        for ki in (0.1385, 0.1395):
            T = ct.feedback(pidf(kp, ki, TUNED[2], TUNED[3]) * P, 1)
            spread.append(margins(T)[2])
    print(f"Kp, Ki over their rounding intervals: PM of T {min(spread):.2f} - "
          f"{max(spread):.2f} deg")

    def pm_t(kd, p=Pb):
        return margins(ct.feedback(pidf(TUNED[0], TUNED[1], kd, TUNED[3]) * p, 1))[2]

    kd_fit = brentq(lambda kd: pm_t(kd) - 120.0, 0.0015, 0.0018)
    T = ct.feedback(pidf(TUNED[0], TUNED[1], kd_fit, TUNED[3]) * Pb, 1)
    print(f"b = {b_fit:.6f} and Kd = {kd_fit:.6f} (PM of T -> 120): "
          f"margin(T) {fmt_m(margins(T))}")
    print(f"    {fmt_s(step(T))}")

    print("\n== Settling time of the tuned loop (printed 0.2 s)")
    T = ct.feedback(pidf(*TUNED) * P, 1)
    t = np.linspace(0, 1.5, 150001)
    _, y = ct.step_response(T, t)
    for tt in (0.1, 0.2, 0.237):
        print(f"y({tt}) = {np.interp(tt, t, y):.4f}")
    for band in (0.02, 0.0234, 0.025):
        out = np.where(np.abs(y - 1) > band)[0]
        print(f"settling time, {band * 100:.2f} % band: {t[out[-1] + 1]:.4f} s")
    print("closed-loop poles:", ", ".join(f"{z:.2f}" for z in T.poles()))
    print("closed-loop zeros:", ", ".join(f"{z:.2f}" for z in T.zeros()))


if __name__ == "__main__":
    main()
