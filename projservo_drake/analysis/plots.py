"""``projservo plot``: the standard figures of any finished run folders, laws overlaid.

Works for every law, built-in or plugin: the figures read only the log's named
channels (:mod:`projservo_drake.logs`) and ``metrics.json``; the projective
control errors are drawn for the runs whose log has the generator's guidance
(the direct laws). Several folders are compared in one set of figures (one
colour, row or column per run).
"""

from __future__ import annotations

import re
import sys
from collections import Counter
from pathlib import Path

from projservo_drake.errors import UserError

#: file name -> (figure function, title); each takes (folders, out, labels=, title=)
STANDARD_FIGURES = {
    "image_trajectories.png": ("image_trajectories", "Marker image trajectories"),
    "task_errors.png": ("task_errors", "Task errors (ground truth)"),
    "image_errors.png": ("image_errors", "Marker image errors"),
    "joints.png": ("joint_trajectories", "Joint trajectories"),
    "visibility.png": ("visibility", "Face visibility per camera"),
    "centre_path.png": ("centre_paths", "Centre A_c: deviation from the straight line"),
}


def check_run_folder(folder) -> Path:
    """The folder, or a UserError naming what is missing or cannot be read.

    A damaged ``metrics.json`` (not a JSON object) or ``log.npz`` (truncated, not an
    npz) is one line naming the file, e.g. ``R/log.npz: not a readable run log
    (BadZipFile: ...)``, before any figure is drawn.
    """
    import json

    from projservo_drake.logs import load_log

    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"RUN_DIR: {folder} is not a folder")
    for name in ("log.npz", "metrics.json"):
        if not (folder / name).is_file():
            raise UserError(
                f"RUN_DIR: {folder} has no {name} (a folder written by projservo run --out)"
            )
    path = folder / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UserError(f"{path}: not readable run metrics ({_reason(e)})") from None
    if not isinstance(metrics, dict):
        raise UserError(f"{path}: not readable run metrics (not a JSON object)")
    path = folder / "log.npz"
    try:
        load_log(folder)
    except Exception as e:  # BadZipFile, EOFError, ValueError, OSError, ...: a damaged file
        raise UserError(f"{path}: not a readable run log ({_reason(e)})") from None
    return folder


def _reason(e: BaseException) -> str:
    msg = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


def run_labels(folders) -> list[str]:
    """One label per run: its law, plus the folder's name when two runs share a law."""
    import json

    laws = []
    for f in folders:
        metrics = json.loads((Path(f) / "metrics.json").read_text())
        laws.append(metrics.get("controller") or Path(f).name)
    count = Counter(laws)
    return [law if count[law] == 1 else f"{law} ({Path(f).name})" for law, f in zip(laws, folders)]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def plot_runs(folders, out_dir, *, labels=None) -> list[Path]:
    """Writes the standard figures of ``folders`` to ``out_dir``; returns their paths.

    A figure that cannot be drawn is skipped with a one-line warning on stderr.

    labels: one per folder (default :func:`run_labels`). Figures: image
    trajectories in both cameras with start, end and goal (one row per run), the
    largest marker and image errors over time, every marker's image error, joint
    angles and speeds, the visibility cosine per camera, the centre A_c's path
    against its straight line, and for each run with guidance its projective
    control errors (``control_errors_<label>.png``).
    """
    from projservo_drake.analysis import figures

    folders = [check_run_folder(f) for f in folders]
    if not folders:
        raise UserError("RUN_DIR: give at least one run folder")
    labels = list(labels) if labels else run_labels(folders)
    if len(labels) != len(folders):
        raise UserError(f"--labels: {len(labels)} labels for {len(folders)} run folders")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out: cannot create {out}: {e.strerror or e}") from None
    written = []

    def draw(name, what, make):
        # One figure that cannot be drawn (a run too short, a log missing a channel) must
        # not lose the others: it is skipped with a one-line warning naming it and its runs.
        try:
            written.append(make())
        except Exception as e:
            msg = str(e).splitlines()[0] if str(e) else ""
            print(
                f"warning: {name} of {what} not drawn: {type(e).__name__}: {msg}",
                file=sys.stderr,
            )

    runs_text = ", ".join(str(f) for f in folders)
    for name, (fn, title) in STANDARD_FIGURES.items():
        draw(
            name,
            runs_text,
            lambda fn=fn, name=name, title=title: getattr(figures, fn)(
                folders, out / name, labels=labels, title=title
            ),
        )
    for folder, label in zip(folders, labels):
        path = out / f"control_errors_{_slug(label)}.png"
        try:
            has_guidance = "guidance" in figures.Run(folder).log
        except Exception:
            has_guidance = True  # let draw() report why the log cannot be read
        if has_guidance:
            draw(path.name, str(folder), lambda f=folder, p=path: figures.control_errors(f, p))
    return written


def cmd_plot(args) -> int:
    """``projservo plot RUN_DIR [RUN_DIR ...] [--out DIR] [--labels A,B]``."""
    labels = [x.strip() for x in args.labels.split(",")] if args.labels else None
    out = Path(args.out) if args.out else Path(args.runs[0]) / "plots"
    for path in plot_runs(args.runs, out, labels=labels):
        print(path)
    return 0
