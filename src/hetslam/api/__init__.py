"""REST API (FastAPI): runs, trajectories, keyframes, maps, status, workers, health, metrics.

    app = create_app(SqliteStore("runs.db", readonly=True))
    python -m hetslam.api --db runs.db --connect tcp/127.0.0.1:7447     # uvicorn on 127.0.0.1:8000
"""

from hetslam.api.app import create_app

__all__ = ["create_app"]
