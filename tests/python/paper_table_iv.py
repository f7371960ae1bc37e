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


def exact_rise(closed):
    """10-90 % rise time on a dense grid (step_info's is read off samples)."""
    t = np.linspace(0, 0.2, 200001)
    _, y = ct.step_response(closed, t)
    return t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]


def impulse_peak(vel):
    t = np.linspace(0, 0.03, 30001)
    _, y = ct.impulse_response(vel, t)
    k = int(np.argmax(y))
    return y[k], t[k]


def table_ii(label, vel, P):
    si = ct.step_info(vel)
    peak, tpk = impulse_peak(vel)
    print(f"{label}: step rise {si['RiseTime']:.4f} s, settling "
          f"{si['SettlingTime']:.4f} s, overshoot {si['Overshoot']:.1f} %, "
          f"peak {si['Peak']:.2f}, final value {ct.dcgain(vel):.2f} rad/s; "
          f"impulse peak {peak:.1f} rad/s at {tpk:.5f} s")
    print(f"    Gc = 1: {fmt_m(margins(P))}")


def main():
    vel, P = plant()
    b_fit = brentq(lambda b: ct.dcgain(plant(b=b)[0]) - 31.65, 1e-3, 2e-3)
    vel_b, Pb = plant(b=b_fit)
    both = (("tuned", TUNED), ("hardware", HARDWARE))

    print("== 1. Table II, the open-loop plant")
    print("paper: step rise 0.11 s, settling 0.198 s, overshoot 0, peak 31.65 "
          "rad/s; impulse 585 rad/s at 0.0067 s")
    print("    Gc = 1: GM -16.9 dB at 14.7 Hz, PM -28.7 deg at 37.1 Hz")
    table_ii("Table I", vel, P)
    table_ii(f"b = {b_fit:.6f} (final value 31.65)", vel_b, Pb)
    print(f"    margin(feedback(P, 1)) for comparison: {fmt_m(margins(ct.feedback(P, 1)))}")

    print("\n== 2. Tables III-IV: the loop L = Gc P and the closed loop T = L/(1+L)")
    print("paper, tuned   : GM 11.8 dB, PM 120 deg, crossover 15 Hz; rise 0.0119 s, "
          "settling 0.2 s, overshoot 8.47 %, peak 1.08")
    print("paper, hardware: GM 9.33 dB, PM 17 deg, crossover 9.55 Hz; rise 0.027 s, "
          "settling 0.54 s, overshoot 62 %, peak 1.62")
    for plabel, p in (("Table I", P), (f"b = {b_fit:.6f}", Pb)):
        print(f"-- plant: {plabel}")
        for name, g in both:
            L = pidf(*g) * p
            T = ct.feedback(L, 1)
            print(f"{name:8s} margin(L): {fmt_m(margins(L))}")
            print(f"{name:8s} margin(T): {fmt_m(margins(T))}")
            print(f"{name:8s} step of T: {fmt_s(step(T))}")
        _, _, pm, fc = margins(pidf(*TUNED) * p)
        print(f"tuned    delay margin of L: {math.radians(pm) / (2 * math.pi * fc) * 1e3:.2f} ms")

    print("\n== 3. margin(T) against margin(L), the same phase crossover")
    for name, g in both:
        L = pidf(*g) * P
        gm_l = 10 ** (margins(L)[0] / 20)
        print(f"{name:8s} GM of T = 20 log10(GM of L - 1) = "
              f"{20 * math.log10(gm_l - 1):.3f} dB")
    print("with PM of L = 60 deg, |1 + L| = 2 sin(30 deg) = 1 at the crossover: "
          "T crosses 0 dB there too, at phase -60 deg, so PM of T = 120 deg")

    print("\n== 4. Kd within its printed rounding (0.0016 = 0.00155..0.00165)")
    for kd in (0.00155, 0.0016, 0.00165):
        T = ct.feedback(pidf(TUNED[0], TUNED[1], kd, TUNED[3]) * P, 1)
        print(f"Kd {kd:.5f}, Table I: margin(T) {fmt_m(margins(T))}; "
              f"overshoot {step(T)[2]:.3f} %")
    rounded = [pidf(kp, ki, TUNED[2], TUNED[3]) * P
               for kp in (0.03745, 0.03755) for ki in (0.1385, 0.1395)]
    pm_t = [margins(ct.feedback(L, 1))[2] for L in rounded]
    pm_l = [margins(L)[2] for L in rounded]
    print(f"Kp, Ki over their rounding intervals: PM of T {min(pm_t):.2f} - "
          f"{max(pm_t):.2f} deg, PM of L {min(pm_l):.2f} - {max(pm_l):.2f} deg")

    def pm_l(kd):
        return margins(pidf(TUNED[0], TUNED[1], kd, TUNED[3]) * Pb)[2]

    kd_fit = brentq(lambda kd: pm_l(kd) - 60.0, 0.0015, 0.0018)
    L = pidf(TUNED[0], TUNED[1], kd_fit, TUNED[3]) * Pb
    T = ct.feedback(L, 1)
    print(f"b = {b_fit:.6f}, Kd = {kd_fit:.6f} (PM of L = 60 deg, pidtune's target):")
    print(f"    margin(L): {fmt_m(margins(L))}")
    print(f"    margin(T): {fmt_m(margins(T))}")
    print(f"    step of T: {fmt_s(step(T))}; rise on a dense grid {exact_rise(T):.5f} s")
    print(f"Table I, Kd = 0.0016: rise on a dense grid "
          f"{exact_rise(ct.feedback(pidf(*TUNED) * P, 1)):.5f} s")

    print("\n== 5. Figs. 17 and 23 (phase axis 0 to -360 deg, magnitude axis top 50 dB)")
    w01 = 0.2j * math.pi
    f = np.logspace(-1, 4, 50001)
    for name, g in both:
        L = pidf(*g) * P
        T = ct.feedback(L, 1)
        ph_l = np.degrees(np.unwrap(np.angle(L(2j * math.pi * f))))
        print(f"{name:8s} L: {20 * math.log10(abs(L(w01))):.1f} dB and "
              f"{math.degrees(np.angle(L(w01))):.1f} deg at 0.1 Hz, phase at most "
              f"{ph_l.max():.1f} deg;  T: at most "
              f"{20 * np.log10(np.abs(T(2j * math.pi * f)).max()):.2f} dB, "
              f"{math.degrees(np.angle(T(w01))):.1f} deg at 0.1 Hz")
    print(f"plant (Fig. 15, axes 100 dB / -90 deg): {20 * math.log10(abs(P(w01))):.1f} dB, "
          f"{math.degrees(np.angle(P(w01))):.1f} deg at 0.1 Hz")

    print("\n== 6. Other explanations, tested")
    for name, g in both:
        L = pidf(*g) * P
        _, _, pm, fc = margins(L)
        print(f"{name:8s} 180 - PM of L = {180 - pm:.2f} deg  (paper: "
              f"{120 if g == TUNED else 17})")
    for name, g in both:
        gms, pms = all_margins(pidf(*g) * P)
        print(f"{name:8s} allmargin(L): phase crossings (dB, Hz) "
              + ", ".join(f"({a:.2f}, {b:.2f})" for a, b in gms)
              + "; gain crossings (deg, Hz) "
              + ", ".join(f"({a:.2f}, {b:.2f})" for a, b in pms))
    for name, g, gm in (("tuned", TUNED, 11.8), ("hardware", HARDWARE, 9.33)):
        h = pidf(*g)(2j * math.pi * f) * P(2j * math.pi * f)
        k = np.where(np.diff(np.sign(20 * np.log10(np.abs(h)) + gm)))[0]
        print(f"{name:8s} |L| = -{gm} dB at {', '.join(f'{x:.2f}' for x in f[k])} Hz")
    Lt, Lh = pidf(*TUNED) * P, pidf(*HARDWARE) * P
    for name, L, gm in (("tuned", Lt, 11.8), ("hardware", Lh, 9.33)):
        d = brentq(lambda T: margins_with_delay(L, T)[0][0] - gm, 0.0, 0.005)
        (g1, f1), (p1, c1) = margins_with_delay(L, d)
        print(f"{name:8s} with a {d * 1e3:.3f} ms delay (GM -> {gm}): GM {g1:.2f} dB "
              f"at {f1:.2f} Hz, PM {p1:.2f} deg at {c1:.2f} Hz")
    (g3, _), (p3, _) = margins_with_delay(Lt, 1 / 30)
    print(f"tuned    with one 30 fps camera frame (33.3 ms): GM {g3:.2f} dB, "
          f"PM {p3:.2f} deg: unstable")
    print(f"tuned    with the sensor's d = 3.6 m in the loop: {fmt_m(margins(3.6 * Lt))}")
    k = 10 ** ((margins(Lt)[0] - 11.8) / 20)
    print(f"tuned    loop gain x {k:.3f} (GM -> 11.8): {fmt_m(margins(k * Lt))}")
    for label, change in (("eq. (53), tau_m 3.1 ms, tau_e 1.1 ms",
                           dict(tau_m=3.1e-3, tau_e=1.1e-3)),
                          ("b = 0 (eq. 38)", dict(b=0.0))):
        v, Pv = plant(**change)
        print(f"{label}: final value {ct.dcgain(v):.2f} rad/s, Gc = 1 "
              f"{fmt_m(margins(Pv))}")
        for name, g in both:
            print(f"    {name:8s} margin(L): {fmt_m(margins(pidf(*g) * Pv))}")
    print("final value 31.65 rad/s by one other Table I parameter:")
    for name in ("A0", "kb", "Ra", "kt"):
        x0 = TABLE_I[name]
        x = brentq(lambda v: ct.dcgain(plant(**{name: v})[0]) - 31.65,
                   0.8 * x0, 1.2 * x0)
        _, Pv = plant(**{name: x})
        mt = margins(ct.feedback(pidf(*HARDWARE) * Pv, 1))
        print(f"    {name} {(x / x0 - 1) * 100:+.2f} %: Gc = 1 phase crossover "
              f"{margins(Pv)[1]:.2f} Hz; hardware margin(T) {fmt_m(mt)}")

    print("\n== 7. Settling time of the tuned loop (printed 0.2 s)")
    T = ct.feedback(pidf(*TUNED) * P, 1)
    t = np.linspace(0, 1.5, 150001)
    _, y = ct.step_response(T, t)
    print(", ".join(f"y({tt}) = {np.interp(tt, t, y):.4f}" for tt in (0.1, 0.2, 0.237)))
    for band in (0.02, 0.0234, 0.025):
        out = np.where(np.abs(y - 1) > band)[0]
        print(f"settling time, {band * 100:.2f} % band: {t[out[-1] + 1]:.4f} s")
    print("slowest closed-loop pole", f"{min(T.poles(), key=abs).real:.3f}",
          "and zero", f"{min(T.zeros(), key=abs).real:.3f}", "rad/s")


if __name__ == "__main__":
    main()
