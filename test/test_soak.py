"""A short run of ``scripts/soak.py``: no answered request lost, no non-finite output, bounded RSS.

The script itself decides pass/fail (exit status) and writes its measurements as JSON; this test
checks both, so a regression in either the node or the script's bookkeeping shows.
"""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys

import pytest
import ros_test_utils

pytestmark = pytest.mark.ros

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "soak.py"
DURATION = 6.0  # s of load; with start-up and shut-down the test stays under ~15 s
BATCH_POINTS = 500
# 6 s is short for a leak to show, so the bound is tighter than the script's default (40 MB):
# after the warm-up the node only reuses preallocated buffers and cached index maps.
MAX_RSS_GROWTH_MB = 15.0


def test_short_soak_loses_no_answered_request_and_memory_stays_bounded(
        ros_env, tmp_path):
    summary_path = tmp_path / "soak.json"
    process, output, _ = ros_test_utils.communicate_in_session(
        [sys.executable, str(SCRIPT), "--duration", str(DURATION), "--json", str(summary_path),
         "--batch-points", str(BATCH_POINTS), "--warmup", "2.0",
         "--max-rss-growth-mb", str(MAX_RSS_GROWTH_MB)],
        ros_env, 90, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    text = output.decode(errors="replace")
    assert summary_path.exists(), text
    summary = json.loads(summary_path.read_text())
    assert process.returncode == 0, text
    assert summary["ok"] and summary["failures"] == []
    # Every forward-dynamics request sent was answered, and answered right (every point's q̈
    # checked inside the script against the numpy oracle: ID(q, q̇, q̈) + τ_f(q̇) = τ).
    assert summary["fd_requests_answered"] > 0
    assert summary["fd_requests_lost"] == 0 and summary["fd_wrong_answers"] == 0
    assert summary["fd_points_answered"] == summary["fd_requests_answered"] * BATCH_POINTS
    # joint_states are best effort (a 1 kHz stream may drop under load); what must hold is
    # that the node produced output from them and never a non-finite number.
    assert summary["joint_states_in"] > 0 and summary["gravity_out"] > 0
    assert summary["gravity_out"] <= summary["joint_states_in"]
    assert summary["non_finite_outputs"] == 0
    assert summary["rss_growth_mb"] <= MAX_RSS_GROWTH_MB
    assert summary["node_exit_status"] == 0  # the node shut down cleanly on SIGINT
