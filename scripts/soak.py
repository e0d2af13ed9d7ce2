#!/usr/bin/env python3
"""Soak test of the dynamics node: 1 kHz joint_states plus concurrent forward-dynamics batches.

Starts ``dynamics_node`` (``-p robot:=panda``) as a child process in its own session, then for
``--duration`` seconds publishes joint_states at ``--rate`` Hz from a bounded loop while
``--concurrent`` forward-dynamics batches of ``--batch-points`` states are kept in flight through
:class:`~robot_dynamics_ros.ros.forward_dynamics_client.ForwardDynamicsClient`. It reports messages
in and out, losses, latency percentiles (joint_states stamp → ``~/gravity`` arrival, and
request → answer), the node's own compute latency from ``/diagnostics``, and the node's RSS
growth after a warm-up. Writes the summary as JSON with ``--json PATH``.

Exit status: 0 when every forward-dynamics request was answered correctly (no error, no
timeout, right number of points, and every point's accelerations solve the equation of motion
of the independent numpy oracle ``test/reference_dynamics.py``: ``ID(q, q̇, q̈) + τ_f(q̇) = τ``)
and the RSS growth stays within ``--max-rss-growth-mb``;
1 otherwise; 2 when the environment could let DDS traffic leave the machine.

Usage: ``make soak DURATION=60`` or ``python scripts/soak.py --duration 60 --json soak.json``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: Relative tolerance of the oracle check: the residual τ − (ID(q, q̇, q̈) + τ_f) of a correct
#: answer is rounding, ~1e-13 of 1 + |τ| + |q̈|; a wrong answer leaves O(1).
ORACLE_TOLERANCE = 1e-8


def parse_arguments(argv=None) -> argparse.Namespace:
    """Command-line options (durations in s, rates in Hz, memory in MB)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="load phase, s")
    parser.add_argument("--rate", type=float, default=1000.0, help="joint_states rate, Hz")
    parser.add_argument("--batch-points", type=int, default=1000,
                        help="states per forward-dynamics request")
    parser.add_argument("--concurrent", type=int, default=2,
                        help="forward-dynamics requests kept in flight")
    parser.add_argument("--request-timeout", type=float, default=20.0,
                        help="a request unanswered for this long is lost, s")
    parser.add_argument("--warmup", type=float, default=None,
                        help="RSS baseline taken after this long, s (default: 25%% of "
                             "--duration, at most 10)")
    parser.add_argument("--max-rss-growth-mb", type=float, default=40.0,
                        help="fail if the node's RSS grows more after the warm-up, MB")
    parser.add_argument("--robot", default="panda", help="example-robot-data model")
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    return parser.parse_args(argv)


def network_problem() -> str | None:
    """Why DDS could leave this machine, or None (the project's hard networking rule)."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return "ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST"
    if not os.environ.get("ROS_DOMAIN_ID", "").strip().isdigit():
        return "ROS_DOMAIN_ID must be set to an integer"
    return None


def node_command(robot: str) -> list[str]:
    """The node's command line: the venv's console script, else ``python -m``."""
    script = Path(sys.executable).parent / "dynamics_node"
    base = [str(script)] if script.exists() else [sys.executable, "-m",
                                                   "robot_dynamics_ros.ros.dynamics_node"]
    return base + ["--ros-args", "-p", f"robot:={robot}", "-p", "stale_timeout:=0.5"]


def percentiles(samples, scale: float = 1.0) -> dict[str, float | None]:
    """p50/p99/max of ``samples`` times ``scale`` (None when there are none)."""
    if not len(samples):
        return {"p50": None, "p99": None, "max": None}
    array = np.asarray(samples) * scale
    return {"p50": round(float(np.percentile(array, 50)), 3),
            "p99": round(float(np.percentile(array, 99)), 3),
            "max": round(float(array.max()), 3)}


def node_rss(pid: int) -> int:
    """Resident set size of the node's process tree, bytes (the venv may re-exec python)."""
    import psutil

    process = psutil.Process(pid)
    total = process.memory_info().rss
    for child in process.children(recursive=True):
        try:
            total += child.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def stop(process: subprocess.Popen) -> int | None:
    """SIGINT the node's process group, SIGKILL it if it does not exit within 10 s."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, signal.SIGINT)
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)
        except ProcessLookupError:
            pass
    return process.returncode


def run(options: argparse.Namespace) -> dict:
    """Run the soak and return the summary (see the module docstring)."""
    from diagnostic_msgs.msg import DiagnosticArray
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from robot_dynamics_ros.core.model_loading import load_model
    from robot_dynamics_ros.ros.forward_dynamics_client import ForwardDynamicsClient

    sys.path.insert(0, str(REPO / "test"))
    import reference_dynamics  # numpy + xml only: the oracle the answers are checked with

    # The raw URDF (load_model only finds and reads it), mimic joints honoured like the node.
    oracle = reference_dynamics.ReferenceRobot.from_urdf(load_model(robot=options.robot).urdf_xml,
                                                         mimic=True)
    names = list(oracle.joint_names)
    dof = oracle.dof

    def answer_is_right(q, v, tau, accelerations) -> bool:
        """The answered q̈ satisfies the oracle's τ = M q̈ + h + τ_f at every point."""
        if accelerations.shape != tau.shape:
            return False
        torques = (oracle.inverse_dynamics_batch(q, v, accelerations)
                   + oracle.friction_torques(v))
        scale = 1.0 + np.abs(tau) + np.abs(accelerations)
        return bool((np.abs(torques - tau) <= ORACLE_TOLERANCE * scale).all())
    warmup = options.warmup if options.warmup is not None else min(10.0,
                                                                    0.25 * options.duration)
    log = tempfile.NamedTemporaryFile(prefix="soak_node_", suffix=".log", delete=False)
    node_process = subprocess.Popen(node_command(options.robot), stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    driver = rclpy.create_node("soak_driver", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    summary: dict = {"robot": options.robot, "dof": dof, "duration_s": options.duration,
                     "target_rate_hz": options.rate, "batch_points": options.batch_points,
                     "node_log": log.name}
    try:
        gravity_latencies: list[float] = []
        publishing = [False]  # True during the load phase
        out_count = [0]
        non_finite_out = [0]

        def gravity_callback(message: JointState) -> None:
            out_count[0] += 1
            stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
            gravity_latencies.append(time.time() - stamp)
            if not np.isfinite(np.asarray(message.effort)).all():
                non_finite_out[0] += 1

        diagnostics: list[dict] = []
        load_rates: list[float] = []

        def diagnostics_callback(array: DiagnosticArray) -> None:
            for status in array.status:
                if status.name.startswith("robot_dynamics"):
                    values = {kv.key: kv.value for kv in status.values}
                    diagnostics.append(values)
                    if publishing[0]:
                        load_rates.append(float(values.get("input_rate_hz", "nan")))

        driver.create_subscription(JointState, "/robot_dynamics/gravity", gravity_callback,
                                   QoSProfile(depth=1000,
                                              reliability=ReliabilityPolicy.RELIABLE))
        driver.create_subscription(DiagnosticArray, "/diagnostics", diagnostics_callback, 10)
        publisher = driver.create_publisher(JointState, "joint_states", 100)
        client = ForwardDynamicsClient(driver)

        # Wait (bounded) until the node serves: first FD answer proves model + discovery.
        probe = client.call_async(names, np.zeros(dof), np.zeros(dof), np.zeros(dof),
                                  timeout_sec=60.0)
        executor.spin_until_future_complete(probe, timeout_sec=65.0)
        if not probe.done() or probe.exception() is not None:
            raise RuntimeError(f"node did not answer a first request: "
                               f"{probe.exception() if probe.done() else 'timeout'}; "
                               f"see {log.name}")

        rng = np.random.default_rng(0)
        stop_publishing = threading.Event()
        published = [0]
        publishing[0] = True

        def publish_loop() -> None:
            period = 1.0 / options.rate
            end = time.monotonic() + options.duration
            next_tick = time.monotonic()
            message = JointState(name=names)
            while not stop_publishing.is_set() and time.monotonic() < end:
                phase = published[0] * 1e-3
                message.position = [0.3 * np.sin(phase + i) for i in range(dof)]
                message.velocity = [0.3 * np.cos(phase + i) for i in range(dof)]
                message.header.stamp = driver.get_clock().now().to_msg()
                publisher.publish(message)
                published[0] += 1
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.1:
                    next_tick = time.monotonic()  # overloaded: do not burst to catch up

        in_flight: dict = {}  # future → (sent time, q, q̇, τ)
        answered, errors, timeouts, wrong = 0, [], 0, 0
        request_latencies: list[float] = []

        def send_batch() -> None:
            q = rng.uniform(-1.0, 1.0, (options.batch_points, dof))
            v = rng.uniform(-1.0, 1.0, (options.batch_points, dof))
            tau = rng.uniform(-5.0, 5.0, (options.batch_points, dof))
            future = client.call_async(names, q, v, tau, timeout_sec=options.request_timeout)
            in_flight[future] = (time.monotonic(), q, v, tau)

        rss_start = node_rss(node_process.pid)
        rss_after_warmup = None
        thread = threading.Thread(target=publish_loop, daemon=True)
        started = time.monotonic()
        thread.start()
        sending_until = started + options.duration
        hard_end = sending_until + options.request_timeout + 5.0
        while time.monotonic() < hard_end:
            now = time.monotonic()
            if rss_after_warmup is None and now - started >= warmup:
                rss_after_warmup = node_rss(node_process.pid)
            if now < sending_until:
                while len(in_flight) < options.concurrent:
                    send_batch()
            elif not in_flight and not thread.is_alive():
                break
            executor.spin_once(timeout_sec=0.01)
            for future in [f for f in in_flight if f.done()]:
                sent, q, v, tau = in_flight.pop(future)
                error = future.exception()
                if error is None:
                    if not answer_is_right(q, v, tau, future.result().accelerations):
                        wrong += 1
                    else:
                        answered += 1
                        request_latencies.append(time.monotonic() - sent)
                elif type(error).__name__ == "ForwardDynamicsTimeout":
                    timeouts += 1
                else:
                    errors.append(str(error))
            if node_process.poll() is not None:
                raise RuntimeError(f"the node exited ({node_process.returncode}); see {log.name}")
        stop_publishing.set()
        thread.join(timeout=5.0)
        publishing[0] = False
        elapsed = time.monotonic() - started
        # Let the last outputs and one more diagnostics report arrive.
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rss_end = node_rss(node_process.pid)
        baseline = rss_after_warmup if rss_after_warmup is not None else rss_start
        lost = timeouts + len(errors) + wrong + len(in_flight)
        summary.update({
            "elapsed_s": round(elapsed, 3),
            "joint_states_in": published[0],
            "achieved_rate_hz": round(published[0] / max(options.duration, 1e-9), 1),
            "gravity_out": out_count[0],
            "joint_states_lost": published[0] - out_count[0],
            "loss_fraction": round(1.0 - out_count[0] / max(published[0], 1), 4),
            "non_finite_outputs": non_finite_out[0],
            "gravity_latency_ms": percentiles(gravity_latencies, 1e3),
            "fd_requests_answered": answered,
            "fd_points_answered": answered * options.batch_points,
            "fd_requests_lost": lost,
            "fd_timeouts": timeouts,
            "fd_errors": errors[:10],
            "fd_wrong_answers": wrong,
            "fd_unfinished": len(in_flight),
            "fd_latency_ms": percentiles(request_latencies, 1e3),
            "node_compute_latency_us": {
                "p50": diagnostics[-1].get("compute_latency_p50_us") if diagnostics else None,
                "p99": diagnostics[-1].get("compute_latency_p99_us") if diagnostics else None,
            },
            # Median of the node's own input-rate reports during the load phase.
            "node_input_rate_hz": (round(float(np.median(load_rates)), 1) if load_rates
                                   else None),
            "node_rejections": {key: value for key, value in
                                (diagnostics[-1].items() if diagnostics else ())
                                if key.startswith("rejected.")},
            "rss_start_mb": round(rss_start / 2**20, 2),
            "rss_after_warmup_mb": round(baseline / 2**20, 2),
            "rss_end_mb": round(rss_end / 2**20, 2),
            "rss_growth_mb": round((rss_end - baseline) / 2**20, 2),
            "max_rss_growth_mb": options.max_rss_growth_mb,
        })
        failures = []
        if lost:
            failures.append(f"{lost} forward-dynamics requests lost or wrong")
        if answered == 0:
            failures.append("no forward-dynamics request answered")
        if non_finite_out[0]:
            failures.append(f"{non_finite_out[0]} outputs with non-finite torques")
        if rss_end - baseline > options.max_rss_growth_mb * 2**20:
            failures.append(f"RSS grew {summary['rss_growth_mb']} MB after the warm-up")
        summary["failures"] = failures
        summary["ok"] = not failures
        client.destroy()
        return summary
    finally:
        executor.shutdown()
        driver.destroy_node()
        rclpy.try_shutdown(context=context)
        summary["node_exit_status"] = stop(node_process)
        log.close()


def main(argv=None) -> int:
    """Run, print the summary, write JSON; exit status as in the module docstring."""
    options = parse_arguments(argv)
    problem = network_problem()
    if problem:
        print(f"soak: refusing to run: {problem} (DDS must stay on this machine)",
              file=sys.stderr)
        return 2
    try:
        summary = run(options)
    except RuntimeError as error:
        summary = {"ok": False, "failures": [str(error)]}
    text = json.dumps(summary, indent=2)
    print(text)
    if options.json is not None:
        options.json.write_text(text + "\n")
    return 0 if summary.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
