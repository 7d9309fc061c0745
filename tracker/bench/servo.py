"""`tracker bench servo`: the closed loop in simulation, measured.

Each run starts the UR controller simulator (500 Hz, 5 mm / 1° kinematic error in what
it reports), runs the daemon on ``config/sim-cell.toml`` (a rendered camera at 30
frames/s), teaches a target by vision, starts the arm 5 cm / 10° from it and servoes
back (:mod:`tracker.app.closed_loop`). Printed per run and as medians: the command
loop's rate and late cycles, capture → command-sent latency (from the frame's capture
time; it includes the simulated camera's own 5 ms capture lag and its ≈ 20 ms render,
which a real camera spends in exposure and transfer instead), pose → command-sent (from
the moment the pose reached the streaming process: the servo's own share), the time to
settle within 0.5 mm / 0.2°, and where the tool truly ended.
"""

from __future__ import annotations

import numpy as np

from tracker.app import closed_loop
from tracker.app.demo import Dashboard, demo_config, start_simulator, stop_simulator
from tracker.bench.ports import free_port


def one_run(host: str = "127.0.0.1") -> dict:
    """One closed-loop run against a fresh simulator on ``host``: its result dict."""
    from dataclasses import replace

    cfg = demo_config(None, host, free_port())
    cfg = replace(cfg, view=replace(cfg.view, enabled=False))
    sim = start_simulator(host)
    try:
        return closed_loop.run(cfg, closed_loop.Plan())
    finally:
        stop_simulator(sim)


def stream_only(host: str = "127.0.0.1", fps: float = 30.0, timeout_s: float = 20.0) -> dict:
    """The streaming process alone: the same loop against the simulator, fed the
    simulator's true tool pose ``fps`` times a second (no renderer, no daemon) — what
    the command path costs when it has the machine to itself. The same result keys as
    :func:`tracker.app.closed_loop.run` where they apply."""
    import threading
    import time

    from tracker.app.servo import streaming
    from tracker.servo.command import Measurement

    cfg = demo_config(None, host, free_port())
    T_tcp_tool = np.asarray(cfg.T_tcp_tool)
    sim = start_simulator(host)
    stop = threading.Event()
    try:
        dash = Dashboard(host)
        T0 = dash.pose("true_pose") @ T_tcp_tool
        target = closed_loop.start_pose(T0, 0.05, 10.0)
        urservo = streaming(cfg, 500.0)
        urservo.start()

        def feed() -> None:
            k = 0
            while not stop.wait(1.0 / fps):
                t = time.monotonic_ns() - 5_000_000  # the simulator must have stepped past it
                T = dash.pose_at(t)
                if T is not None:
                    urservo.measure(Measurement(t, "ok", T @ T_tcp_tool, seq=k))
                    k += 1

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        time.sleep(0.3)
        urservo.set_target(target)
        urservo.rearm()
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            ctl = urservo.report().get("controller") or {}
            stopped = ctl.get("state") == "stopped" and time.monotonic() - t0 > 1.0
            if ctl.get("converged") or stopped:
                break
            time.sleep(0.05)
        settle = time.monotonic() - t0
        time.sleep(0.5)
        report = closed_loop.jsonable(urservo.report())
        stop.set()
        feeder.join(timeout=2.0)
        urservo.close()
        T_true = dash.pose("true_pose") @ T_tcp_tool
        dash.close()
    finally:
        stop.set()
        stop_simulator(sim)
    from tracker.transforms import pose_error

    e_t, e_r = pose_error(T_true, target)
    end = {"mm": round(float(e_t) * 1e3, 4), "deg": round(float(np.degrees(e_r)), 4)}
    return {"report": report, "settling_s": round(settle, 3), "final_true_vs_target": end,
            "final_reported_vs_target": {"mm": float("nan")}}  # fmt: skip


def _row(i: int | str, r: dict) -> list[str]:
    rep = r["report"]
    cap, lat = rep.get("capture_latency_ms", {}), rep.get("latency_ms", {})
    f = r["final_true_vs_target"]

    def ms(d: dict, k: str) -> str:
        return "—" if d.get(k) is None else f"{d[k]:.2f}"

    settle = r["settling_s"]
    return [
        str(i),
        "—" if rep.get("cycle_rate_hz") is None else f"{rep['cycle_rate_hz']:.1f}",
        f"{100 * rep.get('late_fraction', 0.0):.2f}",
        ms(cap, "p50"), ms(cap, "p99"), ms(lat, "p50"), ms(lat, "p99"),
        "never" if settle is None else f"{settle:.2f}",
        f"{f['mm']:.3f}", f"{f['deg']:.3f}",
        f"{r['final_reported_vs_target']['mm']:.2f}",
    ]  # fmt: skip


HEAD = ["run", "loop Hz", "late %", "cap→cmd p50", "p99", "pose→cmd p50", "p99",
        "settle s", "true err mm", "deg", "reported mm"]  # fmt: skip


def main(runs: int = 3) -> str:
    """Run the closed loop ``runs`` times, each followed by the streaming process alone
    (interleaved: this machine's speed drifts), and return the table."""
    results, alone = [], []
    for _ in range(max(1, runs)):
        results.append(one_run())
        alone.append(stream_only())
    rows = [_row(i + 1, r) for i, r in enumerate(results)]
    cols = list(zip(*rows, strict=True))
    med = ["median"]
    for c in cols[1:]:
        nums = [float(x) for x in c if x not in ("—", "never")]
        med.append(f"{np.median(nums):.3f}" if nums else "—")
    rows.append(med)
    rows += [_row(f"alone {i + 1}", r) for i, r in enumerate(alone)]
    w = [max(len(h), *(len(r[j]) for r in rows)) for j, h in enumerate(HEAD)]
    out = [
        "tracker bench servo: closed loop in simulation (500 Hz simulator, 5 mm / 1° kinematic "
        "error, sim camera 30 frames/s), from 5 cm / 10° to a vision-taught target",
        "  ".join(h.rjust(w[j]) for j, h in enumerate(HEAD)),
    ]
    out += ["  ".join(x.rjust(w[j]) for j, x in enumerate(r)) for r in rows]
    out.append(
        "latency in ms: cap→cmd from the frame's capture time (sim camera: 5 ms lag + ≈ 20 ms "
        "render before the tracker sees it), pose→cmd from the pose reaching the servo; "
        "true err: the simulator's true tool vs the target at the end; reported: the arm's "
        "own reported tool vs the target (the miss of an open-loop move); 'alone': the "
        "streaming process fed the simulator's true pose at 30 Hz, no camera or daemon "
        "(settle: until the loop says converged)"
    )
    return "\n".join(out)
