"""The demo orchestration (``make demo``) end to end, with shortened phases."""

from pathlib import Path
import re
import subprocess
import sys

import pytest

from robot_dynamics_ros.tools.demo import FALL_MIN_DRIFT, HOLD_DRIFT_BOUND

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]


def test_demo_holds_the_pose_then_lets_it_fall(tmp_path, ros_env):
    plot = tmp_path / 'demo.png'
    result = subprocess.run(
        [sys.executable, '-m', 'robot_dynamics_ros.tools.demo', '--duration-scale', '0.3',
         '--plot', str(plot)],
        env=dict(ros_env, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=100,
        start_new_session=True, cwd=ROOT)
    output = result.stdout + result.stderr
    drifts = dict(re.findall(r'phase \d (\w+) .*?max drift (\S+) rad', output))
    assert set(drifts) == {'hold', 'fall'}, output
    # Hold: the simulator integrates the same model the dynamics node compensates, from rest,
    # in lockstep: q̈ = 0 up to rounding (measured ~1e-15 rad); the bound is the demo's own.
    assert float(drifts['hold']) < HOLD_DRIFT_BOUND, output
    # Fall (0.24 s here): measured 0.7 rad (joint 6 swings); the demo threshold is 0.05 rad.
    assert float(drifts['fall']) > FALL_MIN_DRIFT, output
    assert re.search(r'phase 1 hold .* PASS', output)
    assert 'phase 3 track' in output
    assert plot.is_file() and 0 < plot.stat().st_size <= 150_000
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_make_demo_and_bench_write_only_ignored_files():
    """`make demo ROBOT=ur5` / `make bench` write to out/ (ignored); tracked files need *-docs."""
    import shutil

    from robot_dynamics_ros.tools.demo import build_parser

    if shutil.which('make') is None or shutil.which('git') is None:
        pytest.skip('needs make and git')
    plot = build_parser().parse_args(['ur5']).plot
    assert plot == Path('out') / 'demo.png'

    def ignored(path):
        return subprocess.run(['git', 'check-ignore', '-q', path], cwd=ROOT).returncode == 0

    def dry_run(*target):
        return subprocess.run(['make', '-n', *target], cwd=ROOT, capture_output=True,
                              text=True, timeout=60).stdout

    assert ignored('out/demo.png') and ignored('out/bench/bench.json')
    assert not ignored('docs/demo.png') and not ignored('bench/results/bench.json')
    assert 'docs/demo.png' not in dry_run('demo', 'ROBOT=ur5')
    assert '--output out/bench' in dry_run('bench')
    assert '--plot docs/demo.png' in dry_run('demo-docs')
    assert '--output bench/results' in dry_run('bench-record')


def test_an_unknown_robot_is_one_line_and_status_2():
    """``make demo ROBOT=ur55``: the loader's one line (it lists the robots), no traceback."""
    process = subprocess.run([sys.executable, "-m", "robot_dynamics_ros.tools.demo", "ur55"],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert process.returncode == 2, process.stderr
    assert "Traceback" not in process.stderr, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown robot name 'ur55'" in lines[0], process.stderr
    assert "panda" in lines[0]  # the names it would take
