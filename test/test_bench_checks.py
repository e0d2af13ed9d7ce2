"""The benchmark's own validity checks (the bench is not a test; these parts decide what counts).

A round in which the driver itself stalled measured the driver: ``run_bench.checked_stream``
runs it again, and the report says so. Pure logic, no ROS: the driver is a stand-in that
returns the lateness it is told to.
"""

from __future__ import annotations

from pathlib import Path
import sys

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH))
run_bench = pytest.importorskip("run_bench", reason="bench/run_bench.py needs psutil "
                                "(requirements-dev.txt)")
raw_path_bench = pytest.importorskip("raw_path_bench")


class LateDriver:
    """``stream`` returns the next of ``lateness`` (ms) as the driver's largest lateness."""

    def __init__(self, lateness):
        self.lateness, self.calls = list(lateness), 0

    def stream(self, server, *arguments, **options):
        self.calls += 1
        return {"driver_late_max_ms": self.lateness.pop(0), "attempt": self.calls}


class Group:
    label = "node, raw_transport on"


def test_a_round_in_which_the_driver_stalled_is_run_again_and_reported():
    voided = []
    driver = LateDriver([333.2, 0.1])
    result = run_bench.checked_stream(driver, Group(), voided, "message", ["topic"], 3000,
                                      1000.0)
    assert result == {"driver_late_max_ms": 0.1, "attempt": 2}
    assert voided == [("node, raw_transport on", 333.2)]


def test_a_healthy_round_is_run_once():
    voided = []
    driver = LateDriver([run_bench.DRIVER_STALL_MS])  # at the limit: still healthy
    run_bench.checked_stream(driver, Group(), voided)
    assert driver.calls == 1 and voided == []


def test_a_driver_that_keeps_stalling_is_measured_after_the_last_rerun():
    voided = []
    driver = LateDriver([400.0] * (run_bench.DRIVER_STALL_RERUNS + 1))
    result = run_bench.checked_stream(driver, Group(), voided)
    assert result["attempt"] == run_bench.DRIVER_STALL_RERUNS + 1
    assert len(voided) == run_bench.DRIVER_STALL_RERUNS  # the last one counts: not voided


def test_the_report_says_how_many_rounds_were_run_again_and_why():
    assert raw_path_bench._voided_text({}) == ""  # a report from before the check
    assert raw_path_bench._voided_text({"voided_rounds": []}).endswith("none was.")
    text = raw_path_bench._voided_text({"voided_rounds": [["echo", 333.4], ["echo", 333.0]]})
    assert text.endswith("2 (echo (333 ms), echo (333 ms)).")
    assert f"{run_bench.DRIVER_STALL_MS:.0f} ms late" in text
