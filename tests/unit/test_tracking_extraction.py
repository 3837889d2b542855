"""Where the tracker extracts ORB features (tracking/extraction.py): backend choice and fallback."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hetslam.accel import AccelJobError, backend_unavailable_reason
from hetslam.features import ORBExtractor
from hetslam.tracking.extraction import JobExtractor, OrbChoice, choose_orb_backend, probe_image

SETTINGS = (500, 1.2, 8, 20, 7)


def _same(a, b):
    assert np.array_equal(a.uv, b.uv) and np.array_equal(a.octave, b.octave) and np.array_equal(a.desc, b.desc)
    assert np.array_equal(a.angle, b.angle) and np.array_equal(a.response, b.response)


def test_probe_image_has_corners_at_every_level():
    kp = ORBExtractor(*SETTINGS).extract(probe_image(640, 480))
    assert set(np.unique(kp.octave)) == set(range(8))


def test_numpy_is_the_reference_and_an_unknown_backend_is_named():
    assert choose_orb_backend("numpy", SETTINGS, 640, 480).backend == "numpy"
    with pytest.raises(AccelJobError, match="--accel 'vulkan'"):
        choose_orb_backend("vulkan", SETTINGS, 640, 480)


@pytest.mark.skipif(backend_unavailable_reason("cuda") is None, reason="a CUDA device is present here")
def test_a_named_backend_without_an_orb_device_is_an_error_saying_so():
    with pytest.raises(AccelJobError, match="--accel cuda: no cuda device here serves orb_extract"):
        choose_orb_backend("cuda", SETTINGS, 640, 480)


def test_auto_picks_a_backend_that_serves_orb_extract_once_per_process():
    first = choose_orb_backend("auto", SETTINGS, 320, 240)
    assert first.backend in ("numpy", "opencl", "cuda") and first.why
    assert choose_orb_backend("auto", SETTINGS, 320, 240) is first  # measured once


def test_a_failing_device_falls_back_to_the_reference_with_one_logged_line(caplog):
    image = probe_image(640, 480, seed=1)
    ex = JobExtractor(OrbChoice("opencl", "opencl", "no-such-device", "test"), SETTINGS)
    with caplog.at_level(logging.WARNING, logger="hetslam.tracking"):
        first = ex.extract(image)
        second = ex.extract(image)
    assert ex.fallback is not None and "no-such-device" in ex.fallback
    assert len([r for r in caplog.records if "orb_extract" in r.getMessage()]) == 1
    reference = ORBExtractor(*SETTINGS).extract(image)
    _same(first, reference)
    _same(second, reference)


def test_a_bad_image_is_an_error_naming_the_field_not_a_device_failure():
    ex = JobExtractor(OrbChoice("opencl", "opencl", "no-such-device", "test"), SETTINGS)
    with pytest.raises(AccelJobError, match="image"):
        ex.extract(np.zeros((480, 640), np.float32))
    assert ex.fallback is None


def test_the_initializer_runs_ransac_on_the_extraction_device_only_where_it_serves_ransac():
    from hetslam.accel import list_devices
    from hetslam.tracking.extraction import ransac_target

    assert ransac_target(OrbChoice("numpy", "numpy", None, "test")) == {}
    assert ransac_target(OrbChoice("opencl", "opencl", "no-such-device", "test")) == {}
    for d in list_devices(("opencl",)):
        if "ransac_hf" in d.jobs:
            assert ransac_target(OrbChoice("opencl", "opencl", d.name, "test")) == {"backend": "opencl", "device": d.name}
