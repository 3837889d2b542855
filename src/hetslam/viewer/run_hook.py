"""`hetslam run/demo --view | --rerun-save FILE`: the observer those flags ask for (None without them)."""

from __future__ import annotations

from pathlib import Path


def add_view_flags(p) -> None:
    """The viewer flags of a command that runs SLAM in this process (run, demo)."""
    p.add_argument("--view", action="store_true",
                   help="show the run live in the rerun viewer (spawned; needs the viewer extra)")
    p.add_argument("--rerun-save", metavar="FILE.rrd",
                   help="record the run for rerun into FILE.rrd without showing it (CI, SSH; needs the viewer extra); "
                        "open it later with `rerun FILE.rrd` or `hetslam view FILE.rrd --web`")
    p.add_argument("--viewer-priority", choices=["idle", "nice", "normal"], default="idle",
                   help="CPU priority of the viewer's process (default idle: only CPU time that tracking and "
                        "mapping leave, so it never slows them and drops frames on a busy box; nice: nice 10; "
                        "normal: shows more frames on a busy box, at the cost of tracking time)")


def observer_from_args(args, run: str, command: str):
    """A RerunObserver for --view / --rerun-save, or None when neither is given."""
    if not getattr(args, "view", False) and not getattr(args, "rerun_save", None):
        return None
    from hetslam.viewer.extra import import_rerun

    import_rerun(f"{command} --view/--rerun-save")  # the missing extra: one line, before any work
    from hetslam.viewer.observer import ViewerProcess

    save = args.rerun_save
    if save:
        save = str(Path(save).resolve())
        Path(save).parent.mkdir(parents=True, exist_ok=True)
    return ViewerProcess(run, save=save, spawn=args.view, command=f"{command} --view/--rerun-save",
                         priority=getattr(args, "viewer_priority", "idle"))
