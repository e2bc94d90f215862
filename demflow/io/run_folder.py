"""A run owns its output folder.

Before a run writes anything, rank 0 claims the folder and tells every rank the outcome (one
broadcast, so all ranks go on or stop together):

* the path must be a folder that can be created and written (status 4 otherwise);
* a lock (``.demflow.lock``, ``flock``) is held for the whole run: a second run started on the
  same folder is refused (status 4); the lock dies with its process, even under ``kill -9``;
* ``run.json`` names the run that owns the folder (a random run id, the scene, the start). A
  folder holding another run's output is refused (status 2) unless ``--overwrite`` is given,
  which removes only the files a demflow run writes (by their names below) and keeps anything
  else. A resumed run continues its own id: it may write into the folder of its run;
* the files a run creates are never symbolic links (a planted link is refused, not followed);
* temporary files left by killed writes (``ckpt/.step_*.tmp-*``, ``*.xdmf.tmp``) are removed.

Every checkpoint carries the run id, and pruning deletes only checkpoints of this run.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
import uuid
from pathlib import Path

from .. import __version__
from ..errors import ConfigError, DemflowError, OutputError

RUN_FILE = "run.json"
LOCK_FILE = ".demflow.lock"
CKPT_DIR = "ckpt"
# the files a run writes at the top of its folder; run.rank<N>.rrd are the merge parts
OUTPUT_FILES = ("snapshots.h5", "snapshots.xdmf", "snapshots.pvd", "run.rrd", "timings.h5",
                "balance.json", "log.txt", RUN_FILE)
CKPT_PATTERNS = ("step_*.h5", "failure_step_*.h5")
VTK_DIR, VTK_PATTERN = "vtk", "step_*.vtp"
TEMP_PATTERNS = ((CKPT_DIR, ".step_*.h5.tmp-*"), (CKPT_DIR, ".failure_step_*.h5.tmp-*"),
                 (".", ".snapshots.xdmf.tmp"), (".", "snapshots.xdmf.tmp"), (".", ".run.json.tmp"),
                 (".", "run.rank*.rrd"),
                 (VTK_DIR, ".step_*.vtp.tmp"), (".", ".snapshots.pvd.tmp"))

_held_locks: dict[str, int] = {}     # folder -> fd of its lock, held until the process ends


def new_run_id() -> str:
    return uuid.uuid4().hex


def read_run_file(folder: Path) -> dict | None:
    """The folder's run.json, or None; an unreadable one counts as foreign output."""
    path = Path(folder) / RUN_FILE
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return data if isinstance(data, dict) else {"run_id": None}
    except (OSError, ValueError, UnicodeDecodeError):
        return {"run_id": None}


def _outputs_in(folder: Path) -> list[Path]:
    found = [folder / n for n in OUTPUT_FILES if (folder / n).exists() or (folder / n).is_symlink()]
    ck = folder / CKPT_DIR
    if ck.is_dir():
        for pat in CKPT_PATTERNS:
            found += sorted(ck.glob(pat))
    if (folder / VTK_DIR).is_dir():
        found += sorted((folder / VTK_DIR).glob(VTK_PATTERN))
    return found


def _check_path(folder: Path) -> None:
    for parent in reversed([folder, *folder.parents]):
        if parent.exists() and not parent.is_dir():
            what = "is a file" if parent == folder else f"lies under '{parent}', which is a file"
            raise OutputError(f"the output folder '{folder}' {what}; give another folder "
                              f"with --out or output.dir")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError.from_os("create the output folder", folder, exc) from None
    for name in OUTPUT_FILES + (CKPT_DIR, VTK_DIR, LOCK_FILE):
        if (folder / name).is_symlink():
            raise OutputError(f"'{folder / name}' is a symbolic link; demflow does not follow "
                              f"links for the files it creates: remove it, or choose another "
                              f"folder")


def _lock(folder: Path) -> None:
    import fcntl

    key = str(folder.resolve())
    if key in _held_locks:
        return
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise OutputError.from_os("write into the output folder", folder, exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            other = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
        finally:
            os.close(fd)
        raise OutputError(f"the output folder '{folder}' is in use by another run"
                          + (f" ({other})" if other else "") + "; wait for it to end, or "
                          "choose another folder with --out") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {os.uname().nodename}, since "
                      f"{datetime.datetime.now().isoformat(timespec='seconds')}\n".encode(), 0)
    except OSError as exc:
        os.close(fd)
        raise OutputError.from_os("write into the output folder", folder, exc) from None
    _held_locks[key] = fd


def release(folder: Path) -> None:
    """Give up the lock of a folder this process claimed (the end of a run in a process
    that goes on, as a test or a script)."""
    fd = _held_locks.pop(str(Path(folder).resolve()), None)
    if fd is not None:
        os.close(fd)


def _remove(paths) -> None:
    for p in paths:
        try:
            p.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputError.from_os("remove", p, exc) from None


def _claim_here(folder: Path, run_id: str, continuing: bool, overwrite: bool, scene_name: str,
                scene_path: str, step: int, command: str) -> list[str]:
    """Rank 0's part of :func:`claim`; returns lines to tell the user."""
    notes = []
    _check_path(folder)
    if (folder / LOCK_FILE).exists():
        _lock(folder)         # a run still going here is refused before anything else
    owner = read_run_file(folder)
    ours = owner is not None and owner.get("run_id") == run_id and continuing
    present = _outputs_in(folder)
    if present and not ours:
        if not overwrite:
            who = ""
            if owner is not None and owner.get("run_id"):
                who = (f" (run {owner['run_id'][:8]} of scene '{owner.get('scene', '?')}', "
                       f"started {owner.get('started', '?')})")
            shown = ", ".join(str(p.relative_to(folder)) for p in present[:4])
            more = f" and {len(present) - 4} more" if len(present) > 4 else ""
            release(folder)
            raise ConfigError(f"the output folder '{folder}' holds the output of another "
                              f"run{who}: {shown}{more}; pass --overwrite to replace it, or "
                              f"choose another folder with --out")
    _lock(folder)
    if present and not ours:
        _remove(present)
        notes.append(f"--overwrite: removed {len(present)} file(s) of the earlier run in "
                     f"{folder}")
    leftovers = [p for sub, pat in TEMP_PATTERNS for p in (folder / sub).glob(pat)]
    if leftovers:
        _remove(leftovers)
        notes.append(f"removed {len(leftovers)} temporary file(s) left by an interrupted run")
    if ours:
        later = [p for p in run_checkpoints(folder / CKPT_DIR, run_id) if _step_of(p) > step]
        if later:
            _remove(later)
            notes.append(f"removed {len(later)} checkpoint(s) of this run after step {step:,} "
                         f"(the resumed run writes them anew): "
                         + ", ".join(p.name for p in sorted(later)[:3]))
    record = dict(owner) if ours else {"run_id": run_id, "scene": scene_name,
                                       "scene_path": str(scene_path),
                                       "started": datetime.datetime.now().isoformat(
                                           timespec="seconds"),
                                       "demflow_version": __version__}
    if continuing:
        record.setdefault("resumed", []).append(
            {"step": step, "at": datetime.datetime.now().isoformat(timespec="seconds")})
    record["command"] = command or " ".join(sys.argv)
    _write_json(folder / RUN_FILE, record)
    return notes


def _step_of(path: Path) -> int:
    try:
        return int(path.stem.split("_")[-1])
    except ValueError:
        return -1


def _write_json(path: Path, record: dict) -> None:
    tmp = path.with_name("." + path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(record, fh, indent=1)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError.from_os("write", path, exc) from None


def claim(folder, run_id: str, *, continuing: bool = False, overwrite: bool = False,
          scene_name: str = "", scene_path: str = "", step: int = 0, comm=None,
          say=None, command: str = "") -> None:
    """Collective: claim ``folder`` for the run ``run_id`` on rank 0, and raise the same error
    on every rank if that fails. ``continuing``: a resumed run of that id at ``step``."""
    folder = Path(folder)
    rank = comm.rank if comm is not None else 0
    outcome = None
    if rank == 0:
        try:
            outcome = ("ok", _claim_here(folder, run_id, continuing, overwrite, scene_name,
                                         scene_path, step, command))
        except DemflowError as exc:
            outcome = (type(exc).__name__, str(exc))
    if comm is not None and comm.size > 1:
        outcome = comm.bcast(outcome, root=0)
    kind, detail = outcome
    if kind == "ok":
        for line in detail:
            if say is not None and rank == 0:
                say(line)
        return
    raise (OutputError if kind == "OutputError" else ConfigError)(detail)


def run_checkpoints(folder: Path, run_id: str) -> list[Path]:
    """The step checkpoints in ``folder`` that belong to the run ``run_id``, by step."""
    import h5py

    mine = []
    for p in sorted(Path(folder).glob("step_*.h5"), key=_step_of):
        try:
            with h5py.File(p, "r") as f:
                if str(f.attrs.get("run_id", "")) == run_id:
                    mine.append(p)
        except OSError:
            continue          # not ours to judge, and not ours to delete
    return mine
