"""`python -m robot_piper.bench`: 200 Hz control-loop period jitter against the simulated arm, and IK solve time.

The loop is what a policy runner does each tick: read the latest state (non-blocking), compute a target (a slow sine
on every joint), send it through the safety layer. Jitter = actual tick period - nominal period.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time

import numpy as np
from tqdm import tqdm

from .configs import BenchConfig
from .kinematics import PiperKinematics
from .safety import SafetyConfig, SafetyError
from .session import ArmConfig, ArmSession


def control_loop(cfg: BenchConfig) -> dict[str, float]:
    period = 1.0 / cfg.rate_hz
    n = int(cfg.duration_s * cfg.rate_hz)
    arm_cfg = ArmConfig(robot="piper-sim", safety=SafetyConfig(speed_pct=100, max_speed_rad_s=2.0))
    starts = np.empty(n)
    send_s = np.empty(n)
    errors = np.empty(n)
    refused = 0
    with ArmSession(arm_cfg) as session:
        arm, driver = session.arm, session.driver
        q0 = arm.enable()
        center = q0 + np.array([0.0, 0.6, -0.6, 0.0, 0.0, 0.0])
        t0 = next_t = time.perf_counter()
        for i in tqdm(range(n), desc=f"control loop {cfg.rate_hz:.0f} Hz", unit="tick", mininterval=0.5):
            starts[i] = time.perf_counter()
            snap = driver.snapshot()
            phase = 2 * math.pi * 0.2 * (starts[i] - t0)
            target = center + 0.3 * math.sin(phase) * np.array([1.0, 0.5, 0.5, 1.0, 1.0, 1.0])
            try:
                arm.move_joints(target)
            except SafetyError:  # stale feedback on an overloaded host: the arm is held, the loop goes on
                refused += 1
            send_s[i] = time.perf_counter() - starts[i]
            errors[i] = float(np.max(np.abs(snap.q_rad - arm.last_target_rad)))
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    jitter_ms = np.abs(np.diff(starts) - period) * 1000
    return {
        "ticks": n,
        "refused_ticks": refused,
        "gil_switch_interval_ms": sys.getswitchinterval() * 1000,
        "period_mean_ms": float(np.mean(np.diff(starts)) * 1000),
        "jitter_p50_ms": float(np.percentile(jitter_ms, 50)),
        "jitter_p99_ms": float(np.percentile(jitter_ms, 99)),
        "jitter_max_ms": float(jitter_ms.max()),
        "send_p50_ms": float(np.percentile(send_s, 50) * 1000),
        "send_p99_ms": float(np.percentile(send_s, 99) * 1000),
        "tracking_err_p99_deg": float(np.degrees(np.percentile(errors[n // 10 :], 99))),
    }


def ik_timing(cfg: BenchConfig) -> dict[str, float]:
    kin = PiperKinematics()
    rng = np.random.default_rng(cfg.seed)
    lo, hi = kin.config.limits.lower(), kin.config.limits.upper()
    home = np.array([0.0, 1.0, -1.0, 0.0, 0.3, 0.0])
    out = {}
    for name, noise in (("warm", 0.05), ("cold", None)):
        times, ok = [], 0
        for _ in tqdm(range(cfg.ik_poses), desc=f"IK {name} start", unit="pose", mininterval=0.5):
            q = rng.uniform(0.8 * lo, 0.8 * hi)
            T = kin.fk(q)
            seed = home if noise is None else q + rng.normal(0.0, noise, 6)
            t = time.perf_counter()
            r = kin.ik(T, seed)
            times.append(time.perf_counter() - t)
            ok += r.reachable
        out[f"ik_{name}_p50_ms"] = float(np.percentile(times, 50) * 1000)
        out[f"ik_{name}_p99_ms"] = float(np.percentile(times, 99) * 1000)
        out[f"ik_{name}_success"] = ok / cfg.ik_poses
    return out


def bench(cfg: BenchConfig) -> None:
    results = {**control_loop(cfg), **ik_timing(cfg)}
    print(
        f"\nmachine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; protocol: {cfg}"
    )
    print(f"| {'metric':<24} | {'value':>10} |\n|{'-' * 26}|{'-' * 12}|")
    for k, v in results.items():
        print(f"| {k:<24} | {v:>10.3f} |" if isinstance(v, float) else f"| {k:<24} | {v:>10} |")


if __name__ == "__main__":
    from .cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))
