"""The rerun viewer (optional extra `viewer`): a run observer that logs to rerun off the tracking
thread (observer.py), the replay of a stored run and the attachment to running services (replay.py,
attach.py), and `hetslam view` (cli.py). Importing this package needs no rerun; opening a recording
does (extra.py names what to install)."""
