"""The viewer's default layout (a rerun blueprint): the 3D map large, beside it the current image with
its keypoints, the tracking state and the per-block timings, and the text logs."""

from __future__ import annotations


def default_blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map", origin="world"),
            rrb.Vertical(
                rrb.Spatial2DView(name="current frame", origin="world/camera/image"),
                rrb.TimeSeriesView(name="tracking", origin="tracking"),
                rrb.TimeSeriesView(name="timings (ms)", origin="timings_ms"),
                rrb.TextLogView(name="log", origin="log"),
                row_shares=[3, 1, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )
