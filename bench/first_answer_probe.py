"""How often a first forward-dynamics request to a node that just started goes unanswered.

Each run starts ``dynamics_node`` (UR5, its forward-dynamics worker by default) in a namespace
of its own, waits until a ``ForwardDynamicsClient`` made before it sees the server
(``server_is_ready``), sends one request at once and waits 10 s for the answer. With
``--load`` two shell loops that fork processes over and over share the two cores meanwhile
(bounded: they end by themselves), as a build or a test suite would. The race it shows: DDS
matches the request and the answer topic apart, and an answer published before the node's
answer writer has matched the client's reader is lost
(``robot_dynamics_ros/ros/answer_gate.py``). Not a test; its record is
``bench/results/local/first_answer-20261224.md``.

``--beside`` asks one node that keeps running instead, from a new participant (an rclpy
context: what DDS sees of a new process) per run, while a listener that never asks (as
``ros2 topic echo`` of the responses) and a client asking at 20 Hz run beside it, each in a
participant of its own: the reader count is then met by readers that are not the new
requester's.

Run: ``python bench/first_answer_probe.py --runs 50 --load`` (``--beside``).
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
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before rclpy is imported
os.environ.setdefault("ROS_DOMAIN_ID", "78")

BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR.parent))

UR5_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_3_joint")
BIN = Path(sys.executable).parent


#: The load of ``--load``: a shell loop that forks ``date`` for every test of its deadline, as
#: a build or a shell script churns processes. Python loops (arithmetic, or starting `true`)
#: did not show the race here (0 of 90 first requests to the code before the gate); this churn
#: did (9 of 50; 3 of 50 with an earlier script).
CHURN = 'end=$(( $(date +%s) + {seconds} )); while [ "$(date +%s)" -lt "$end" ]; do :; done'


def spin_until(executor, condition, timeout: float) -> bool:
    """Spin ``executor`` until ``condition()`` or ``timeout`` s; whether it holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def start_hogs(load: bool, seconds: float) -> list:
    """With ``load``, two churning shell loops (each ends by itself after ``seconds``)."""
    return [subprocess.Popen(["bash", "-c", CHURN.format(seconds=seconds)],
                             start_new_session=True) for _ in range(2)] if load else []


def start_node(namespace: str, worker: str, log_path: Path) -> subprocess.Popen:
    """``dynamics_node`` (UR5) in ``namespace``, its output to ``log_path``."""
    with open(log_path, "w") as log:
        return subprocess.Popen(
            [str(BIN / "dynamics_node"), "--ros-args", "-r", f"__ns:={namespace}",
             "-p", "robot:=ur5", "-p", f"forward_dynamics.worker:={worker}"],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop_sessions(processes, timeout: float) -> None:
    """SIGTERM each process's session and wait for it."""
    for process in processes:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout)


def ask_once(executor, client):
    """One zero request, answered within 12 s: (seconds to the answer, None) or (None, why)."""
    import numpy as np

    started = time.monotonic()
    future = client.call_async(UR5_NAMES, np.zeros(6), None, np.zeros(6), 10.0)
    spin_until(executor, future.done, 12.0)
    if future.done() and future.exception() is None:
        return round(time.monotonic() - started, 3), None
    return None, str(future.exception())


def report(options, times, lost, no_server, log_dir, **extra) -> int:
    """Print the runs' summary (JSON); 0 when every first request was answered."""
    import numpy as np

    print(json.dumps({"runs": options.runs, **extra.pop("first", {}), "load": options.load,
                      "worker": options.worker, "answered": len(times), "unanswered": lost,
                      "no_server_within_60_s": no_server, **extra,
                      "answer_s_max": max(times, default=None),
                      "answer_s_median": float(np.median(times)) if times else None,
                      "logs": str(log_dir)}, indent=1))
    return 0 if not lost and not no_server else 1


def main(argv: list[str] | None = None) -> int:
    """Start a node per run, ask it once, count the answers that never came."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import JointTrajectory

    from robot_dynamics_ros.ros.forward_dynamics_client import ForwardDynamicsClient
    from robot_dynamics_ros.ros.qos import request_qos

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--load", action="store_true",
                        help="two shell loops forking processes meanwhile")
    parser.add_argument("--worker", choices=("true", "false"), default="true",
                        help="forward_dynamics.worker of the node")
    parser.add_argument("--beside", action="store_true",
                        help="one node; a listener and a 20 Hz client beside each new client")
    options = parser.parse_args(argv)
    if options.beside:
        return beside(options)
    log_dir = Path(tempfile.mkdtemp(prefix="first-answer-"))
    hogs = start_hogs(options.load, options.runs * 20)
    rclpy.init()
    executor = SingleThreadedExecutor()
    host = rclpy.create_node("first_answer_probe")
    executor.add_node(host)
    lost, no_server, times = [], [], []
    try:
        for run in range(options.runs):
            namespace = f"/first_answer_{run}"
            client = ForwardDynamicsClient(host, server=f"{namespace}/robot_dynamics")
            # A second reader of the answers in the client's process (its participant): both
            # are new to the node's worker. Not a separate listener such as `ros2 topic echo`.
            seen = set()
            monitor = host.create_subscription(
                JointTrajectory, f"{namespace}/robot_dynamics/forward_dynamics/response",
                lambda message, seen=seen: seen.add(message.header.frame_id), request_qos())
            node = start_node(namespace, options.worker, log_dir / f"{run}.log")
            try:
                if not spin_until(executor, client.server_is_ready, 60.0):
                    no_server.append(run)  # not the race: the node never became ready
                    continue
                seconds, why = ask_once(executor, client)
                if why is None:
                    times.append(seconds)
                else:
                    lost.append((run, why,
                                 "the monitor got it" if seen else "the monitor neither"))
            finally:
                client.destroy()
                host.destroy_subscription(monitor)
                stop_sessions([node], 15)
    finally:
        executor.shutdown()
        host.destroy_node()
        rclpy.try_shutdown()
        stop_sessions(hogs, 5)
    return report(options, times, lost, no_server, log_dir)


def beside(options) -> int:
    """One node; per run a new participant asks once beside a listener and a looping client."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import JointTrajectory

    from robot_dynamics_ros.ros.forward_dynamics_client import ForwardDynamicsClient
    from robot_dynamics_ros.ros.qos import request_qos

    log_dir = Path(tempfile.mkdtemp(prefix="first-answer-beside-"))
    namespace, stop = "/first_answer_beside", threading.Event()
    server = f"{namespace}/robot_dynamics"
    hogs = start_hogs(options.load, options.runs * 20 + 60)
    node = start_node(namespace, options.worker, log_dir / "node.log")

    def participant(name):
        context = rclpy.Context()
        rclpy.init(context=context)
        executor = SingleThreadedExecutor(context=context)
        host = rclpy.create_node(name, context=context)
        executor.add_node(host)
        return context, executor, host

    # The listener: never spun, its reader only has to be matched (as an echo's is).
    listener_context, _, listener = participant("answer_listener")
    listener.create_subscription(JointTrajectory, f"{server}/forward_dynamics/response",
                                 lambda message: None, request_qos())
    looped = [0]

    def loop():  # the client beside: one request at a time, 20 Hz
        context, executor, host = participant("looping_client")
        client = ForwardDynamicsClient(host, server=server)
        try:
            spin_until(executor, client.server_is_ready, 60.0)
            while not stop.is_set():
                looped[0] += ask_once(executor, client)[1] is None
                spin_until(executor, stop.is_set, 0.05)
        finally:
            client.destroy()
            executor.shutdown()
            rclpy.try_shutdown(context=context)

    looping = threading.Thread(target=loop, daemon=True)
    looping.start()
    lost, no_server, times = [], [], []
    try:
        for run in range(options.runs):
            context, executor, host = participant(f"new_client_{run}")
            client = ForwardDynamicsClient(host, server=server)
            try:
                if not spin_until(executor, client.server_is_ready, 60.0):
                    no_server.append(run)
                    continue
                seconds, why = ask_once(executor, client)
                if why is None:
                    times.append(seconds)
                else:
                    lost.append((run, why))
            finally:
                client.destroy()
                executor.shutdown()
                rclpy.try_shutdown(context=context)
    finally:
        stop.set()
        looping.join(15)
        rclpy.try_shutdown(context=listener_context)
        stop_sessions([node], 15)
        stop_sessions(hogs, 5)
    return report(options, times, lost, no_server, log_dir, first={"beside": True},
                  looping_answered=looped[0])


if __name__ == "__main__":
    sys.exit(main())
