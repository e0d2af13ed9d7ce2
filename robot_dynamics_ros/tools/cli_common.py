"""Pieces shared by the ``robot-dynamics`` subcommands (:mod:`.cli`, :mod:`.identification_cli`).

Both subcommand modules import this one and never each other, so the command-line layer has
no import cycle. It holds the model loading from the command line (robot name or URDF path,
``--lock JOINT=VALUE``), the URDF position-limit check, the plain-text table, the JSON
convention for numbers that are not finite, and how output files are written (whole or not
at all).
"""

from __future__ import annotations

import argparse
import errno
import math
import os
from pathlib import Path
import shutil
import sys
import tempfile

import numpy as np

from robot_dynamics_ros.core.model_loading import LoadedModel, load_model


class LimitError(ValueError):
    """A position (or lock) outside the URDF limits with ``--strict-limits``."""


def lock_item(text: str) -> tuple[str, float]:
    """Parse one ``--lock`` argument ``JOINT=VALUE`` (rad or m) for argparse.

    A bare ``JOINT`` is refused rather than locked at 0: a forgotten value must not silently
    pick a pose.

    >>> lock_item("panda_finger_joint1=0.02")
    ('panda_finger_joint1', 0.02)
    """
    name, separator, value = text.partition("=")
    if not name or not separator or not value.strip():
        raise argparse.ArgumentTypeError(f"expected JOINT=VALUE, got {text!r}")
    try:
        position = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None
    if not math.isfinite(position):
        raise argparse.ArgumentTypeError(f"{text!r}: the position must be finite")
    return name, position


def add_lock_argument(parser: argparse.ArgumentParser) -> None:
    """``--lock JOINT=VALUE`` (repeatable) and ``--strict-limits`` on ``parser``."""
    parser.add_argument("--lock", action="append", type=lock_item, metavar="JOINT=VALUE",
                        help="lock a joint at a position (rad or m); repeatable")
    parser.add_argument("--strict-limits", action="store_true",
                        help="refuse (exit 2) positions and locks outside the URDF limits "
                             "instead of warning on stderr")


def load_robot(args) -> LoadedModel:
    """The model named by ``args.robot`` (example-robot-data name or URDF path) with locks.

    Locks outside the URDF position limits are reported by :func:`check_limits`.
    """
    spec = args.robot
    locked = dict(args.lock or ())
    if "/" in spec or spec.endswith(".urdf"):
        loaded = load_model(urdf_path=spec, locked_joints=locked)
    else:
        loaded = load_model(robot=spec, locked_joints=locked)
    check_limits(loaded, list(locked), np.array(list(locked.values())), "--lock",
                 getattr(args, "strict_limits", False))
    return loaded


def check_limits(loaded: LoadedModel, names, positions: np.ndarray, label: str,
                 strict: bool) -> list[str]:
    """Report the positions (rad or m) outside their joint's URDF ``[lower, upper]``.

    The dynamics are defined outside the limits (a URDF's limits may be conservative, and a
    what-if pose is a legitimate question), so by default each violation is a warning on
    stderr and the command goes on; ``strict`` refuses instead.

    :return: the warning lines written (empty when every position is within its limits).
    :raises LimitError: ``strict`` and at least one position outside its limits.
    """
    problems = []
    for name, value in zip(names, positions, strict=True):
        limits = loaded.limits.get(name)
        if limits is not None and not limits.lower <= value <= limits.upper:
            problems.append(f"{label}: {name} = {value:g} is outside its URDF limits "
                            f"[{limits.lower:g}, {limits.upper:g}]")
    if problems and strict:
        raise LimitError("; ".join(problems))
    for line in problems:
        print(f"robot-dynamics: warning: {line}", file=sys.stderr)
    return problems


def finite_or_none(value):
    """JSON convention: a non-finite float (an absent limit) becomes ``None`` (JSON ``null``).

    JSON has no infinity: ``json.dumps(math.inf)`` writes ``Infinity``, which strict parsers
    (``jq``, ``JSON.parse``) refuse.

    >>> finite_or_none(float("inf")) is None, finite_or_none(2.5)
    (True, 2.5)
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_table(headers: list[str], rows: list[list]) -> None:
    """Print ``rows`` as aligned columns; ``None`` (nothing to show) prints as ``-``."""
    def fmt(value):
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.6g}"
        return str(value)

    cells = [[fmt(value) for value in row] for row in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(headers)]
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)).rstrip())
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())


class OutputSet:
    """The output files of one run, written as a set: every one appears whole, or none changes.

    ``temporary(path)`` names the file to write instead of ``path``: a new one next to it
    (``.NAME.XXXXXX.tmp.SUFFIX``; the suffix stays, for writers that choose the format by it,
    e.g. matplotlib's ``savefig``). Leaving the ``with`` block normally flushes every temporary
    to disk and renames each over its target, the whole set in microseconds; leaving it by an
    exception, a Ctrl-C included, removes them and leaves every target as it was. So a reader
    (a controller loading ``calibration.yaml``, ``ros2 topic pub`` of ``excitation.yaml``) never
    sees half a file, and an interrupted rerun never leaves a new URDF beside the previous
    run's ``calibration.yaml``.

    What the target was is kept: a symbolic link stays a link (the file it points to is
    replaced), an existing file keeps its permission bits, a read-only one is refused
    (PermissionError) as a plain write would, and a target that is not a regular file
    (``/dev/stdout``, a FIFO) or cannot be renamed over (a file bind-mounted into a container)
    is written in place.
    """

    def __init__(self):
        self._pending: list[tuple[Path, Path]] = []  # (temporary, target)

    def __enter__(self) -> OutputSet:
        """The set, to ask for temporaries."""
        return self

    def __exit__(self, kind, value, traceback) -> None:
        """Rename every temporary over its target (normal exit); remove what is left."""
        try:
            if kind is None:
                self._commit()
        finally:
            for temporary, _ in self._pending:
                temporary.unlink(missing_ok=True)
            self._pending = []

    def temporary(self, path: Path) -> Path:
        """The path to write ``path``'s content to (``path`` itself if it is not a file)."""
        target = Path(os.path.realpath(path))
        if target.exists() and not target.is_file():
            return target  # /dev/stdout, a FIFO: there is no "whole file" to keep
        if target.exists() and not os.access(target, os.W_OK):
            raise PermissionError(f"{path}: the file is not writable")
        handle, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.",
                                        suffix=f".tmp{target.suffix}")
        os.close(handle)
        self._pending.append((Path(name), target))
        return Path(name)

    def write_text(self, path: Path, text: str) -> Path:
        """Write ``text`` (UTF-8) as ``path``'s new content; return ``path``."""
        self.temporary(path).write_text(text, encoding="utf-8")
        return path

    def _commit(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        for temporary, target in self._pending:
            mode = target.stat().st_mode & 0o7777 if target.exists() else 0o666 & ~umask
            os.chmod(temporary, mode)
            with open(temporary, "rb") as written:
                os.fsync(written.fileno())
        for temporary, target in self._pending:
            try:
                os.replace(temporary, target)
            except OSError as error:
                if error.errno not in (errno.EBUSY, errno.EXDEV):
                    raise
                shutil.copyfile(temporary, target)  # a bind-mounted file: in place


def print_unused_samples(recording) -> None:
    """Say how many messages or rows were not usable, and how many samples repeated a time.

    Each line only if there are any; of samples with the same time the first was kept.
    """
    if recording.skipped:
        print(f"skipped {recording.skipped} messages or rows without a finite time, position "
              "and effort for every joint")
    if recording.repeated_times:
        print(f"dropped {recording.repeated_times} samples whose time an earlier sample has "
              "(kept the first of each time)")


def in_directory(output: str, name: str) -> Path:
    """The path ``-o output`` means: ``output/name`` when ``output`` is a directory.

    A path that ends with a separator (``out/``), in ``.`` or ``..`` (``new/.``), or names
    an existing directory is a directory; anything else is the path itself. ``-o out/`` had
    given ``out.yaml`` (``Path("out/").name`` is ``out``) beside an empty ``out/``.
    """
    path = Path(output)
    last = os.path.basename(output)
    if not last or last in (os.curdir, os.pardir) or path.is_dir():
        return path / name
    return path


def output_argument(text: str) -> str:
    """``argparse`` type of ``-o``: a path, never empty (an unset ``-o "$OUT"`` wrote nothing)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path: give a file or directory")
    return text


def make_parent(path: Path) -> None:
    """Create ``path``'s directory (and its parents) unless it exists; say so if a file is there.

    ``mkdir(parents=True, exist_ok=True)`` answers a file in the way with "File exists".
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise NotADirectoryError(f"{path.parent}: not a directory (a file or a broken link "
                                 "is in the way)") from None


def write_text_atomically(path: Path, text: str) -> None:
    """``Path(path).write_text(text, encoding="utf-8")``, whole or not at all (OutputSet)."""
    with OutputSet() as outputs:
        outputs.write_text(path, text)
