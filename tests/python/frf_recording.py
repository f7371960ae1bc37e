"""Writes a recording of an aim excitation on a simulated gimbal, as
`laser record` would hold it: `twin/info`, `twin/excite`, `twin/state`
(200 Hz) and `hw/amp/yaw` (1 kHz) of a unit `syn`.

The gimbal is the paper's yaw plant (Table I) under the paper's tuned PIDF,
run at 1 kHz as `Pidf::update` runs it, on the encoder's angle; the plant
is integrated exactly (zero-order hold, `expm`) on 10 sub-steps. The aim
point carries a multisine (odd harmonics of 0.5 Hz up to 20 Hz, four
measured periods after one settling period) or a 10 s logarithmic chirp
from 0.5 to 20 Hz. `--torque-dist T` adds a torque on the motor: a 3.3 Hz
sine of amplitude T N m and white noise of 0.3 T per sub-step (vibration
of the base); `--enc-noise E` white noise of E rad on the encoder's angle;
`--aim-wander-ms W` a gimbal that follows the aim point late by 0 to W ms,
the lag wandering smoothly with a period of 1.3 s (a hardware clock that
is not the twin's plus a constant).

usage: frf_recording.py -o OUT.mcap [--signal multisine|chirp] [--torque-dist T]
       [--enc-noise E] [--aim-wander-ms W]
"""

import argparse
import json

import numpy as np
from mcap.writer import Writer
from scipy.linalg import expm

PLANT = dict(A0=3.1, ta=0.05, Ra=1.3, La=1.4e-3, J=1.1e-5, kb=0.0678, kt=0.0678, b=0.0016, kg=90.0)
GAINS = dict(kp=0.0375, ki=0.139, kd=0.0016, n=343.64)
PLANT_TOML = {
    "amp_gain": 3.1, "amp_tau_s": 0.05, "ra_ohm": 1.3, "la_h": 0.0014, "j_kg_m2": 1.1e-05,
    "kb_v_s_per_rad": 0.0678, "kt_nm_per_a": 0.0678, "b_nm_s_per_rad": 0.0016, "gear_ratio": 90.0,
}
INFO = {
    "unit": "syn", "version": "0.1.0", "mode": "running", "t_s": 0.0, "state_rate_hz": 200.0,
    "delay_ms": 0.0,
    "timing": {"profile": "paper", "plant_dt_s": 0.0001, "controller_every": 1, "camera_every": 1,
               "camera_latency_steps": 0, "quantise": False, "noise_px": 0.0, "seed": 0},
    "config": {
        "screen": {"size_cm": 30.3, "resolution_px": 480.0, "distance_m": 3.6},
        "yaw": {"plant": PLANT_TOML, "gains": GAINS},
        "pitch": {"plant": PLANT_TOML, "gains": GAINS},
        "sim": {"profile": "paper", "plant_rate_hz": None, "controller_rate_hz": None,
                "camera_rate_hz": None, "camera_latency_ms": None, "quantise": None,
                "noise_px": None, "seed": None},
    },
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", required=True)
    ap.add_argument("--signal", default="multisine", choices=["multisine", "chirp"])
    ap.add_argument("--torque-dist", type=float, default=0.0)
    ap.add_argument("--enc-noise", type=float, default=0.0)
    ap.add_argument("--aim-wander-ms", type=float, default=0.0)
    a = ap.parse_args()
    p = PLANT
    kp, ki, kd, n_filter = GAINS["kp"], GAINS["ki"], GAINS["kd"], GAINS["n"]
    # x = [amplifier voltage, current, motor speed, motor angle]
    A = np.array([
        [-1 / p["ta"], 0, 0, 0],
        [1 / p["La"], -p["Ra"] / p["La"], -p["kb"] / p["La"], 0],
        [0, p["kt"] / p["J"], -p["b"] / p["J"], 0],
        [0, 0, 1, 0],
    ])
    B = np.array([p["A0"] / p["ta"], 0, 0, 0])
    Bt = np.array([0, 0, 1 / p["J"], 0])
    fs = 1000.0
    T = 1 / fs
    sub = 10
    M = np.zeros((6, 6))
    M[:4, :4] = A
    M[:4, 4] = B
    M[:4, 5] = Bt
    E = expm(M * (T / sub))
    Ad, Bd, Btd = E[:4, :4], E[:4, 4], E[:4, 5]
    lo, hi = 0.5, 20.0
    periods = 4
    period = 1 / lo
    start = 1.0
    settle = period
    end = start + settle + periods * period
    ks = np.arange(1, int(hi / lo) + 1, 2)
    ph = np.random.default_rng(3).uniform(0, 2 * np.pi, len(ks))

    def r_cm(t: float) -> float:
        if t < start or t > end:
            return 0.0
        u = t - start
        if a.signal == "multisine":
            return 0.3 * np.sum(np.cos(2 * np.pi * lo * ks * u + ph)) / np.sqrt(len(ks))
        d = end - start
        k = np.log(hi / lo) / d
        return 0.5 * np.sin(2 * np.pi * lo * (np.exp(k * u) - 1) / k)

    n = int((end + 1.0) * fs)
    x = np.zeros(4)
    integ = high = last_e = 0.0
    xf = n_filter * T
    decay = np.exp(-xf)
    pas = -np.expm1(-xf) / xf
    amp, states = [], []
    noise = np.random.default_rng(5)
    for k in range(n):
        t = k * T
        rc = r_cm(t)
        lag_s = a.aim_wander_ms * 1e-3 * 0.5 * (1 - np.cos(2 * np.pi * t / 1.3))
        followed = r_cm(t - lag_s) if a.aim_wander_ms else rc
        rref = np.arctan(followed / 100 / 3.6)
        # Drawn at every step, so that the torque's noise is the same with
        # or without the encoder's.
        th = p["kg"] * x[3] + a.enc_noise * noise.standard_normal()
        e = rref - th
        nh = decay * high + pas * (e - last_e)
        vc = kp * e + integ + kd * n_filter * nh
        high = nh
        integ += ki * T * e
        last_e = e
        amp.append((t, dict(t_s=1000.0 + t, v_cmd=float(vc), v_out=float(x[0]),
                            current_a=float(x[1]), omega_rad_s=float(x[2]))))
        if k % 5 == 0:
            dot = 15.15 + 100 * 3.6 * np.tan(p["kg"] * x[3])
            aim = 15.15 + rc
            yaw = dict(aim_cm=aim, aim_px=aim * 480 / 30.3, measured_cm=dot,
                       measured_px=dot * 480 / 30.3, dot_cm=dot, error_cm=aim - dot,
                       error_px=(aim - dot) * 480 / 30.3, theta_rad=float(p["kg"] * x[3]),
                       omega_rad_s=float(x[2]), v_c=float(vc), v_pwm=float(x[0]),
                       current_a=float(x[1]), saturated=False, on_screen=True)
            if start <= t <= end:
                yaw["excite"] = float(rc)
            pitch = dict(aim_cm=15.15, aim_px=240.0, measured_cm=15.15, measured_px=240.0,
                         dot_cm=15.15, error_cm=0.0, error_px=0.0, theta_rad=0.0,
                         omega_rad_s=0.0, v_c=0.0, v_pwm=0.0, current_a=0.0, saturated=False,
                         on_screen=True)
            states.append((t, dict(seq=k // 5, mode="running", t_s=t, step=k, yaw=yaw, pitch=pitch)))
        tq = a.torque_dist * np.sin(2 * np.pi * 3.3 * t)
        for _ in range(sub):
            w = tq + (a.torque_dist * 0.3 * noise.standard_normal() if a.torque_dist else 0.0)
            x = Ad @ x + Bd * vc + Btd * w
    multisine = a.signal == "multisine"
    spec = dict(signal=a.signal, band_hz=[lo, hi], amplitude_cm=1.0, periods=periods,
                duration_s=None if multisine else end - start, seed=1)
    exc = dict(seq=1, active=False, axis="yaw", inject="aim", spec=spec, amplitude_v=None,
               start_s=start, end_s=end, period_s=period if multisine else None,
               settle_s=settle if multisine else 0.0, lines_hz=[float(lo * k) for k in ks],
               ended_by="finished")
    base = 1_800_000_000_000_000_000
    with open(a.o, "wb") as f:
        w = Writer(f)
        w.start()
        chs = {}
        for topic in ["twin/info", "twin/excite", "twin/state", "hw/amp/yaw"]:
            sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
            chs[topic] = w.register_channel(topic="laser/syn/" + topic, message_encoding="json",
                                            schema_id=sid)
        msgs = [(base, chs["twin/info"], json.dumps(INFO).encode())]
        msgs.append((base + int(start * 1e9), chs["twin/excite"],
                     json.dumps(dict(exc, active=True, ended_by=None)).encode()))
        msgs.append((base + int(end * 1e9) + 1000, chs["twin/excite"], json.dumps(exc).encode()))
        for t, s in states:
            msgs.append((base + int((t + 0.001) * 1e9), chs["twin/state"], json.dumps(s).encode()))
        for t, s in amp:
            msgs.append((base + int((t + 0.001) * 1e9), chs["hw/amp/yaw"], json.dumps(s).encode()))
        msgs.sort(key=lambda m: m[0])
        for i, (log, c, d) in enumerate(msgs):
            w.add_message(channel_id=c, log_time=log, publish_time=log, data=d, sequence=i)
        w.finish()


if __name__ == "__main__":
    main()
