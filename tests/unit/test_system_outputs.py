"""The timing report's throughput block (system/outputs.py)."""

from __future__ import annotations

import pytest

from hetslam.system.outputs import throughput, timing_markdown, timing_report


def test_throughput_of_a_10_fps_video_processed_in_twice_its_duration():
    stamps = [i * 0.1 for i in range(160)]  # 16 s of video at 10 frames/s
    t = throughput(stamps, wall_s=32.0)
    assert t["frames"] == 160
    assert t["video_s"] == pytest.approx(16.0)
    assert t["fps"] == pytest.approx(5.0)
    assert t["realtime_factor"] == pytest.approx(0.5)


def test_throughput_without_wall_time_or_with_one_frame_has_no_rates():
    assert throughput([0.0, 0.1], None) == {"frames": 2, "wall_s": None, "video_s": pytest.approx(0.2),
                                            "fps": None, "realtime_factor": None}
    one = throughput([5.0], 0.2)
    assert one["video_s"] is None and one["realtime_factor"] is None and one["fps"] == pytest.approx(5.0)


def test_timing_report_and_markdown_carry_the_throughput():
    report = timing_report([{"tracking_total": 20.0}], [], None, throughput([0.0, 0.1, 0.2], 0.15))
    assert report["throughput"]["realtime_factor"] == pytest.approx(2.0)
    md = timing_markdown(report)
    assert "Throughput: 3 frames in 0.1 s, 20.00 frames/s, 0.3 s of video: realtime factor 2.00" in md
