"""Benchmark (issue 15): how low can a *causal* speed estimate go on the benchmark traffic?

An error budget for the speed floor (σ 0.3 m / 10 Hz: RMSE ≤ 0.40 m/s), independent of the
tracker: on the same traffic as ``bench_kinematics.py`` (``intersection_traffic``, seed 0, 74
vehicles, the default calibration's FoV ∩ grid; each in-view frame detected with probability
0.95, i.i.d. Gaussian position noise σ per axis), the **oracle-window local-polynomial
estimator**: at every scored frame it fits a polynomial of degree d ∈ {1, 2, 3} in time to
the vehicle's own last N detections (only detections at or before the frame: causal; only
the vehicle's own: perfect association) and reports the derivative's norm, or reports 0
(d = 0, "standing"). For each frame the (N, d) with the smallest *expected* squared speed
error is chosen by an oracle that knows the noiseless trajectory:

    MSE(N, d) = E[(|v_b + n| − |v|)²],  v_b = the fit of the noiseless positions (bias),
    n ~ N(0, s² I), s² = σ² [(XᵀX)⁻¹]₁₁ (the Cramér–Rao variance of the fitted derivative)

(|v_b + n| is Rice-distributed: the expectation is exact, low speeds included). So the oracle
picks the ideal window *per frame* from the truth, not from the noise realisation: no
estimator that forms an evenly weighted local polynomial fit with *any* rule for choosing its
memory can be expected to beat it, except by prior knowledge the fit does not have (the
first second of a track: a velocity prior at birth, e.g. the site flow prior). A Kalman
filter of a CV / CA model is an *exponentially* weighted fit (an IMM a mixture of them), so
for filters this is a reference rather than a strict bound; the reference columns show where
filters land on the same frames. Reported: RMSE =
sqrt(mean over frames of the oracle's MSE), overall and per phase (the phases of
``bench_kinematics.py --breakdown``), next to the best *single* (N, d) for all frames (what one
fixed window reaches) and the references (:data:`REFERENCES`: filters run on simulated
detections of the same frames, with the same birth prior; the tracker with its association
on the full benchmark: ``results/bench_kinematics_nca_10hz.txt``).

Birth prior (``--prior-stds``): the true velocity at the first detection as a pseudo-
observation weighted as 1 σ = 1 m/s per axis (as good as a site flow prior could be, with its
1 m/s floor), or none.

Scored frames: in-view frames from a vehicle's third detection on (as a tracker confirms
after three hits); "settled": at least 1 s after its first detection.

    python benchmarks/bench_kinematics_bound.py \
        --out benchmarks/results/bench_kinematics_bound_10hz.txt
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from roadside_perception.calibration import load_calibration
from roadside_perception.tracking import SensorModel, TrackerConfig
from roadside_perception.tracking.motion import _axis_blocks, _expand, make_motion_filter
from roadside_perception.tracking.scenarios import VehicleTruth, intersection_traffic
from scipy.special import ive

ROOT = Path(__file__).resolve().parents[1]
#: window lengths (detections) the oracle may choose from: 0.2 s to 8 s at 10 Hz
WINDOWS = (2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 18, 20, 24, 28, 32, 40, 50, 60, 80)
DEGREES = (1, 2, 3)


def rice_mse(v_true: np.ndarray, nu: np.ndarray, s: np.ndarray) -> np.ndarray:
    """E[(|u + n| − v_true)²] with |u| = nu, n ~ N(0, s² I₂) (Rice): ν² + 2s² − 2 v E|·| + v²."""
    s = np.maximum(s, 1e-12)
    z = nu * nu / (4.0 * s * s)
    # E|u + n| = s √(π/2) L_{1/2}(−ν²/2s²) = s √(π/2) [(1 + 2z) I0(z) + 2z I1(z)] e^{−z}
    mean = s * np.sqrt(np.pi / 2.0) * ((1.0 + 2.0 * z) * ive(0, z) + 2.0 * z * ive(1, z))
    return nu * nu + 2.0 * s * s - 2.0 * v_true * mean + v_true * v_true


def frame_mse(t: np.ndarray, xy: np.ndarray, t_eval: float, v_true: np.ndarray,
              sigma: float, prior: tuple[float, np.ndarray, float] | None = None
              ) -> np.ndarray:
    """(len(WINDOWS) * len(DEGREES) + 1,) expected squared speed error at ``t_eval`` of every
    option fitted to the detections at ``t`` (seconds, increasing, ``<= t_eval``; after a miss
    the fit is extrapolated to ``t_eval``), ``xy`` (their noiseless positions), true velocity
    ``v_true`` (2,); the last entry: reporting 0. A window longer than the data uses all of
    it (degree at most the number of detections − 1).

    ``prior``: ``(t_birth, v_birth, sigma_p)``, a velocity prior at the track's birth (mean
    ``v_birth``, 1 σ ``sigma_p`` per axis) added to the fit as a derivative pseudo-observation
    whenever the window reaches back to the first detection (the mean is taken as exact: the
    prior's error is only its weight).
    """
    speed = float(np.hypot(*v_true))
    tau = t - t_eval
    out = np.empty(len(WINDOWS) * len(DEGREES) + 1)
    out[-1] = speed * speed
    k = 0
    for d in DEGREES:
        for n in WINDOWS:
            n_eff = min(n, len(t))
            deg = min(d, n_eff - 1)
            X = np.vander(tau[-n_eff:], deg + 1, increasing=True)  # columns 1, τ, τ², ...
            XtX = X.T @ X
            rhs = X.T @ xy[-n_eff:]  # (deg + 1, 2)
            A = XtX
            if prior is not None and n_eff == len(t):
                tb, vb_prior, sp = prior
                g = np.array([j * (tb - t_eval) ** (j - 1) if j else 0.0
                              for j in range(deg + 1)])  # d/dτ of the columns at the birth
                w = (sigma / sp) ** 2
                A = XtX + w * np.outer(g, g)
                rhs = rhs + w * np.outer(g, vb_prior)
            A_inv = np.linalg.inv(A)
            vb = (A_inv @ rhs)[1]  # the fit of the noiseless data: its derivative at τ = 0
            var = sigma**2 * float((A_inv @ XtX @ A_inv)[1, 1])  # positions' noise only
            out[k] = rice_mse(np.array(speed), np.array(np.hypot(*vb)),
                              np.array(np.sqrt(max(var, 0.0))))
            k += 1
    return out


#: the references run on the same frames with simulated detections (perfect association):
#: the default IMM (``TrackerConfig()``, R = σ² I, the tracker's stopped hysteresis on
#: P(stationary): speed 0 while stopped) and a switching Kalman filter *told the true mode*
#: at every frame (stationary: truth v < 0.05 m/s; ca: longitudinal or lateral acceleration
#: >= 0.3 m/s²; else cv) with the IMM's own mode models (CA white jerk 2 m/s³, and 1 m/s³);
#: and the IMM with the opt-in "nca" smooth mode in place of "cv"
REFERENCES = ("imm (default), ideal association", "imm, nca in place of cv, ideal association",
              "imm, path-aligned nctra/ctra, ideal association",
              "mode-oracle KF, ca jerk 2", "mode-oracle KF, ca jerk 1")
_MODE_ACCEL_MPS2 = 0.3


def imm_speeds(cfg: TrackerConfig, t: np.ndarray, z: np.ndarray, detected: np.ndarray,
               sigma: float, prior: tuple[np.ndarray, float] | None) -> np.ndarray:
    """Speeds of the IMM over frames ``t`` (the first detected), updated where ``detected``."""
    R = sigma**2 * np.eye(2)
    vp = None if prior is None else (prior[0], prior[1] ** 2 * np.eye(2))
    f = make_motion_filter(cfg, z[0], 0.0, R, vp)
    out = np.zeros(len(t))
    stopped = False
    for i in range(1, len(t)):
        f.predict(t[i] - t[i - 1])
        if detected[i]:
            f.update(z[i], R)
        p = f.stationary_prob or 0.0
        stopped = p > cfg.stop_exit_prob if stopped else p > cfg.stop_enter_prob
        out[i] = 0.0 if stopped else f.speed_mps
    return out


def mode_oracle_speeds(cfg: TrackerConfig, t: np.ndarray, z: np.ndarray, detected: np.ndarray,
                       sigma: float, prior: tuple[np.ndarray, float] | None,
                       modes: list[str]) -> np.ndarray:
    """Speeds of a Kalman filter on the IMM's state told ``modes[i]`` at frame i; a switch out
    of "stationary" re-opens the velocity (1 m/s) and acceleration (1 m/s²) variances, a
    switch into "ca" the acceleration's."""
    H = np.hstack([np.eye(2), np.zeros((2, 5))])
    R = sigma**2 * np.eye(2)
    x = np.zeros((7, 1))
    x[:2, 0] = z[0]
    P = np.diag([sigma**2, sigma**2, cfg.init_speed_std_mps**2, cfg.init_speed_std_mps**2,
                 cfg.init_accel_std_mps2**2, cfg.init_accel_std_mps2**2, 1e-6])
    if prior is not None:
        x[2:4, 0] = prior[0]
        P[2, 2] = P[3, 3] = prior[1] ** 2
    out = np.zeros(len(t))
    for i in range(1, len(t)):
        mode, before = modes[i], modes[i - 1]
        F3, Q3 = _axis_blocks(t[i] - t[i - 1], cfg)[mode]
        F, Q = _expand(F3), _expand(Q3)
        if before == "stationary" and mode != "stationary":
            P[2:6, 2:6] += np.eye(4)
        elif mode == "ca" and before != "ca":
            P[4:6, 4:6] += np.eye(2)
        x = F @ x
        P = F @ P @ F.T + Q
        if detected[i]:
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (z[i].reshape(2, 1) - H @ x)
            I_KH = np.eye(7) - K @ H
            P = I_KH @ P @ I_KH.T + K @ R @ K.T
        out[i] = float(np.hypot(x[2, 0], x[3, 0]))
    return out


def phases(v: np.ndarray, a: np.ndarray, omega: np.ndarray, settled: np.ndarray
           ) -> dict[str, np.ndarray]:
    return {
        "all scored frames": np.ones(len(v), dtype=bool),
        "first second of a track": ~settled,
        "settled": settled,
        "truth v < 0.05 m/s": v < 0.05,
        "truth v >= 2 m/s": v >= 2,
        "abs(a) < 0.5": np.abs(a) < 0.5,
        "a >= 1.5 (pull-away)": a >= 1.5,
        "a <= -1.5 (braking)": a <= -1.5,
        "turning, abs(yaw rate) > 0.1 rad/s": omega > 0.1,
        "settled, straight, abs(a) < 0.5, v >= 2": settled & (omega <= 0.1)
        & (np.abs(a) < 0.5) & (v >= 2),
    }


def run(traffic: tuple[np.ndarray, list[VehicleTruth]], seed: int, rate: float, sigma: float,
        miss_prob: float, prior_std: float | None) -> list[str]:
    _, vehicles = traffic
    rng = np.random.default_rng([seed, int(rate), int(sigma * 10), 99])
    noise = np.random.default_rng([seed, int(rate), int(sigma * 10), 7])
    cfg = TrackerConfig()
    cfg_j1 = replace(cfg, jerk_std_mps3=1.0)
    cfg_nca = replace(cfg, imm_modes=("stationary", "nca", "ca"))
    cfg_path = replace(cfg, imm_modes=("stationary", "nctra", "ctra"))
    rows_mse, rows_v, rows_a, rows_w, rows_settled = [], [], [], [], []
    rows_ref: list[list[float]] = []
    for veh in vehicles:
        tr = veh.truth
        t_all = tr.stamp_ns * 1e-9
        acc = np.gradient(tr.speed_mps, t_all) if len(t_all) > 1 else np.zeros(len(t_all))
        seen = np.flatnonzero(veh.in_view & (rng.random(len(t_all)) >= miss_prob))
        if len(seen) < 3:
            continue
        xy_all = np.column_stack([tr.x_m, tr.y_m])
        t_first = t_all[seen[0]]
        v_birth = np.array([tr.vx_mps[seen[0]], tr.vy_mps[seen[0]]])
        prior = None if prior_std is None else (t_first, v_birth, prior_std)
        # the references: frames from the first detection on, simulated detections
        frames = np.flatnonzero(veh.in_view)
        frames = frames[frames >= seen[0]]
        z = xy_all[frames] + noise.normal(0.0, sigma, (len(frames), 2))
        detected = np.isin(frames, seen)
        ref_prior = None if prior_std is None else (v_birth, prior_std)
        a_lat = np.abs(tr.yaw_rate_rps[frames]) * tr.speed_mps[frames]
        modes = ["stationary" if tr.speed_mps[r] < 0.05 else
                 "ca" if max(abs(acc[r]), a_lat[i]) >= _MODE_ACCEL_MPS2 else "cv"
                 for i, r in enumerate(frames)]
        t_f = t_all[frames]
        refs = [imm_speeds(cfg, t_f, z, detected, sigma, ref_prior),
                imm_speeds(cfg_nca, t_f, z, detected, sigma, ref_prior),
                imm_speeds(cfg_path, t_f, z, detected, sigma, ref_prior),
                mode_oracle_speeds(cfg, t_f, z, detected, sigma, ref_prior, modes),
                mode_oracle_speeds(cfg_j1, t_f, z, detected, sigma, ref_prior, modes)]
        row_of = {int(r): i for i, r in enumerate(frames)}
        for r in np.flatnonzero(veh.in_view):
            past = seen[seen <= r]
            if len(past) < 3:
                continue
            rows_ref.append([(ref[row_of[int(r)]] - tr.speed_mps[r]) ** 2 for ref in refs])
            # the detections up to r (after a miss at r the fit is extrapolated to t_r)
            rows_mse.append(frame_mse(t_all[past], xy_all[past], t_all[r],
                                      np.array([tr.vx_mps[r], tr.vy_mps[r]]), sigma,
                                      prior))
            rows_v.append(tr.speed_mps[r])
            rows_a.append(acc[r])
            rows_w.append(abs(tr.yaw_rate_rps[r]))
            rows_settled.append(t_all[r] - t_first >= 1.0 - 1e-9)
    M = np.array(rows_mse)
    E = np.array(rows_ref)
    v, a, w = np.array(rows_v), np.array(rows_a), np.array(rows_w)
    settled = np.array(rows_settled, dtype=bool)
    best = M.min(axis=1)
    names = [f"N={n} d={d}" for d in DEGREES for n in WINDOWS] + ["0"]
    j = int(np.argmin(M[:, :-1].mean(axis=0)))  # the best single option for all frames
    choice = M.argmin(axis=1)
    deg = np.array([DEGREES[c // len(WINDOWS)] if c < len(names) - 1 else 0 for c in choice])
    win = np.array([WINDOWS[c % len(WINDOWS)] if c < len(names) - 1 else 0 for c in choice])
    birth = ("no velocity prior at birth" if prior_std is None else
             f"birth velocity prior: the true velocity, weighted as 1 sigma {prior_std} m/s")
    out = [f"### {rate:g} Hz, sigma {sigma} m, {birth}: {len(v)} scored frames of "
           f"{len(vehicles)} vehicles, miss probability {miss_prob}", "",
           f"best single window for all frames: {names[j]} (up to N detections, degree d); "
           f"oracle-window RMSE {np.sqrt(best.mean()):.3f} m/s", "",
           "| phase | frames | oracle-window RMSE | best single window RMSE | "
           + " | ".join(REFERENCES) + " | oracle picks d=1 / 2 / 3 / 0 | oracle median "
           "window (s) |", "|---|---|---|---|" + "---|" * len(REFERENCES) + "---|---|"]
    for label, sel in phases(v, a, w, settled).items():
        if not sel.any():
            continue
        picks = " / ".join(f"{np.mean(deg[sel] == d):.0%}" for d in (1, 2, 3, 0))
        moving = sel & (deg > 0)
        med = f"{np.median(win[moving]) / rate:.1f}" if moving.any() else "-"
        out.append(f"| {label} | {sel.mean():.1%} | {np.sqrt(best[sel].mean()):.3f} | "
                   f"{np.sqrt(M[sel, j].mean()):.3f} | "
                   + " | ".join(f"{np.sqrt(E[sel, k].mean()):.3f}" for k in range(E.shape[1]))
                   + f" | {picks} | {med} |")
    return out + [""]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, default=74)
    p.add_argument("--rates", type=float, nargs="+", default=[10.0])
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--miss-prob", type=float, default=0.05)
    p.add_argument("--prior-stds", type=float, nargs="+", default=[1.0, -1.0],
                   help="birth velocity prior 1 sigma (m/s) per run; negative: no prior")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    cal = load_calibration(ROOT / "models" / "default.calibration.yaml")
    view = SensorModel.from_calibration(TrackerConfig(), cal)
    lines = [f"bench_kinematics_bound: seed {args.seed}, {args.vehicles} vehicles, load average "
             f"{os.getloadavg()[0]:.2f} at start", ""]
    for rate in args.rates:
        traffic = intersection_traffic(args.seed, args.vehicles, rate, region=view)
        for sigma in args.sigmas:
            for prior_std in args.prior_stds:
                t0 = time.perf_counter()
                lines += run(traffic, args.seed, rate, sigma, args.miss_prob,
                             prior_std if prior_std >= 0 else None)
                print("\n".join(lines[-16:]), file=sys.stderr)
                print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
